# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher node: camera images in, matched keypoint pairs out.

Node ``stereo_keypoint_matcher``. Subscribes ``<camera>/image_rect``
(sensor_msgs/Image; reliable by default, changeable with the standard QoS
overrides), or ``<camera>/image_raw`` with ``rectify``, with
``/compressed`` appended (sensor_msgs/CompressedImage) with
``image_transport: compressed``, as serialized bytes, and
``<camera>/camera_info`` (sensor-data QoS) for every camera of the rig;
pairs frames by exact stamp or within ``sync_tolerance_s``; detects and
matches features with
:mod:`stereo_normal_ros.core.matching`; publishes ``keypoint_pairs`` (what the
triangulation node reads, plus ``score`` and ``ratio``), with three or more
cameras ``keypoint_tracks``, and ``/diagnostics``. A bad image is dropped,
counted and reported, never fatal. A managed node
(:class:`~stereo_normal_ros.ros.node_base.NodeShell`): ``configure`` builds
the matcher, its publishers and subscriptions; images are matched only while
``active`` (camera info is taken whenever configured).

This module is the ROS wiring only: the work is
:class:`~stereo_normal_ros.ros.frame_matching.FrameMatcher`'s, the
parameters are :data:`stereo_normal_ros.ros.matcher_config.PARAMETERS`, and
what both nodes share is :class:`~stereo_normal_ros.ros.node_base.NodeShell`.
"""

import sys
from typing import Any, Callable, Mapping, Sequence

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2

from stereo_normal_ros.core.kernels import matching as matching_kernels, NUMBA_UNAVAILABLE
from stereo_normal_ros.core.kernels.warmup import BackgroundWarmUp
from stereo_normal_ros.ros.frame_matching import FrameMatcher, PAIR_FIELDS
from stereo_normal_ros.ros.matcher_config import (
    image_topic, matcher_config_from_parameters, MatcherNodeConfig, NODE_NAME, PARAMETERS)
from stereo_normal_ros.ros.node_base import NodeShell
from stereo_normal_ros.ros.reporting import DiagnosticReport
from stereo_normal_ros.ros.runtime import run_node

__all__ = ['MatcherNode', 'NODE_NAME', 'PAIR_FIELDS', 'main']


class MatcherNode(NodeShell):
    """Match features of synchronised rectified images into keypoint pairs."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, PARAMETERS, drop_noun='frame', **kwargs)
        # Built by configure, released by cleanup.
        self.matching: Any = None
        self.kernel_warm_up: Any = None
        # In-process consumers of the pairs (ros/pipeline_node.py), kept
        # across cleanup and configure.
        self._pair_consumers: list = []
        self.start()

    def add_pairs_consumer(self, consume: Callable[[Any], None]) -> None:
        """Hand every ``keypoint_pairs`` cloud to ``consume`` too (see FrameMatcher's)."""
        self._pair_consumers.append(consume)
        if self.matching is not None:
            self.matching.add_pairs_consumer(consume)

    def configure(self, values: Mapping[str, Any]) -> None:
        """Build the matcher, its publishers and subscriptions; raise to fail."""
        config = matcher_config_from_parameters(values)
        depth = int(values['keypoint_qos_depth'])
        reliable = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self._pairs_pub = self.create_lifecycle_publisher(PointCloud2, 'keypoint_pairs', reliable)
        self._tracks_pub = None
        if len(self.camera_names) >= 3:
            self._tracks_pub = self.create_lifecycle_publisher(
                PointCloud2, 'keypoint_tracks', reliable)
        self.matching = FrameMatcher(
            self.camera_names, config, int(values['sync_queue_size']), self.reporter,
            self._pairs_pub.publish,
            self._tracks_pub.publish if self._tracks_pub is not None else None,
            clock_ns=lambda: self.get_clock().now().nanoseconds)
        for consume in self._pair_consumers:
            self.matching.add_pairs_consumer(consume)
        # Images: reliable (large messages over a best-effort transport get
        # lost); `qos_overrides.<topic>.subscription.*` parameters change it.
        image_depth = int(values['image_qos_depth'])
        overrides = QoSOverridingOptions.with_default_policies()
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        guarded = self.reporter.guarded
        compressed = config.image_transport == 'compressed'
        for camera in self.camera_names:
            # image_transport's naming: the remapped base topic, then /compressed.
            topic = image_topic(camera, config)
            if compressed:
                topic = self.resolve_topic_name(topic) + '/compressed'
            # A profile of its own each: rclpy applies the overrides to the
            # profile object it is given, which would leak into the next topic.
            # Serialized bytes: the pixels are read in place (ros/cdr.py).
            self.create_subscription(
                CompressedImage if compressed else Image, topic,
                lambda msg, camera=camera:  # type: ignore[misc]  # generic in rclpy
                guarded(self.matching.on_image, msg, camera) if self.active else None,
                QoSProfile(depth=image_depth, reliability=ReliabilityPolicy.RELIABLE),
                qos_overriding_options=overrides, raw=True)
            self.create_subscription(
                CameraInfo, f'{camera}/camera_info',
                lambda msg, camera=camera:  # type: ignore[misc]  # generic in rclpy
                guarded(self.matching.on_camera_info, msg, camera),
                qos_profile_sensor_data, event_callbacks=quiet)
        left, right = config.triangulation_pair
        self.reporter.info(
            f'matching {left}/{right} ({config.matcher.detector}, '
            f'{config.matcher.max_features} features); cameras: '
            f'{", ".join(self.camera_names)}')

    def release(self) -> None:
        """Stop the detection threads (and give the kernels' warm-up up); drop the matcher."""
        if self.matching is not None:
            # Not waiting for a frame being matched (the numpy kernels take a
            # while before numba is ready): a Ctrl-C ends the node at once.
            self.matching.shut_down(wait=False)
        # After the matching threads: giving the hold up makes the next call compile.
        if self.kernel_warm_up is not None:
            self.kernel_warm_up.cancel()
            self.kernel_warm_up = None
        self.matching = None

    def clock_jumped_back(self) -> None:
        """Give up the frames waiting for their partners: their time is gone."""
        self.matching.restart_sync()

    @property
    def config(self) -> MatcherNodeConfig:
        """Return the node's current config."""
        return self.matching.config

    def stage_parameters(self, values: Mapping[str, Any]) -> MatcherNodeConfig:
        """Build the config of an update; raise to reject it."""
        return matcher_config_from_parameters(values)

    def apply_parameters(self, staged: MatcherNodeConfig) -> None:
        """Swap in the staged config (new matchers)."""
        self.matching.set_config(staged)

    def counts(self) -> dict:
        """Return a copy of the frame and drop counters, the synchroniser's included."""
        if self.matching is None:
            return dict(self.reporter.counts)
        return self.matching.counts()

    def report(self) -> DiagnosticReport:
        """Return the node's /diagnostics status (silence and stalls over two periods)."""
        return self.matching.report(2.0 * float(self.value('diagnostics_period_s')))

    def start_kernel_warm_up(self) -> None:
        """Compile (or load) the matching kernels in the background; numpy matches meanwhile."""
        if self.matching is None or self.kernel_warm_up is not None:
            return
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


def main(args: Sequence[str] | None = None) -> int:
    """Run the node until shutdown (``ros2 run stereo_normal_ros stereo_matcher_node``)."""
    # The kernels compile in the background: numpy matches the first frames.
    return run_node(MatcherNode, NODE_NAME, args=args,
                    prepare=lambda node: node.start_kernel_warm_up())


if __name__ == '__main__':
    sys.exit(main())
