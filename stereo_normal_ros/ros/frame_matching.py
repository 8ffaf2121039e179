# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher node's work: synchronised images in, keypoint pairs and tracks out.

No rclpy here. A :class:`FrameMatcher` reads the cameras' images from their
serialized bytes (:class:`stereo_normal_ros.ros.cdr.ImageReader`: raw or
compressed), pairs them by exact stamp
(:class:`stereo_normal_ros.ros.synchronizer.ExactTimeSynchronizer`) or
nearest stamp within ``sync_tolerance_s``
(:class:`~stereo_normal_ros.ros.synchronizer.ApproximateTimeSynchronizer`),
and hands the newest complete set to a worker thread
(:class:`stereo_normal_ros.ros.frame_worker.NewestWorker`: a set waiting
while another is matched is replaced by a newer one, counted as
``frames_skipped``). Each image is decoded (:mod:`.compressed`), rectified
(:mod:`.rectification`) and its features detected in the detection threads
(OpenCV and numba release the GIL): as soon as it arrives while the worker
idles (:mod:`.early_features`: the set's first images are done by the time
its last one arrives), else when its set is matched. The worker matches the
triangulating pair along its epipolar lines
(:mod:`stereo_normal_ros.core.matching`) and, with three or more cameras,
the pair's first camera against each other one; it hands the clouds to the
``publish`` callables the node gave and reports its counters for
``/diagnostics``. Camera info of the pair that disagrees with the rig (its
focal lengths, its baseline: :mod:`stereo_normal_ros.ros.rig_agreement`, the
triangulation node's check) turns the status WARN, with both values.
"""

from concurrent.futures import ThreadPoolExecutor
import os
import time
from typing import Any, Callable, cast, Mapping

import numpy as np
from std_msgs.msg import Header

from stereo_normal_ros.core.matching import (
    Features, match_features, MatcherConfig, PairMatches, StereoMatcher)
from stereo_normal_ros.ros.camera_model import camera_model_from_info
from stereo_normal_ros.ros.cdr import ImageReader
from stereo_normal_ros.ros.compressed import compressed_to_gray, CompressedImageError
from stereo_normal_ros.ros.early_features import EarlyFeatures
from stereo_normal_ros.ros.frame_worker import NewestWorker
from stereo_normal_ros.ros.images import image_to_gray, ImageFormatError
from stereo_normal_ros.ros.matcher_config import image_topic, MATCHER_SETTINGS, MatcherNodeConfig
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS, make_point_cloud
from stereo_normal_ros.ros.rectification import Rectifier
from stereo_normal_ros.ros.reporting import (
    Arrivals, DiagnosticReport, OK, Progress, Reporter, silence_text, WARN)
from stereo_normal_ros.ros.rig_agreement import camera_info_disagreements
from stereo_normal_ros.ros.stream_stats import StreamStats
from stereo_normal_ros.ros.synchronizer import ApproximateTimeSynchronizer, ExactTimeSynchronizer

__all__ = ['CameraInfoSizeError', 'FrameMatcher', 'PAIR_FIELDS', 'track_settings']

#: Fields of ``keypoint_pairs``: the triangulation node's four, then the
#: match's descriptor distance and Lowe ratio.
PAIR_FIELDS = KEYPOINT_PAIR_FIELDS + ('score', 'ratio')


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class CameraInfoSizeError(ValueError):
    """A raw image whose size is not its camera info's (reason ``mismatched_size``)."""

    reason = 'mismatched_size'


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
    clock_ns : callable
        The node's time now, ns (the ages of published frames).

    Attributes
    ----------
    principal_points : dict
        ``{camera: (cx, cy) or None}`` from camera info.
    rectifiers : dict
        ``{camera: Rectifier}`` (with ``rectify``; empty otherwise).
    sync : ExactTimeSynchronizer or ApproximateTimeSynchronizer
        The pairing (its ``counts``, ``pending``).
    stream : StreamStats
        Rates, ages, stamp differences of the period; ``last_stamps`` per camera.
    worker : NewestWorker
        Runs the matching of the newest frame set.

    """

    def __init__(self, camera_names: tuple, config: MatcherNodeConfig, sync_queue_size: int,
                 reporter: Reporter, publish_pairs: Callable[[object], None],
                 publish_tracks: Callable[[object], None] | None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self._names = tuple(camera_names)
        self._reporter = reporter
        self._counts = reporter.counts
        self._publish_pairs = publish_pairs
        self._publish_tracks = publish_tracks
        self._pair_consumers: list = []
        self.closing = False
        self._last: dict = {}
        self.principal_points: dict[str, Any] = dict.fromkeys(self._names)
        self.models: dict[str, Any] = dict.fromkeys(self._names)
        self.rig_warnings: tuple = ()
        self.rectifiers = {camera: Rectifier() for camera in self._names} \
            if config.rectify else {}
        self._reader = ImageReader()
        self._compressed = config.image_transport == 'compressed'
        self._topics = {camera: image_topic(camera, config) +
                        ('/compressed' if self._compressed else '') for camera in self._names}
        tolerance_ns = int(round(config.sync_tolerance_s * 1e9))
        self.sync: ApproximateTimeSynchronizer | ExactTimeSynchronizer
        if tolerance_ns > 0:
            self.sync = ApproximateTimeSynchronizer(
                self._names, config.triangulation_pair[0], tolerance_ns, sync_queue_size)
        else:
            self.sync = ExactTimeSynchronizer(self._names, sync_queue_size)
        self._approximate = tolerance_ns > 0
        self.stream = StreamStats(self._names, clock_ns)
        # The pair's frames on their own (exact pairing, three or more
        # cameras): keypoint_pairs go out when another camera of the rig is
        # silent; keypoint_tracks wait for every camera.
        self._pair_sync: ExactTimeSynchronizer | None = None
        self._pair_waiting: dict = {}
        self._pair_done: tuple | None = None
        self._sync_queue_size = sync_queue_size
        self.arrivals = Arrivals(self._names)
        self._progress = Progress(2)
        # OpenCV releases the GIL: the cameras' features are detected in parallel.
        self._pool = ThreadPoolExecutor(
            max_workers=max(1, min(len(self._names), os.cpu_count() or 1)),
            thread_name_prefix='detect')
        self._early = EarlyFeatures(self._pool, self._front_half)
        self.set_config(config)
        self.worker = NewestWorker(
            lambda frames: reporter.guarded(self._on_frame_set, frames), self._on_skip,
            name='match')

    def set_config(self, config: MatcherNodeConfig) -> None:
        """Take a new config: one matcher (its own OpenCV detector) per camera."""
        self.config = config
        pair = tuple(config.triangulation_pair)
        if len(self._names) > 2 and not self._approximate and (
                self._pair_sync is None or self._pair_sync.names != pair):
            self._pair_sync = ExactTimeSynchronizer(pair, self._sync_queue_size)
            self._pair_waiting = {}
        self._matchers = {camera: StereoMatcher(config.matcher) for camera in self._names}
        # What a frame is matched with, replaced at once: an image's early
        # front half is used only with the settings it was computed with.
        self._settings = (config, self._matchers)
        self._track_settings = track_settings(config)
        self._check_rig()

    def _check_rig(self) -> None:
        """Compare the pair's camera info with the rig; log what changed (WARN while it holds)."""
        pair = tuple(self.config.triangulation_pair)
        left_model, right_model = (self.models.get(camera) for camera in pair)
        warnings = () if left_model is None or right_model is None else \
            camera_info_disagreements(pair, left_model, right_model, self.config.pair_baseline_m,
                                      self.config.focal_length_tolerance,
                                      self.config.baseline_tolerance_m)
        if warnings != self.rig_warnings:
            for text in warnings:
                self._reporter.warn(text)
            if not warnings:
                self._reporter.info(f'camera info of {" and ".join(pair)} agrees with the rig')
        self.rig_warnings = warnings

    def add_pairs_consumer(self, consume: Callable[[object], None]) -> None:
        """
        Hand every ``keypoint_pairs`` cloud to ``consume`` too, before it is published.

        For a consumer in this process (the triangulation node's pair path in
        the single-process pipeline, :mod:`stereo_normal_ros.ros.pipeline_node`):
        it gets the PointCloud2 itself, never serialized.
        """
        self._pair_consumers.append(consume)

    def shut_down(self, wait: bool = True) -> None:
        """
        Stop the matching and detection threads (``wait``: after the frame being matched).

        Without waiting, a frame still being matched is abandoned: what it
        then fails to publish (the node's publishers are going) is counted as
        ``interrupted_by_shutdown``, not as an error.
        """
        self.closing = True
        self.worker.close(wait=wait)
        self._early.clear()
        self._pool.shutdown(wait=wait, cancel_futures=True)

    def restart_sync(self) -> None:
        """Give up every incomplete frame set (the clock went back): start afresh."""
        self.sync.restart()
        if self._pair_sync is not None:
            self._pair_sync.restart()
        self._pair_waiting = {}
        self._pair_done = None
        self._early.clear()

    # -- inputs -----------------------------------------------------------

    def on_camera_info(self, msg: Any, camera: str) -> None:
        """Take a camera's principal point (and, with ``rectify``, its maps) from its info."""
        try:
            model = camera_model_from_info(msg)
            if self.rectifiers:
                self.rectifiers[camera].update(msg)
        except ValueError as exc:
            self._counts['dropped.bad_camera_info'] += 1
            self._reporter.warn_throttled(f'bad_camera_info.{camera}',
                                          f'dropped {camera}/camera_info: {exc}')
            return
        self.principal_points[camera] = model.principal_point_px
        self.models[camera] = model
        self._check_rig()

    def on_image(self, msg: Any, camera: str) -> None:
        """
        Take a camera's image; hand a complete set to the matching worker.

        ``msg``: the serialized bytes of a ``raw=True`` subscription (Image, or
        CompressedImage with ``image_transport: compressed``), or a message.
        """
        self._counts['images_received'] += 1
        if isinstance(msg, (bytes, bytearray, memoryview)):
            try:
                msg = self._reader.compressed(msg) if self._compressed else \
                    self._reader.image(msg)
            except ValueError as exc:
                self._reporter.drop('bad_message', f'{self._topics[camera]}: {exc}')
                return
        sec, nanosec = msg.header.stamp.sec, msg.header.stamp.nanosec
        stamp_ns = sec * 1_000_000_000 + nanosec
        self.stream.arrived(camera, stamp_ns)
        self.arrivals.arrived(camera, sec + 1e-9 * nanosec)
        if self.worker.idle_now and (
                not self.rectifiers or self.rectifiers[camera].maps is not None):
            self._early.start(camera, stamp_ns, msg, self._settings)
        if self._approximate:
            sets = cast(ApproximateTimeSynchronizer, self.sync).add(camera, stamp_ns, msg)
        else:
            sets = self._exact_sets(camera, (sec, nanosec), msg)
        for frames, difference_ns in sets:
            self._counts['frame_sets'] += 1
            self.stream.paired(difference_ns)
            waiting = [c for c, r in self.rectifiers.items() if r.maps is None]
            if waiting:
                self._reporter.drop('no_camera_info', f'waiting for camera info of '
                                                      f'{", ".join(waiting)} to rectify')
                continue
            self.worker.submit(frames)

    def _exact_sets(self, camera: str, stamp: tuple, msg: Any) -> list:
        """Return the sets that frame completes: every camera's, or the pair's alone."""
        frames = cast(ExactTimeSynchronizer, self.sync).add(camera, stamp, msg)
        if frames is not None:
            self._pair_waiting.pop(stamp, None)
            if self._pair_done is not None and stamp <= self._pair_done:
                # Its pair went out already, without this late camera.
                self._counts['sets_after_their_pair'] += 1
                return []
            return [(frames, 0)]
        if self._pair_sync is None or camera not in self._pair_sync.names:
            return []
        # A pair's set waits for the other cameras until the pair's next
        # stamp is complete: then a camera that has not sent its frame is
        # late or silent, and the older set is matched without it.
        pair = self._pair_sync.add(camera, stamp, msg)
        if pair is None:
            return []
        sets = []
        for older in sorted(s for s in self._pair_waiting if s < stamp):
            self._pair_done = older
            self._counts['pair_only_sets'] += 1
            sets.append((self._pair_waiting.pop(older), 0))
        self._pair_waiting[stamp] = pair
        return sets

    def _on_skip(self) -> None:
        self._counts['frames_skipped'] += 1

    def _to_gray(self, camera: str, msg: object, mono16_bit_depth: int) -> object:
        """Return the camera's grey (rectified) image, or the error that prevents it."""
        try:
            if self._compressed:
                gray = compressed_to_gray(msg, mono16_bit_depth)
            else:
                gray = image_to_gray(msg, mono16_bit_depth)
        except (ImageFormatError, CompressedImageError) as exc:
            return exc
        if self.rectifiers:
            maps = self.rectifiers[camera].maps
            assert maps is not None    # frames wait for camera info (no_camera_info)
            if gray.shape != (maps.height, maps.width):
                return CameraInfoSizeError(
                    f'image {gray.shape[1]}x{gray.shape[0]} but camera info '
                    f'{maps.width}x{maps.height}')
            gray = maps.remap(gray)
        return gray

    def _detects(self, camera: str, settings: tuple, tracks: bool) -> bool:
        """
        Whether a camera's features are matched under ``settings``.

        Every camera's for ``tracks``; else the pair's left camera's, and the
        right one's where its matcher needs them (not for the default row
        search, which looks for the left features in the right image).
        """
        config, matchers = settings
        left, right = config.triangulation_pair
        return tracks or camera == left or (
            camera == right and matchers[left].needs_features_b(config.pair_direction))

    def _front_half(self, camera: str, msg: Any, settings: tuple,
                    detect: bool | None = None) -> tuple:
        """
        Return ``(grey image or its error, features or None)`` of one camera's image.

        ``detect``: None (an image started early, its set not known yet):
        as for a set of every camera.
        """
        config, matchers = settings
        if detect is None:
            detect = self._detects(camera, settings, self._publish_tracks is not None)
        gray = self._to_gray(camera, msg, config.mono16_bit_depth)
        if isinstance(gray, Exception) or not detect:
            return gray, None
        return gray, matchers[camera].detect(gray)

    def _on_frame_set(self, frames: Mapping[str, Any]) -> None:
        try:
            self._match_set(frames)
        except Exception:   # noqa: B902 - re-raised unless the matcher is shutting down
            if not self.closing:
                raise
            self._counts['interrupted_by_shutdown'] += 1

    def _match_set(self, frames: Mapping[str, Any]) -> None:
        started = time.perf_counter()
        settings = self._settings
        config, matchers = settings
        # A set of the pair alone (another camera silent) has no tracks.
        present = tuple(camera for camera in self._names if camera in frames)
        left, right = config.triangulation_pair
        tracks = self._publish_tracks is not None and len(present) == len(self._names)
        cameras = self._names if tracks else (left, right)
        # The images' front halves started as they arrived, where they were;
        # the others' now, in parallel (OpenCV and numba release the GIL).
        early = {camera: self._early.take(camera, _stamp_ns(frames[camera]), settings)
                 for camera in present}
        late = [camera for camera in present if early[camera] is None]
        detected = [camera for camera in cameras if self._detects(camera, settings, tracks)]
        halves = dict(zip(late, self._pool.map(
            lambda camera: self._front_half(camera, frames[camera], settings,
                                            camera in detected), late)))
        for camera, future in early.items():
            if future is not None:
                halves[camera] = future.result()
        gray = {camera: halves[camera][0] for camera in present}
        for camera, image in gray.items():
            if isinstance(image, Exception):
                self._reporter.drop(getattr(image, 'reason', 'internal_error'),
                                    f'{self._topics[camera]}: {image}')
                return
        sizes = {camera: image.shape for camera, image in gray.items()}
        if len(set(sizes.values())) > 1:
            text = ', '.join(f'{c} {s[1]}x{s[0]}' for c, s in sizes.items())
            self._reporter.drop('mismatched_size', f"the cameras' images differ in size: {text}")
            return
        # Every camera in `detected` was detected, early or now.
        features: dict[str, Features] = {camera: halves[camera][1] for camera in detected}
        matches = matchers[left].match(
            gray[left], gray[right], features_a=features[left], features_b=features.get(right),
            direction=config.pair_direction)
        left_msg = frames[left]
        header = Header(frame_id=left_msg.header.frame_id)
        header.stamp.sec = left_msg.header.stamp.sec
        header.stamp.nanosec = left_msg.header.stamp.nanosec
        columns = np.empty((len(matches), len(PAIR_FIELDS)), dtype=np.float32)
        columns[:, 0:2] = matches.uv_a
        columns[:, 2:4] = matches.uv_b
        columns[:, 4] = matches.distance
        columns[:, 5] = matches.ratio
        cloud = make_point_cloud(header, columns, PAIR_FIELDS)
        self._counts['frames_published'] += 1
        self._counts['pairs_published'] += len(matches)
        if len(matches) == 0:
            self._counts['frames_without_matches'] += 1
        for consume in self._pair_consumers:
            consume(cloud)
        self._publish_pairs(cloud)
        stamp = header.stamp
        self.stream.published(stamp.sec * 1_000_000_000 + stamp.nanosec)
        if len(matches) == 0:
            self._reporter.warn_throttled(
                'no_matches',
                f'no matches in a frame: {len(features[left])} features in {left}, '
                + (f'{len(features[right])} in {right}, ' if right in features
                   else f'looked for along the rows of {right}, ')
                + f'{matches.counts["candidate_pairs"]} candidate pairs on their rows')
        if tracks:
            self._tracks(header, features, matches)
        self._last = dict(matches.counts)
        self._last['milliseconds'] = round(1e3 * (time.perf_counter() - started), 2)
        self._last['cameras_started_early'] = sum(f is not None for f in early.values())

    def _tracks(self, header: Header, features: Mapping[str, Features],
                matches: PairMatches) -> None:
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
        # (only called when there is a keypoint_tracks publisher)
        self._publish_tracks(make_point_cloud(header, columns, names))  # type: ignore[misc]
        self._counts['tracks_published'] += int(columns.shape[0])

    # -- diagnostics ------------------------------------------------------

    def counts(self) -> dict:
        """Return a copy of the frame and drop counters, the synchroniser's included."""
        counts = dict(self._counts)
        counts.update({f'sync.{k}': v for k, v in self.sync.counts.items()})
        counts['frames_without_partner'] = self.sync.unmatched()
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
        values = {
            'images_received': counts.get('images_received', 0),
            'frames_published': counts.get('frames_published', 0),
            'pairs_published': counts.get('pairs_published', 0),
            'frames_without_partner': unmatched,
        }
        values.update(sorted((k, v) for k, v in counts.items() if k not in values))
        values.update((f'last_frame.{k}', v) for k, v in self._last.items())
        values.update(self.stream.take())
        window = self._progress.update(counts, 'images_received', 'frames_published',
                                       ('frames_without_matches',))
        problems = list(self.rig_warnings) + self._problems(window, quiet_s)
        if problems:
            message = '; '.join(problems) + '; ' + message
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
        last_left, last_right = stamps[left], stamps[right]
        if last_left is not None and last_right is not None:
            tolerance = float(getattr(self.config, 'sync_tolerance_s', 0.0))
            difference_ms = 1e3 * abs(last_right - last_left)
            return (f'{left} and {right} images arrive but no stamps pair: last {left} '
                    f'{last_left:.3f} s, {right} {last_right:.3f} s, difference '
                    f'{difference_ms:.0f} ms > sync_tolerance_s {tolerance:g}')
        return 'images arrive but no frame set is complete'
