# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Raw camera images made from rectified ones by a known distortion and rotation."""

import cv2
import numpy as np
from sensor_msgs.msg import CameraInfo

#: A plumb_bob distortion (k1, k2, p1, p2, k3) of a few pixels at the corners.
PLUMB_BOB = (-0.06, 0.02, 0.0008, -0.0005, 0.0)


def rotation(degrees, axis):
    """Return the rotation matrix of ``degrees`` about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    vector = np.radians(degrees) * axis / np.linalg.norm(axis)
    return cv2.Rodrigues(vector)[0]


def raw_camera_info(width, height, projection, distortion=PLUMB_BOB, rotation_matrix=None,
                    model='plumb_bob'):
    """
    Return the CameraInfo of a raw camera whose rectified projection is ``projection``.

    K is P's 3 x 3 part, D ``distortion``, R ``rotation_matrix`` (raw to rectified).
    """
    projection = np.asarray(projection, dtype=np.float64).reshape(3, 4)
    msg = CameraInfo(width=width, height=height, distortion_model=model)
    msg.k = [float(x) for x in projection[:, :3].ravel()]
    msg.d = [float(x) for x in distortion]
    msg.r = [float(x) for x in (np.eye(3) if rotation_matrix is None
                                else rotation_matrix).ravel()]
    msg.p = [float(x) for x in projection.ravel()]
    return msg


def raw_image(rectified, info):
    """
    Return the raw image that rectifies to ``rectified`` with ``info`` (K, D, R, P).

    Each raw pixel is undistorted with K and D, rotated by R and projected
    with P (to high precision), and the rectified image sampled there.
    """
    height, width = rectified.shape[:2]
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    points = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    k = np.array(info.k).reshape(3, 3)
    r = np.array(info.r).reshape(3, 3)
    p = np.array(info.p).reshape(3, 4)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    if info.distortion_model == 'equidistant':
        mapped = cv2.fisheye.undistortPoints(points, k, np.array(info.d).reshape(4, 1), R=r,
                                             P=p[:, :3])
    else:
        mapped = cv2.undistortPointsIter(points, k, np.array(info.d), r, p[:, :3], criteria)
    maps = mapped.reshape(height, width, 2).astype(np.float32)
    return cv2.remap(rectified, maps[..., 0], maps[..., 1], cv2.INTER_CUBIC,
                     borderMode=cv2.BORDER_REFLECT)
