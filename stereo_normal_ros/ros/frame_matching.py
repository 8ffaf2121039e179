# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher node's work: synchronised images in, keypoint pairs and tracks out.

No rclpy here. A :class:`FrameMatcher` pairs the cameras' images by exact
stamp (:class:`stereo_normal_ros.ros.synchronizer.ExactTimeSynchronizer`),
detects features in every image at once (OpenCV releases the GIL), matches
the triangulating pair along its epipolar lines
(:mod:`stereo_normal_ros.core.matching`) and, with three or more cameras,
the pair's first camera against each other one; it hands the clouds to the
``publish`` callables the node gave and reports its counters for
``/diagnostics``.
"""

from concurrent.futures import ThreadPoolExecutor
import os
import time
from typing import Callable, Mapping

import numpy as np
from std_msgs.msg import Header

from stereo_normal_ros.core.matching import match_features, MatcherConfig, StereoMatcher
from stereo_normal_ros.ros.camera_model import camera_model_from_info
from stereo_normal_ros.ros.images import image_to_gray, ImageFormatError
from stereo_normal_ros.ros.matcher_config import MATCHER_SETTINGS, MatcherNodeConfig
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS, make_point_cloud
from stereo_normal_ros.ros.reporting import (
    Arrivals, DiagnosticReport, OK, Progress, Reporter, silence_text, WARN)
from stereo_normal_ros.ros.synchronizer import ExactTimeSynchronizer

__all__ = ['FrameMatcher', 'PAIR_FIELDS', 'track_settings']

#: Fields of ``keypoint_pairs``: the triangulation node's four, then the
#: match's descriptor distance and Lowe ratio.
PAIR_FIELDS = KEYPOINT_PAIR_FIELDS + ('score', 'ratio')


def track_settings(config: MatcherNodeConfig) -> tuple:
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


class FrameMatcher:
    """
    Match features of synchronised rectified images into keypoint pairs and tracks.

    Parameters
    ----------
    camera_names : sequence of str
        The rig's cameras.
    config : MatcherNodeConfig
        The node's config (:meth:`set_config` replaces it).
    sync_queue_size : int
        Incomplete stamps kept while waiting for every camera.
    reporter : Reporter
        Counters and log lines.
    publish_pairs : callable
        Takes the ``keypoint_pairs`` PointCloud2.
    publish_tracks : callable or None
        Takes the ``keypoint_tracks`` PointCloud2; None: no tracks (two cameras).

    Attributes
    ----------
    principal_points : dict
        ``{camera: (cx, cy) or None}`` from camera info.

    """

    def __init__(self, camera_names: tuple, config: MatcherNodeConfig, sync_queue_size: int,
                 reporter: Reporter, publish_pairs: Callable[[object], None],
                 publish_tracks: Callable[[object], None] | None) -> None:
        self._names = tuple(camera_names)
        self._reporter = reporter
        self._counts = reporter.counts
        self._publish_pairs = publish_pairs
        self._publish_tracks = publish_tracks
        self._last = {}
        self.principal_points = dict.fromkeys(self._names)
        self._sync = ExactTimeSynchronizer(self._names, sync_queue_size)
        # The pair's frames on their own: keypoint_pairs go out when another
        # camera of the rig is silent (keypoint_tracks wait for every camera).
        self._pair_sync = None
        self._pair_waiting = {}
        self._pair_done = None
        self._sync_queue_size = sync_queue_size
        self.arrivals = Arrivals(self._names)
        self._progress = Progress(2)
        # OpenCV releases the GIL: the cameras' features are detected in parallel.
        self._pool = ThreadPoolExecutor(
            max_workers=max(1, min(len(self._names), os.cpu_count() or 1)),
            thread_name_prefix='detect')
        self.set_config(config)

    def set_config(self, config: MatcherNodeConfig) -> None:
        """Take a new config: one matcher (its own OpenCV detector) per camera."""
        self.config = config
        pair = tuple(config.triangulation_pair)
        if len(self._names) > 2 and (self._pair_sync is None or self._pair_sync.names != pair):
            self._pair_sync = ExactTimeSynchronizer(pair, self._sync_queue_size)
            self._pair_waiting = {}
        self._matchers = {camera: StereoMatcher(config.matcher) for camera in self._names}
        self._track_settings = track_settings(config)

    def shut_down(self) -> None:
        """Wait for the detection threads and stop them."""
        self._pool.shutdown(wait=True)

    # -- inputs -----------------------------------------------------------

    def on_camera_info(self, msg: object, camera: str) -> None:
        """Take a camera's principal point from its camera info."""
        try:
            model = camera_model_from_info(msg)
        except ValueError as exc:
            self._counts['dropped.bad_camera_info'] += 1
            self._reporter.warn_throttled(f'bad_camera_info.{camera}',
                                          f'dropped {camera}/camera_info: {exc}')
            return
        self.principal_points[camera] = model.principal_point_px

    def on_image(self, msg: object, camera: str) -> None:
        """Take a camera's image; match once every camera has one of its stamp."""
        self._counts['images_received'] += 1
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self.arrivals.arrived(camera, stamp[0] + 1e-9 * stamp[1])
        frames = self._sync.add(camera, stamp, msg)
        if frames is not None:
            self._pair_waiting.pop(stamp, None)
            if self._pair_done is not None and stamp <= self._pair_done:
                # Its pair went out already, without this late camera.
                self._counts['sets_after_their_pair'] += 1
                return
            self._on_frame_set(frames)
            return
        if self._pair_sync is not None and camera in self._pair_sync.names:
            self._on_pair_frame(camera, stamp, msg)

    def _on_pair_frame(self, camera: str, stamp: tuple, msg: object) -> None:
        """
        Match the pair alone for stamps that a newer complete pair has overtaken.

        A pair's set waits for the other cameras until the pair's next stamp
        is complete: then a camera that has not sent its frame is late or
        silent, and the older set is matched without it (keypoint_pairs
        only; keypoint_tracks need every camera's frame).
        """
        frames = self._pair_sync.add(camera, stamp, msg)
        if frames is None:
            return
        for older in sorted(s for s in self._pair_waiting if s < stamp):
            self._pair_done = older
            self._counts['pair_only_sets'] += 1
            self._on_frame_set(self._pair_waiting.pop(older), pair_only=True)
        self._pair_waiting[stamp] = frames

    def _on_frame_set(self, frames: Mapping[str, object], pair_only: bool = False) -> None:
        started = time.perf_counter()
        self._counts['frame_sets'] += 1
        config = self.config
        gray = {}
        for camera in frames:
            try:
                gray[camera] = image_to_gray(frames[camera], config.mono16_bit_depth)
            except ImageFormatError as exc:
                self._reporter.drop(exc.reason, f'{camera}/image_rect: {exc}')
                return
        sizes = {camera: image.shape for camera, image in gray.items()}
        if len(set(sizes.values())) > 1:
            text = ', '.join(f'{c} {s[1]}x{s[0]}' for c, s in sizes.items())
            self._reporter.drop('mismatched_size', f"the cameras' images differ in size: {text}")
            return
        left, right = config.triangulation_pair
        tracks = self._publish_tracks is not None and not pair_only
        cameras = self._names if tracks else (left, right)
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
        self._publish_pairs(make_point_cloud(header, columns, PAIR_FIELDS))
        self._counts['frames_published'] += 1
        self._counts['pairs_published'] += len(matches)
        if len(matches) == 0:
            self._counts['frames_without_matches'] += 1
            self._reporter.warn_throttled(
                'no_matches',
                f'no matches in a frame: {len(features[left])} features in {left}, '
                f'{len(features[right])} in {right}, '
                f'{matches.counts["candidate_pairs"]} candidate pairs on their rows')
        if tracks:
            self._tracks(header, features, matches)
        self._last = dict(matches.counts)
        self._last['milliseconds'] = round(1e3 * (time.perf_counter() - started), 2)

    def _tracks(self, header: Header, features: Mapping[str, object], matches: object) -> None:
        """Publish one point per left feature seen by two or more cameras."""
        config = self.config
        left, right = config.triangulation_pair
        missing = [line.camera for line in config.track_lines
                   if self.principal_points[line.camera] is None
                   or self.principal_points[left] is None]
        if missing:
            self._counts['tracks_skipped.no_camera_info'] += 1
            self._reporter.warn_throttled(
                'tracks_skipped.no_camera_info',
                f'no keypoint_tracks yet: waiting for camera info of '
                f'{", ".join(sorted(set(missing + [left])))}')
            return
        reference = features[left]
        uv = np.full((len(reference), len(self._names), 2), np.nan, dtype=np.float32)
        seen = np.zeros(len(reference), dtype=np.int64)
        index = {camera: k for k, camera in enumerate(self._names)}
        uv[:, index[left]] = reference.uv
        uv[matches.index_a, index[left]] = matches.uv_a
        uv[matches.index_a, index[right]] = matches.uv_b
        seen[matches.index_a] += 1
        for line, settings in zip(config.track_lines, self._track_settings):
            found = match_features(
                reference, features[line.camera], settings, direction=line.direction,
                offset=self.principal_points[left] - self.principal_points[line.camera])
            uv[found.index_a, index[line.camera]] = found.uv_b
            seen[found.index_a] += 1
        tracked = seen >= 1
        names = [f'{axis}_{camera}' for camera in self._names for axis in ('u', 'v')]
        columns = uv[tracked].reshape(int(np.count_nonzero(tracked)), len(names))
        self._publish_tracks(make_point_cloud(header, columns, names))
        self._counts['tracks_published'] += int(columns.shape[0])

    # -- diagnostics ------------------------------------------------------

    def counts(self) -> dict:
        """Return a copy of the frame and drop counters, the synchroniser's included."""
        counts = dict(self._counts)
        counts.update({f'sync.{k}': v for k, v in self._sync.counts.items()})
        counts['frames_without_partner'] = self._sync.unmatched()
        return counts

    def report(self, quiet_s: float = 2.0) -> DiagnosticReport:
        """
        Return the node's /diagnostics status; call once per diagnostics period.

        ``quiet_s`` (two diagnostics periods): a camera that sent nothing for
        that long, and inputs that arrived while nothing was published for
        that long, turn the status WARN, said in words.
        """
        counts = self.counts()
        dropped = sum(v for k, v in counts.items() if k.startswith('dropped.'))
        unmatched = counts['frames_without_partner']
        message = f'{counts.get("frames_published", 0)} frames matched'
        if dropped or unmatched:
            message += f'; {dropped} frames dropped, {unmatched} without their partner'
        window = self._progress.update(counts, 'images_received', 'frames_published',
                                       ('frames_without_matches',))
        problems = self._problems(window, quiet_s)
        if problems:
            message = '; '.join(problems) + '; ' + message
        values = {
            'images_received': counts.get('images_received', 0),
            'frames_published': counts.get('frames_published', 0),
            'pairs_published': counts.get('pairs_published', 0),
            'frames_without_partner': unmatched,
        }
        values.update(sorted((k, v) for k, v in counts.items() if k not in values))
        values.update((f'last_frame.{k}', v) for k, v in self._last.items())
        for camera, stamp in self.arrivals.last_stamp_s.items():
            if stamp is not None:
                values[f'last_stamp.{camera}'] = f'{stamp:.3f}'
        return DiagnosticReport(OK if not (dropped or problems) else WARN, message, values)

    def _problems(self, window: dict, quiet_s: float) -> list:
        """Return what is wrong, in words: silent cameras, a stall and why, empty frames."""
        problems = []
        quiet = self.arrivals.silent(quiet_s)
        if quiet:
            problems.append(silence_text(quiet, 'images'))
        if window['stalled']:
            problems.append(self._stall_reason(window, quiet))
        elif window['published'] and \
                window['published'] == window['grown']['frames_without_matches']:
            problems.append(f'every frame published holds no matches (last: '
                            f'{self._last.get("candidate_pairs", 0)} candidate pairs)')
        return problems

    def _stall_reason(self, window: dict, quiet: Mapping[str, object]) -> str:
        """Return why images arrive but no frame is published."""
        if window['drops']:
            reasons = ', '.join(f'{reason} ({self._reporter.last_drop.get(reason, "")})'
                                for reason in window['drops'])
            return f'every frame is dropped: {reasons}'
        left, right = self.config.triangulation_pair
        missing = [camera for camera in (left, right) if camera in quiet]
        if missing:
            return f'images arrive but none is matched: waiting for images of ' \
                   f'{" and ".join(missing)}'
        stamps = self.arrivals.last_stamp_s
        if stamps[left] is not None and stamps[right] is not None:
            tolerance = float(getattr(self.config, 'sync_tolerance_s', 0.0))
            difference_ms = 1e3 * abs(stamps[right] - stamps[left])
            return (f'{left} and {right} images arrive but no stamps pair: last {left} '
                    f'{stamps[left]:.3f} s, {right} {stamps[right]:.3f} s, difference '
                    f'{difference_ms:.0f} ms > sync_tolerance_s {tolerance:g}')
        return 'images arrive but no frame set is complete'
