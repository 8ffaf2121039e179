# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher node: rectified images in, matched keypoint pairs out.

Node ``stereo_keypoint_matcher``. Subscribes ``<camera>/image_rect``
(sensor_msgs/Image; reliable by default, changeable with the standard QoS
overrides) and ``<camera>/camera_info`` (sensor-data QoS) for every camera of
the rig; pairs frames by exact stamp; detects and matches features with
:mod:`stereo_normal_ros.core.matching`; publishes ``keypoint_pairs`` (what the
triangulation node reads, plus ``score`` and ``ratio``), with three or more
cameras ``keypoint_tracks``, and ``/diagnostics``. A bad image is dropped,
counted and reported, never fatal.

This module is the ROS wiring only: the work is
:class:`~stereo_normal_ros.ros.frame_matching.FrameMatcher`'s, the
parameters are :data:`stereo_normal_ros.ros.matcher_config.PARAMETERS`, and
what both nodes share is :class:`~stereo_normal_ros.ros.node_base.NodeShell`.
"""

import sys
from typing import Sequence

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from stereo_normal_ros.core.kernels import matching as matching_kernels, NUMBA_UNAVAILABLE
from stereo_normal_ros.core.kernels.warmup import BackgroundWarmUp
from stereo_normal_ros.ros.frame_matching import FrameMatcher, PAIR_FIELDS
from stereo_normal_ros.ros.matcher_config import (
    matcher_config_from_parameters, MatcherNodeConfig, NODE_NAME, PARAMETERS)
from stereo_normal_ros.ros.node_base import NodeShell
from stereo_normal_ros.ros.runtime import run_node

__all__ = ['MatcherNode', 'NODE_NAME', 'PAIR_FIELDS', 'main']


class MatcherNode(NodeShell):
    """Match features of synchronised rectified images into keypoint pairs."""

    def __init__(self, **kwargs: object) -> None:
        super().__init__(NODE_NAME, PARAMETERS, drop_noun='frame', **kwargs)
        self.kernel_warm_up = None
        config = matcher_config_from_parameters(self.parameter_values())
        depth = int(self.value('keypoint_qos_depth'))
        reliable = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self._pairs_pub = self.create_publisher(PointCloud2, 'keypoint_pairs', reliable)
        self._tracks_pub = None
        if len(self.camera_names) >= 3:
            self._tracks_pub = self.create_publisher(PointCloud2, 'keypoint_tracks', reliable)
        self.matching = FrameMatcher(
            self.camera_names, config, int(self.value('sync_queue_size')), self.reporter,
            self._pairs_pub.publish,
            self._tracks_pub.publish if self._tracks_pub is not None else None)
        # Images: reliable (large messages over a best-effort transport get
        # lost); `qos_overrides.<topic>.subscription.*` parameters change it.
        image_depth = int(self.value('image_qos_depth'))
        overrides = QoSOverridingOptions.with_default_policies()
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        guarded = self.reporter.guarded
        for camera in self.camera_names:
            # A profile of its own each: rclpy applies the overrides to the
            # profile object it is given, which would leak into the next topic.
            self.create_subscription(
                Image, f'{camera}/image_rect',
                lambda msg, camera=camera: guarded(self.matching.on_image, msg, camera),
                QoSProfile(depth=image_depth, reliability=ReliabilityPolicy.RELIABLE),
                qos_overriding_options=overrides)
            self.create_subscription(
                CameraInfo, f'{camera}/camera_info',
                lambda msg, camera=camera: guarded(self.matching.on_camera_info, msg, camera),
                qos_profile_sensor_data, event_callbacks=quiet)
        self.accept_parameter_updates()
        self.start_diagnostics(self._publish_diagnostics)
        left, right = config.triangulation_pair
        self.reporter.info(
            f'matching {left}/{right} ({config.matcher.detector}, '
            f'{config.matcher.max_features} features); cameras: '
            f'{", ".join(self.camera_names)}')

    @property
    def config(self) -> MatcherNodeConfig:
        """Return the node's current config."""
        return self.matching.config

    def stage_parameters(self, values: dict) -> MatcherNodeConfig:
        """Build the config of an update; raise to reject it."""
        return matcher_config_from_parameters(values)

    def apply_parameters(self, staged: MatcherNodeConfig) -> None:
        """Swap in the staged config (new matchers)."""
        self.matching.set_config(staged)

    def counts(self) -> dict:
        """Return a copy of the frame and drop counters, the synchroniser's included."""
        return self.matching.counts()

    def _publish_diagnostics(self) -> None:
        # Silence and stalls count over two diagnostics periods.
        self.publish_report(self.matching.report(2.0 * float(self.value('diagnostics_period_s'))))

    def start_kernel_warm_up(self) -> None:
        """Compile (or load) the matching kernels in the background; numpy matches meanwhile."""
        if NUMBA_UNAVAILABLE:
            self.reporter.warn(NUMBA_UNAVAILABLE)
            return
        self.reporter.info('kernels: the numpy kernels match while the numba kernels compile, '
                           'or load from the cache, in the background')

        def warm_up() -> None:
            report = matching_kernels.warm_up()
            how = 'loaded from cache' if report['loaded_from_cache'] else 'compiled'
            self.reporter.info(f'matching kernels: numba {report["version"]}, {how} in '
                               f'{report["seconds"]:.2f} s')

        def ready(seconds: float) -> None:
            self.reporter.info(
                f'kernels: switched from numpy to numba after {seconds:.2f} s; numpy matched '
                f'{self.reporter.counts["frames_published"]} frames')

        self.kernel_warm_up = BackgroundWarmUp(
            [('matching', warm_up)], ready,
            lambda name, exc: self.reporter.warn(
                f'the numba {name} kernels failed ({exc!r}); the numpy kernels match on'))
        self.kernel_warm_up.start()

    def shut_down(self) -> None:
        """Stop the detection threads (and give the kernels' warm-up up)."""
        if self.kernel_warm_up is not None:
            self.kernel_warm_up.cancel()
        self.matching.shut_down()


def main(args: Sequence[str] | None = None) -> int:
    """Run the node until shutdown (``ros2 run stereo_normal_ros stereo_matcher_node``)."""
    # The kernels compile in the background: numpy matches the first frames.
    return run_node(MatcherNode, NODE_NAME, args=args,
                    prepare=lambda node: node.start_kernel_warm_up())


if __name__ == '__main__':
    sys.exit(main())
