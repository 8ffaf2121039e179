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
"""

import collections
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields
import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header

from stereo_normal_ros.core.matching import (
    DETECTORS, match_features, MatcherConfig, StereoMatcher)
from stereo_normal_ros.ros.camera_model import camera_model_from_info
from stereo_normal_ros.ros.images import image_to_gray, ImageFormatError
from stereo_normal_ros.ros.matcher_config import (
    matcher_config_from_parameters, MATCHER_SETTINGS)
from stereo_normal_ros.ros.parameters import (
    declare_parameters, descriptor as _descriptor, parameter_value, parameter_values)
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS, make_point_cloud
from stereo_normal_ros.ros.runtime import run_node
from stereo_normal_ros.ros.synchronizer import ExactTimeSynchronizer

NODE_NAME = 'stereo_keypoint_matcher'
#: Fields of ``keypoint_pairs``: the triangulation node's four, then the
#: match's descriptor distance and Lowe ratio.
PAIR_FIELDS = KEYPOINT_PAIR_FIELDS + ('score', 'ratio')
_LOG_THROTTLE_S = 5.0

_SETTING_TEXT = {
    'detector': 'feature detector: ' + '; '.join(f'{k}: {v}' for k, v in DETECTORS.items()),
    'max_features': 'features kept per image after grid bucketing',
    'grid_columns': 'bucketing grid columns (each cell keeps its strongest features)',
    'grid_rows': 'bucketing grid rows',
    'candidate_factor': 'ORB with several levels and SIFT are asked for this many times '
                        'max_features candidates (one ORB level, AKAZE: all they find)',
    'orb_levels': 'ORB pyramid levels (1: one scale, FAST then rotated BRIEF)',
    'orb_scale_factor': 'ORB pyramid decimation ratio',
    'fast_threshold': 'FAST threshold of ORB, intensity levels',
    'max_row_difference_px': 'largest distance across the base (rows) of a candidate pair, px',
    'min_disparity_px': 'smallest disparity along the base (u_left - u_right), px',
    'max_disparity_px': 'largest disparity along the base (u_left - u_right), px',
    'ratio': "Lowe's ratio: best distance < ratio * second best on the same line",
    'cross_check': 'keep only mutual best matches (left-right check)',
    'subpixel': 'refine the disparity by patch correlation along the row',
    'patch_radius_px': 'half size of the refinement patch, px',
    'search_radius_px': 'refinement search around the descriptor match, px',
    'min_correlation': 'smallest accepted correlation of the refinement',
}


_DEFAULTS = MatcherConfig()

# name: (default or type, descriptor); declared once, at start-up, in this order.
_PARAMETERS = {
    'camera_names': (Parameter.Type.STRING_ARRAY, _descriptor(
        'the rig cameras (two or more); each has a <name>/image_rect subscription',
        read_only=True)),
    'triangulation_pair': (Parameter.Type.STRING_ARRAY, _descriptor(
        'the two cameras called left and right in keypoint_pairs')),
    'optical_axis': ([1.0, 0.0, 0.0], _descriptor(
        'common optical axis (camera z) in the base frame')),
    'image_x_axis': ([0.0, -1.0, 0.0], _descriptor(
        'image x axis (camera x, right) in the base frame')),
    'normal_tolerance': (1e-6, _descriptor(
        'largest |cos| between a base and the optical axis', floating=(0.0, 0.5))),
    'mono16_bit_depth': (16, _descriptor(
        'significant bits of mono16 images (scaled to 8 bits for detection)',
        integer=(9, 16))),
    'sync_queue_size': (10, _descriptor(
        'incomplete stamps kept while waiting for every camera', read_only=True,
        integer=(1, 1000))),
    'image_qos_depth': (5, _descriptor(
        'history depth of the image subscriptions', read_only=True, integer=(1, 1000))),
    'keypoint_qos_depth': (10, _descriptor(
        'history depth of the keypoint_pairs and keypoint_tracks publishers (reliable)',
        read_only=True, integer=(1, 100000))),
    'diagnostics_period_s': (1.0, _descriptor(
        'period of /diagnostics, s', read_only=True, floating=(0.01, 3600.0))),
}
for _field in fields(MatcherConfig):
    _PARAMETERS[_field.name] = (getattr(_DEFAULTS, _field.name),
                                _descriptor(_SETTING_TEXT[_field.name]))


def _track_settings(config):
    """Return the matcher settings of each track line: its base's disparity range."""
    base = config.matcher
    settings = []
    for line in config.track_lines:
        scale = line.baseline_ratio
        low, high = base.min_disparity_px * scale, base.max_disparity_px * scale
        settings.append(MatcherConfig.from_mapping({
            **{name: getattr(base, name) for name in MATCHER_SETTINGS},
            'min_disparity_px': min(low, high - 1.0), 'max_disparity_px': high,
            'subpixel': False}))
    return tuple(settings)


class MatcherNode(Node):
    """Match features of synchronised rectified images into keypoint pairs."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declared = list(_PARAMETERS)
        declare_parameters(self, _PARAMETERS.items())
        self._camera_names = tuple(self._value('camera_names') or ())
        positions = [(f'cameras.{camera}.position', (Parameter.Type.DOUBLE_ARRAY, _descriptor(
            f'projection centre of camera {camera}, base frame, m')))
            for camera in self._camera_names]
        declare_parameters(self, positions)
        self._declared.extend(name for name, _ in positions)
        self._config = matcher_config_from_parameters(self._parameter_values())
        self._build_matchers()
        # OpenCV releases the GIL: the cameras' features are detected in parallel.
        self._pool = ThreadPoolExecutor(
            max_workers=max(1, min(len(self._camera_names), os.cpu_count() or 1)),
            thread_name_prefix='detect')
        self._pending_config = None
        self._counts = collections.Counter()
        self._last = {}
        self._principal_points = dict.fromkeys(self._camera_names)
        self._sync = ExactTimeSynchronizer(self._camera_names,
                                           int(self._value('sync_queue_size')))

        depth = int(self._value('keypoint_qos_depth'))
        reliable = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self._pairs_pub = self.create_publisher(PointCloud2, 'keypoint_pairs', reliable)
        self._tracks_pub = None
        if len(self._camera_names) >= 3:
            self._tracks_pub = self.create_publisher(PointCloud2, 'keypoint_tracks', reliable)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # Images: reliable (large messages over a best-effort transport get
        # lost); `qos_overrides.<topic>.subscription.*` parameters change it.
        image_depth = int(self._value('image_qos_depth'))
        overrides = QoSOverridingOptions.with_default_policies()
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        for camera in self._camera_names:
            # A profile of its own each: rclpy applies the overrides to the
            # profile object it is given, which would leak into the next topic.
            self.create_subscription(
                Image, f'{camera}/image_rect',
                lambda msg, camera=camera: self._guarded(self._on_image, msg, camera),
                QoSProfile(depth=image_depth, reliability=ReliabilityPolicy.RELIABLE),
                qos_overriding_options=overrides)
            self.create_subscription(
                CameraInfo, f'{camera}/camera_info',
                lambda msg, camera=camera: self._guarded(self._on_camera_info, msg, camera),
                qos_profile_sensor_data, event_callbacks=quiet)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.create_timer(float(self._value('diagnostics_period_s')), self._publish_diagnostics)
        left, right = self._config.triangulation_pair
        self.get_logger().info(
            f'matching {left}/{right} ({self._config.matcher.detector}, '
            f'{self._config.matcher.max_features} features); cameras: '
            f'{", ".join(self._camera_names)}')

    # -- parameters -------------------------------------------------------

    def _value(self, name):
        return parameter_value(self, name)

    def _parameter_values(self, changes=()):
        return parameter_values(self, self._declared, changes)

    def _on_set_parameters(self, parameters):
        try:
            config = matcher_config_from_parameters(self._parameter_values(parameters))
        except (ValueError, TypeError) as exc:
            self.get_logger().warn(f'parameter update rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending_config = config
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters):
        config, self._pending_config = self._pending_config, None
        if config is not None:
            self._config = config
            self._build_matchers()

    def _build_matchers(self):
        """One matcher (its own OpenCV detector) per camera, so they can run at once."""
        self._matchers = {camera: StereoMatcher(self._config.matcher)
                          for camera in self._camera_names}
        self._track_settings = _track_settings(self._config)

    # -- callbacks --------------------------------------------------------

    def _guarded(self, callback, *args):
        """Run a subscription callback; count and log what goes wrong, never raise."""
        try:
            callback(*args)
        except Exception as exc:    # noqa: B902 - a message must never kill the node
            self._counts['dropped.internal_error'] += 1
            self.get_logger().error(f'{callback.__name__} failed: {exc!r}',
                                    throttle_duration_sec=_LOG_THROTTLE_S)

    def _drop(self, reason, text):
        self._counts[f'dropped.{reason}'] += 1
        self.get_logger().warn(f'dropped a frame ({reason}): {text}',
                               throttle_duration_sec=_LOG_THROTTLE_S)

    def _on_camera_info(self, msg, camera):
        try:
            model = camera_model_from_info(msg)
        except ValueError as exc:
            self._counts['dropped.bad_camera_info'] += 1
            self.get_logger().warn(f'dropped {camera}/camera_info: {exc}',
                                   throttle_duration_sec=_LOG_THROTTLE_S)
            return
        self._principal_points[camera] = model.principal_point_px

    def _on_image(self, msg, camera):
        self._counts['images_received'] += 1
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        frames = self._sync.add(camera, stamp, msg)
        if frames is not None:
            self._on_frame_set(frames)

    def _on_frame_set(self, frames):
        started = time.perf_counter()
        self._counts['frame_sets'] += 1
        config = self._config
        gray = {}
        for camera in self._camera_names:
            try:
                gray[camera] = image_to_gray(frames[camera], config.mono16_bit_depth)
            except ImageFormatError as exc:
                self._drop(exc.reason, f'{camera}/image_rect: {exc}')
                return
        sizes = {camera: image.shape for camera, image in gray.items()}
        if len(set(sizes.values())) > 1:
            text = ', '.join(f'{c} {s[1]}x{s[0]}' for c, s in sizes.items())
            self._drop('mismatched_size', f"the cameras' images differ in size: {text}")
            return
        left, right = config.triangulation_pair
        cameras = (left, right) if self._tracks_pub is None else self._camera_names
        matchers = self._matchers
        features = dict(zip(cameras, self._pool.map(
            lambda camera: matchers[camera].detect(gray[camera]), cameras)))
        matches = matchers[left].match(
            gray[left], gray[right], features_a=features[left], features_b=features[right],
            direction=config.pair_direction)
        left_msg = frames[left]
        header = Header(stamp=left_msg.header.stamp, frame_id=left_msg.header.frame_id)
        columns = np.empty((len(matches), len(PAIR_FIELDS)), dtype=np.float32)
        columns[:, 0:2] = matches.uv_a
        columns[:, 2:4] = matches.uv_b
        columns[:, 4] = matches.distance
        columns[:, 5] = matches.ratio
        self._pairs_pub.publish(make_point_cloud(header, columns, PAIR_FIELDS))
        self._counts['frames_published'] += 1
        self._counts['pairs_published'] += len(matches)
        if len(matches) == 0:
            self._counts['frames_without_matches'] += 1
            self.get_logger().warn(
                f'no matches in a frame: {len(features[left])} features in {left}, '
                f'{len(features[right])} in {right}, '
                f'{matches.counts["candidate_pairs"]} candidate pairs on their rows',
                throttle_duration_sec=_LOG_THROTTLE_S)
        if self._tracks_pub is not None:
            self._publish_tracks(header, gray, features, matches)
        self._last = dict(matches.counts)
        self._last['milliseconds'] = round(1e3 * (time.perf_counter() - started), 2)

    def _publish_tracks(self, header, gray, features, matches):
        """Publish one point per left feature seen by two or more cameras."""
        config = self._config
        left, right = config.triangulation_pair
        missing = [line.camera for line in config.track_lines
                   if self._principal_points[line.camera] is None
                   or self._principal_points[left] is None]
        if missing:
            self._counts['tracks_skipped.no_camera_info'] += 1
            self.get_logger().warn(
                f'no keypoint_tracks yet: waiting for camera info of '
                f'{", ".join(sorted(set(missing + [left])))}',
                throttle_duration_sec=_LOG_THROTTLE_S)
            return
        reference = features[left]
        uv = np.full((len(reference), len(self._camera_names), 2), np.nan, dtype=np.float32)
        seen = np.zeros(len(reference), dtype=np.int64)
        index = {camera: k for k, camera in enumerate(self._camera_names)}
        uv[:, index[left]] = reference.uv
        uv[matches.index_a, index[left]] = matches.uv_a
        uv[matches.index_a, index[right]] = matches.uv_b
        seen[matches.index_a] += 1
        for line, settings in zip(config.track_lines, self._track_settings):
            found = match_features(
                reference, features[line.camera], settings, direction=line.direction,
                offset=self._principal_points[left] - self._principal_points[line.camera])
            uv[found.index_a, index[line.camera]] = found.uv_b
            seen[found.index_a] += 1
        tracked = seen >= 1
        names = [f'{axis}_{camera}' for camera in self._camera_names for axis in ('u', 'v')]
        columns = uv[tracked].reshape(int(np.count_nonzero(tracked)), len(names))
        self._tracks_pub.publish(make_point_cloud(header, columns, names))
        self._counts['tracks_published'] += int(columns.shape[0])

    # -- diagnostics --------------------------------------------------------

    def counts(self):
        """Return a copy of the frame and drop counters, the synchroniser's included."""
        counts = dict(self._counts)
        counts.update({f'sync.{k}': v for k, v in self._sync.counts.items()})
        counts['frames_without_partner'] = self._sync.unmatched()
        return counts

    def _publish_diagnostics(self):
        counts = self.counts()
        dropped = sum(v for k, v in counts.items() if k.startswith('dropped.'))
        unmatched = counts['frames_without_partner']
        message = f'{counts.get("frames_published", 0)} frames matched'
        if dropped or unmatched:
            message += f'; {dropped} frames dropped, {unmatched} without their partner'
        status = DiagnosticStatus(
            name=NODE_NAME, hardware_id='stereo_normal_ros',
            level=DiagnosticStatus.OK if not dropped else DiagnosticStatus.WARN,
            message=message)
        values = {
            'images_received': counts.get('images_received', 0),
            'frames_published': counts.get('frames_published', 0),
            'pairs_published': counts.get('pairs_published', 0),
            'frames_without_partner': unmatched,
        }
        values.update(sorted((k, v) for k, v in counts.items() if k not in values))
        values.update((f'last_frame.{k}', v) for k, v in self._last.items())
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def destroy_node(self):
        """Log the counters, then destroy the node."""
        summary = ', '.join(f'{k} {v}' for k, v in sorted(self.counts().items())) or 'nothing'
        text = f'shutting down; counts: {summary}'
        if self.context.ok():
            self.get_logger().info(text)
        else:   # after a signal the context is gone, and /rosout with it
            print(f'[{NODE_NAME}] {text}', file=sys.stderr)
        self._pool.shutdown(wait=True)
        super().destroy_node()


def main(args=None):
    """Run the node until shutdown (``ros2 run stereo_normal_ros stereo_matcher_node``)."""
    return run_node(MatcherNode, NODE_NAME, args=args)


if __name__ == '__main__':
    sys.exit(main())
