# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The messages of a synthetic rover scene: camera info, keypoint pairs and tracks, marks.

What :mod:`stereo_normal_ros.tools.scene` simulates, as the node receives
it: a ``sensor_msgs/CameraInfo`` per camera (a rectified camera with the
*stated* principal point), and the ``keypoint_pairs``, ``keypoint_tracks``
and ``reference_observations`` PointCloud2 clouds (float32 pixel fields).
This module imports message types, never rclpy's node machinery.
"""

from typing import Optional, Sequence, Tuple

import numpy as np
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import Header
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS, make_point_cloud
from stereo_normal_ros.tools.scene import KeypointFrame, ReferenceMarks, RoverScene, TrackFrame

__all__ = [
    'camera_info_message',
    'keypoint_pairs_message',
    'keypoint_tracks_message',
    'optical_frame',
    'reference_observation_fields',
    'reference_observations_message',
]


def _copy_header(header: Header, frame_id: str) -> Header:
    copy = Header(frame_id=frame_id)
    copy.stamp.sec = header.stamp.sec
    copy.stamp.nanosec = header.stamp.nanosec
    return copy


def optical_frame(camera_name: str) -> str:
    """Return the optical frame id of a camera, ``<camera>_optical_frame``."""
    return f'{camera_name}_optical_frame'


def camera_info_message(scene: RoverScene, camera_name: str, header: Header) -> CameraInfo:
    """
    Build the sensor_msgs/CameraInfo of one camera, as a rectified camera.

    Parameters
    ----------
    scene : RoverScene
        Rig.
    camera_name : str
        Which camera.
    header : std_msgs.msg.Header
        Its stamp is used; the frame is the camera's optical frame.

    Returns
    -------
    sensor_msgs.msg.CameraInfo
        ``K = P[:, :3]`` with the *stated* principal point, ``D`` five zeros
        (plumb_bob), ``R`` identity, ``P[0, 3] = -fx B`` for the right camera
        of the pair.

    """
    camera = scene.camera(camera_name)
    f = camera.focal_length_px
    cx, cy = (float(value) for value in camera.principal_point_px)
    msg = CameraInfo()
    msg.header = _copy_header(header, optical_frame(camera_name))
    msg.width = camera.width_px
    msg.height = camera.height_px
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, camera.projection_tx_px, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def keypoint_pairs_message(frame: KeypointFrame, header: Header,
                           frame_id: Optional[str] = None) -> PointCloud2:
    """
    Build the ``keypoint_pairs`` PointCloud2 of a frame.

    Parameters
    ----------
    frame : KeypointFrame
        The pairs.
    header : std_msgs.msg.Header
        Stamp (and frame, unless `frame_id` is given) of the cloud.
    frame_id : str, optional
        Frame to put in the header instead of ``header.frame_id``.

    Returns
    -------
    sensor_msgs.msg.PointCloud2
        One point per pair, float32 fields ``u_left, v_left, u_right,
        v_right``, pixels.

    """
    header = _copy_header(header, header.frame_id if frame_id is None else frame_id)
    columns = np.column_stack([frame.uv_left_px, frame.uv_right_px])
    return make_point_cloud(header, columns, KEYPOINT_PAIR_FIELDS, np.float32)


def keypoint_tracks_message(tracks: TrackFrame, header: Header) -> PointCloud2:
    """
    Build the ``keypoint_tracks`` PointCloud2 of a frame of tracks.

    Parameters
    ----------
    tracks : TrackFrame
        The tracks.
    header : std_msgs.msg.Header
        Stamp and frame of the cloud.

    Returns
    -------
    sensor_msgs.msg.PointCloud2
        One point per track, float32 fields ``u_<camera>, v_<camera>`` for
        each camera in ``tracks.camera_names`` order, pixels (NaN: unseen).

    """
    columns = tracks.uv_px.reshape(len(tracks), 2 * len(tracks.camera_names))
    return make_point_cloud(_copy_header(header, header.frame_id), columns,
                            reference_observation_fields(tracks.camera_names), np.float32)


def reference_observation_fields(camera_names: Sequence[str]) -> Tuple[str, ...]:
    """Return the field names ``u_<c>, v_<c>`` of a reference-observation cloud."""
    return tuple(name for camera in camera_names for name in (f'u_{camera}', f'v_{camera}'))


def reference_observations_message(marks: ReferenceMarks, header: Header) -> PointCloud2:
    """
    Build the ``reference_observations`` PointCloud2 of the marks.

    Parameters
    ----------
    marks : ReferenceMarks
        The observations.
    header : std_msgs.msg.Header
        Stamp and frame of the cloud.

    Returns
    -------
    sensor_msgs.msg.PointCloud2
        One point per mark, float32 fields ``u_<camera>, v_<camera>`` for
        each camera in ``marks.camera_names`` order, pixels (NaN: unseen).

    """
    columns = marks.uv_px.reshape(len(marks), 2 * len(marks.camera_names))
    return make_point_cloud(header, columns, reference_observation_fields(marks.camera_names),
                            np.float32)
