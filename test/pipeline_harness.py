# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Run the matcher node (and the triangulation node) over real rclpy on localhost DDS."""

import threading
import time

import numpy as np
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import SpunNodes
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header
from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.matcher_node import MatcherNode
from stereo_normal_ros.ros.pipeline_node import make_pipeline
from stereo_normal_ros.ros.triangulation_node import TriangulationNode
from waiting import HANG_GUARD_S


def rig_parameters(baseline_m, cameras=('left', 'right'), extra=None):
    """Return rclpy Parameters of a horizontal rig (optical axis = base x) for both nodes."""
    positions = {'left': [0.0, baseline_m / 2, 0.0], 'right': [0.0, -baseline_m / 2, 0.0],
                 'top': [0.0, 0.0, baseline_m]}
    values = {'camera_names': list(cameras), 'triangulation_pair': ['left', 'right'],
              'optical_axis': [1.0, 0.0, 0.0], 'image_x_axis': [0.0, -1.0, 0.0]}
    for name in cameras:
        values[f'cameras.{name}.position'] = positions[name]
    values.update(extra or {})
    return [Parameter(k, value=v) for k, v in values.items()]


def camera_info(width, height, focal, centre, tx_m=0.0, ty_m=0.0):
    """Return a rectified CameraInfo; ``tx_m``/``ty_m`` are the baseline terms."""
    msg = CameraInfo(width=width, height=height, distortion_model='plumb_bob')
    msg.k = [focal, 0.0, centre[0], 0.0, focal, centre[1], 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [focal, 0.0, centre[0], -focal * tx_m, 0.0, focal, centre[1], -focal * ty_m,
             0.0, 0.0, 1.0, 0.0]
    msg.d = [0.0] * 5
    return msg


def header(stamp_ns, frame_id='camera'):
    """Return a Header with a stamp in nanoseconds."""
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    return h


class Pipeline(SpunNodes):
    """
    The matcher node, optionally the triangulation node, and a client node.

    ``single_process``: both nodes as ``stereo_pipeline_node`` builds them
    (ros/pipeline_node.py: the pairs pass in memory), from one parameter
    list; else each node on its own, the pairs over ``keypoint_pairs``.
    """

    def __init__(self, matcher_parameters, triangulation_parameters=None,
                 cameras=('left', 'right'), image_qos=None, image_topic='image_rect',
                 image_type=Image, single_process=False):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.nodes = []
        self.matcher = None
        self.triangulation = None
        self.single_process = single_process
        if single_process:
            self.matcher, self.triangulation = make_pipeline(
                context=self.context, parameter_overrides=matcher_parameters)
            self.nodes += [self.matcher, self.triangulation]
        if matcher_parameters is not None and not single_process:
            self.matcher = MatcherNode(context=self.context,
                                       parameter_overrides=matcher_parameters)
            self.nodes.append(self.matcher)
        if triangulation_parameters is not None and not single_process:
            self.triangulation = TriangulationNode(
                context=self.context, parameter_overrides=triangulation_parameters)
            self.nodes.append(self.triangulation)
        self.client = rclpy.create_node('pipeline_test_client', context=self.context)
        self.received = {'keypoint_pairs': [], 'keypoint_tracks': [], 'points': []}
        self._lock = threading.Condition()
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for topic in self.received:
            self.client.create_subscription(
                PointCloud2, topic, lambda msg, topic=topic: self._on(topic, msg), reliable)
        image_qos = image_qos or QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.image_pubs = {name: self.client.create_publisher(
            image_type, f'{name}/{image_topic}', image_qos) for name in cameras}
        self.pairs_pub = self.client.create_publisher(PointCloud2, 'keypoint_pairs', reliable)
        self.info_pubs = {name: self.client.create_publisher(
            CameraInfo, f'{name}/camera_info', 10) for name in cameras}
        self._spin(self.nodes + [self.client], threads=3)

    def _on(self, topic, msg):
        with self._lock:
            self.received[topic].append(msg)
            self._lock.notify_all()

    def send_camera_info(self, infos, ready, timeout=HANG_GUARD_S):
        """Publish camera info until ``ready()`` (or ``timeout``); return ``ready()``."""
        return self.publish_until(
            [(self.info_pubs[name], info) for name, info in infos.items()], ready, timeout)

    def count(self, topic):
        """Return how many messages arrived on ``topic``."""
        with self._lock:
            return len(self.received[topic])

    def send_images(self, images, stamp_ns, *, expect='keypoint_pairs', timeout=HANG_GUARD_S,
                    encoding='rgb8'):
        """
        Publish one frame (``{camera: array or Image}``); return what arrived after it.

        Waits for one message on ``expect``, at most ``timeout`` s (a hang
        guard; None: waits ``timeout`` for nothing, so pass a short one).
        """
        if self.matcher is not None and self.triangulation is not None:
            # The triangulation node must hear the pairs, not only our client
            # (in one process it gets them in memory), and our client the points.
            listeners = 1 if self.single_process else 2
            assert self.wait_for(
                lambda: self.matcher._pairs_pub.get_subscription_count() >= listeners)
            self.wait_for_subscribers(self.triangulation._points_pub)
        before = self.count(expect) if expect else 0
        for name, image in images.items():
            self.wait_for_subscribers(self.image_pubs[name])
            msg = image if not isinstance(image, np.ndarray) else array_to_image(
                image, encoding, header(stamp_ns, f'{name}_optical'))
            self.image_pubs[name].publish(msg)
        if expect is None:
            time.sleep(timeout)
            return []
        with self._lock:
            self._lock.wait_for(lambda: len(self.received[expect]) > before, timeout)
            return self.received[expect][before:]
