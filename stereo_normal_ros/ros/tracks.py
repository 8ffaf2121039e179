# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Feature tracks over every camera of the rig, for the triangulation node.

The node hands each ``keypoint_tracks`` cloud to a :class:`TrackHandler`,
which reads it (fields ``u_<camera>, v_<camera>``, NaN where unseen),
triangulates every track over the cameras that saw it and validates the
points in one pass (:mod:`stereo_normal_ros.core.kernels.tracks`), builds the
``track_points`` cloud and keeps a window of recent tracks seen by three or
more cameras. From that window it estimates the
principal-point drift of every camera
(:func:`stereo_normal_ros.core.drift.estimate_drift`, gauge fixed on the
triangulating pair) for ``/diagnostics``, and hands it to the correction
service when it takes its observations from tracks.

No rclpy here: messages in, messages out, plain values for diagnostics.
"""

import collections
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
import math
from typing import Any, Mapping

import numpy as np

from stereo_normal_ros.core.drift import DriftEstimate, estimate_drift
from stereo_normal_ros.core.geometry import NormalStereoRig
from stereo_normal_ros.core.kernels import (
    NUMBA_UNAVAILABLE, TrackKernel, triangulate_track_records)
from stereo_normal_ros.core.kernels.tracks import INVALID_REASONS, warm_up
from stereo_normal_ros.core.nview import (
    COVARIANCE_COMPONENTS, NormalRig, pair_covariance, track_covariance)
from stereo_normal_ros.ros.camera_model import rectify_points
from stereo_normal_ros.ros.parameter_spec import check_ranges
from stereo_normal_ros.ros.pointcloud import (
    CloudFormatError, PointCloudWriter, read_reference_observations)
from stereo_normal_ros.ros.reporting import Reporter
from stereo_normal_ros.ros.rig_agreement import focal_length_disagreement
from stereo_normal_ros.ros.triangulation_config import NodeConfig, PARAMETERS, principal_point

__all__ = [
    'CORRECTION_SOURCES',
    'COVARIANCE_FIELDS',
    'DRIFT_MIN_TRACKS',
    'DRIFT_SIGNIFICANCE',
    'TRACK_POINT_FIELDS',
    'TrackConfig',
    'TrackGeometry',
    'TrackHandler',
    'add_pair_covariance',
    'build_track_geometry',
    'read_tracks',
    'track_config_from_parameters',
    'tracks_inside_images',
]

TRACK_POINT_FIELDS = ('x', 'y', 'z', 'views', 'residual_px')
COVARIANCE_FIELDS = tuple(f'cov_{name}' for name in COVARIANCE_COMPONENTS)
CORRECTION_SOURCES = ('marks', 'tracks', 'both')
#: The drift monitor warns only when an offset's excess over ``drift_warn_px``
#: is this many standard errors.
DRIFT_SIGNIFICANCE = 3.0
#: Tracks of three or more views the window needs before the drift is estimated.
DRIFT_MIN_TRACKS = 100
# Statuses from this one on passed every test but the residual's: the drift
# window takes them (the residual is what the drift explains).
_RESIDUAL_STATUS = INVALID_REASONS.index('residual')


@dataclass(frozen=True)
class TrackConfig:
    """
    The node's parameters of tracks, covariance and the drift monitor, validated.

    Attributes mirror the parameters of the same name.

    """

    publish_covariance: bool
    pixel_noise_px: float
    max_track_residual_px: float
    drift_window_tracks: int
    drift_warn_px: float
    correction_source: str


def track_config_from_parameters(values: Mapping[str, Any]) -> TrackConfig:
    """
    Build and validate the track config from parameter values.

    Parameters
    ----------
    values : mapping str -> object
        Parameter name to value (the node's declared parameters).

    Returns
    -------
    TrackConfig

    Raises
    ------
    ValueError
        Naming the parameter and what is wrong with it.

    """
    check_ranges(PARAMETERS, values)
    numbers = {key: float(values[key])
               for key in ('pixel_noise_px', 'max_track_residual_px', 'drift_warn_px')}
    window = int(values['drift_window_tracks'])
    source = str(values['correction_source'])
    if source not in CORRECTION_SOURCES:
        raise ValueError(f'correction_source must be one of {", ".join(CORRECTION_SOURCES)}, '
                         f'got {source!r}')
    return TrackConfig(publish_covariance=bool(values['publish_covariance']),
                       drift_window_tracks=window, correction_source=source, **numbers)


@dataclass(frozen=True, eq=False)
class TrackGeometry:
    """
    Every camera of the rig, ready for the n-view core.

    Attributes
    ----------
    rig : NormalRig
        All cameras, image units rectified pixels.
    principal_points : ndarray, shape (n, 2)
        Principal points used (camera info or override, plus correction), px.
    reference_pair : tuple of 2 int
        Indices of the triangulating pair (the drift's gauge reference).

    """

    rig: NormalRig
    principal_points: np.ndarray
    reference_pair: tuple


def build_track_geometry(config: NodeConfig, models: Mapping[str, Any]) -> TrackGeometry:
    """
    Build the n-camera rig from the config and every camera's model.

    Parameters
    ----------
    config : stereo_normal_ros.ros.triangulation_config.NodeConfig
        The validated node config.
    models : mapping str -> CameraModel or None
        Camera info of every camera of ``config.camera_names``.

    Returns
    -------
    TrackGeometry

    Raises
    ------
    ValueError
        If a camera has no camera info yet, the focal lengths differ beyond
        ``focal_length_tolerance`` (naming the cameras), or the centres are
        not in one plane orthogonal to the axis (naming the camera).

    """
    names = config.camera_names
    missing = [name for name in names if models.get(name) is None]
    if missing:
        raise ValueError('waiting for camera info of ' + ' and '.join(missing))
    focal = np.array([models[name].focal_length_px for name in names])
    low, high = int(np.argmin(focal)), int(np.argmax(focal))
    disagreement = focal_length_disagreement((names[low], names[high]), focal[low],
                                             focal[high], config.focal_length_tolerance)
    if disagreement:
        raise ValueError(f'not a normal rig: {disagreement}')
    rig = NormalRig.from_geometry(
        [config.positions[name] for name in names], config.optical_axis,
        config.image_x_axis, float(focal.mean()), camera_names=names,
        tolerance=config.normal_tolerance)
    centres = np.stack([principal_point(config, name, models[name]) for name in names])
    centres.setflags(write=False)
    pair = tuple(names.index(name) for name in config.triangulation_pair)
    return TrackGeometry(rig=rig, principal_points=centres, reference_pair=pair)


def read_tracks(msg: Any, camera_names: Sequence[str]) -> np.ndarray:
    """
    Read feature tracks from a PointCloud2 (one point per track).

    Parameters
    ----------
    msg : sensor_msgs.msg.PointCloud2
        Fields ``u_<camera>, v_<camera>`` (FLOAT32 or FLOAT64) for two or
        more of the rig's cameras, pixels, NaN where unseen; read as
        :func:`~stereo_normal_ros.ros.pointcloud.read_reference_observations`.
    camera_names : sequence of str
        The rig's cameras, in the order of the result's second axis.

    Returns
    -------
    numpy.ndarray, shape (N, n, 2), float64
        Pixels of track t in camera k at ``[t, k]``; NaN where unseen or the
        camera has no fields.

    Raises
    ------
    CloudFormatError
        As ``read_reference_observations``, and ``missing_field`` when
        fewer than two cameras have fields.

    """
    present = {field.name for field in msg.fields}
    cameras = [name for name in camera_names if f'u_{name}' in present]
    tracks = read_reference_observations(msg, camera_names)
    if len(cameras) < 2:
        raise CloudFormatError(
            'missing_field', f'keypoint_tracks needs the fields u_<camera>, v_<camera> of two '
            f'or more of the cameras {", ".join(camera_names)}; it has those of '
            f'{", ".join(cameras) or "none"}')
    return tracks


def tracks_inside_images(tracks: np.ndarray, camera_names: Sequence[str],
                         models: Mapping[str, Any], margin_px: float) -> np.ndarray | None:
    """
    Return where every keypoint of a track lies within its camera's image.

    The convention of the pairs' check: pixel centres at integers, so a
    keypoint is inside when ``-0.5 - margin <= u <= width - 0.5 + margin``
    and the same for ``v`` with the height. Only the cameras that see the
    track (both coordinates finite) are checked, and only those whose camera
    info gives the image size (width and height > 0).

    Parameters
    ----------
    tracks : ndarray, shape (N, n, 2)
        Pixels as received (before any rectification), NaN where unseen.
    camera_names : sequence of str
        The rig's cameras, in the order of the second axis.
    models : mapping str -> CameraModel or None
        Camera info of the cameras.
    margin_px : float
        How far outside the image a keypoint may still lie, px.

    Returns
    -------
    ndarray of bool, shape (N,), or None
        None when no camera has an image size (nothing to check).

    """
    inside = None
    low = -0.5 - margin_px
    for index, name in enumerate(camera_names):
        model = models.get(name)
        if model is None or model.width <= 0 or model.height <= 0:
            continue
        u, v = tracks[:, index, 0], tracks[:, index, 1]
        within = (u >= low) & (u <= model.width - 0.5 + margin_px)
        within &= (v >= low) & (v <= model.height - 0.5 + margin_px)
        # NaN compares false: an unseen camera (a coordinate not finite) is not checked.
        within |= ~(np.isfinite(u) & np.isfinite(v))
        inside = within if inside is None else inside & within
    return inside


def add_pair_covariance(columns: np.ndarray, rig: NormalStereoRig, pixel_noise_px: float) -> None:
    """Fill ``columns[:, 5:11]`` with the covariance of the pair points in ``columns``."""
    pair_covariance(rig, columns[:, 0:3], columns[:, 3], pixel_noise_px, out=columns[:, 5:11])


@dataclass(frozen=True, eq=False)
class _DriftReport:
    """The drift monitor's latest finding, for diagnostics."""

    level: str              # 'ok', 'warn', 'collecting', 'undetermined'
    text: str
    estimate: DriftEstimate | None
    warnings: tuple         # camera indices above the limit with significance


class TrackHandler:
    """
    The node's tracks: geometry, per-message processing and the drift window.

    Parameters
    ----------
    camera_names : sequence of str
        The rig's cameras.
    counts : collections.Counter
        The node's counters; tracks add ``track_messages_received``,
        ``track_messages_published``, ``tracks_received`` and
        ``invalid_tracks.<reason>``.

    """

    def __init__(self, camera_names: Iterable[str], counts: collections.Counter) -> None:
        self._names = tuple(camera_names)
        self._counts = counts
        self.geometry: TrackGeometry | None = None
        self.status: str = 'waiting for camera info'
        self._window: collections.deque[np.ndarray] = collections.deque()
        self._window_count = 0
        self._version = 0
        self._report: _DriftReport | None = None
        self._report_key: tuple | None = None
        # One reused output message each, without and with the covariance fields.
        self._writers = {False: PointCloudWriter(TRACK_POINT_FIELDS),
                         True: PointCloudWriter(TRACK_POINT_FIELDS + COVARIANCE_FIELDS)}
        self._status = np.empty(0, dtype=np.uint8)
        self._kernel = None
        self._kernel_key = None
        self._backend: str | None = None    # the default: numba where it imports

    # -- geometry ----------------------------------------------------------

    def rebuild(self, config: NodeConfig, models: Mapping[str, Any]) -> str | None:
        """Rebuild the n-camera rig; return an error text (None when ready)."""
        try:
            self.geometry = build_track_geometry(config, models)
        except ValueError as exc:
            self.geometry = None
            self.status = str(exc)
            return None if self.status.startswith('waiting') else self.status
        finally:
            self._version += 1
        rig = self.geometry.rig
        self.status = f'ready: {rig.camera_count} cameras, fx {rig.focal_length:.2f} px'
        return None

    def prepare_kernel(self) -> tuple[bool, str]:
        """
        Compile the kernel for the rig's number of cameras, or load it from numba's cache.

        Where numba cannot be imported, or fails, the numpy reference runs
        (the same bytes).

        Returns
        -------
        is_warning : bool
            True when the numpy kernel runs.
        line : str
            What to log, once, at start-up.

        """
        if NUMBA_UNAVAILABLE:
            return True, NUMBA_UNAVAILABLE
        try:
            report = warm_up((len(self._names),))
        except Exception as exc:    # noqa: B902 - the numpy kernel gives the same bytes
            self._backend = 'numpy'
            return True, f'the numba tracks kernel failed ({exc!r}); using the numpy kernel'
        how = 'loaded from cache' if report['loaded_from_cache'] else 'compiled'
        line = (f'tracks kernel: numba {report["version"]}, {len(self._names)} cameras, '
                f'{how} in {report["seconds"]:.2f} s')
        if report['cache_error']:
            line += f' (not cached: {report["cache_error"]})'
        return False, line

    # -- messages ----------------------------------------------------------

    def answer(self, msg: object, config: NodeConfig, track_config: TrackConfig,
               models: Mapping[str, Any], reporter: Reporter) -> object | None:
        """
        Answer one ``keypoint_tracks`` message: its ``track_points`` cloud, or None.

        None when it is dropped (no rig yet, a cloud that cannot be read):
        counted by reason and logged through ``reporter``.
        """
        self._counts['track_messages_received'] += 1
        if self.geometry is None:
            reporter.drop('no_rig', f'keypoint_tracks: {self.status}')
            return None
        try:
            return self.process(msg, config, track_config, models)
        except CloudFormatError as exc:
            reporter.drop(exc.reason, f'keypoint_tracks: {exc}')
            return None
        except ValueError as exc:   # the rig's kernel constants overflow
            reporter.drop('no_rig', f'keypoint_tracks: {exc}')
            return None

    def process(self, msg: Any, config: NodeConfig, track_config: TrackConfig,
                models: Mapping[str, Any]) -> Any:
        """
        Triangulate one ``keypoint_tracks`` message into a ``track_points`` cloud.

        The cloud is written in place into a message the next call reuses:
        publish it (publishing serialises it) before the next message.

        Raises
        ------
        CloudFormatError
            If the cloud cannot be read (the node drops it, counted by reason).

        """
        tracks = read_tracks(msg, self._names)
        outside = None
        if not config.keypoints_rectified:
            # Image bounds hold for the pixels as received, not the rectified ones.
            inside = tracks_inside_images(tracks, self._names, models, config.image_margin_px)
            outside = None if inside is None or inside.all() else ~inside
            for index, name in enumerate(self._names):
                if np.isfinite(tracks[:, index, 0]).any():
                    tracks[:, index] = rectify_points(tracks[:, index], models[name])
        self._counts['tracks_received'] += tracks.shape[0]
        writer = self._writers[track_config.publish_covariance]
        count, dense = self._fill(writer, tracks, outside, config, track_config, models)
        return writer.message(msg.header.stamp, config.base_frame, count, dense)

    def _fill(self, writer, tracks, outside, config, track_config, models):
        """Triangulate into the output message's buffer; return (points kept, dense)."""
        n = tracks.shape[0]
        columns = writer.columns(n)
        if self._status.shape[0] < n:
            self._status = np.empty(max(n, 2 * self._status.shape[0]), dtype=np.uint8)
        status = self._status[:n]
        counts = triangulate_track_records(self._track_kernel(config, track_config, models),
                                           tracks, columns, status_out=status, outside=outside,
                                           backend=self._backend)
        # The window keeps the most recent tracks: copy no more than it holds.
        keep = np.flatnonzero((status >= _RESIDUAL_STATUS) & (columns[:, 3] >= 3.0))
        self._remember(tracks[keep[-track_config.drift_window_tracks:]], track_config)
        if track_config.publish_covariance:
            track_covariance(self.geometry.rig, columns[:, 0:3],
                             np.isfinite(tracks).all(axis=2), track_config.pixel_noise_px,
                             out=columns[:, 5:11])
        if counts.valid == n:
            return n, True
        for reason, count in counts.invalid().items():
            if count:
                self._counts[f'invalid_tracks.{reason}'] += count
        if not config.drop_invalid:
            return n, False
        columns[:counts.valid] = columns[status == len(INVALID_REASONS)]
        return counts.valid, True

    def _track_kernel(self, config, track_config, models):
        """Return the kernel of the current rig, config and image sizes (rebuilt on change)."""
        sizes = tuple((0, 0) if models.get(name) is None else
                      (models[name].width, models[name].height) for name in self._names)
        key = (self.geometry, config, track_config.max_track_residual_px, sizes)
        old = self._kernel_key
        if old is None or old[0] is not key[0] or old[1] is not key[1] or old[2:] != key[2:]:
            self._kernel = TrackKernel.from_rig(
                self.geometry.rig, self.geometry.principal_points,
                max_residual_px=track_config.max_track_residual_px,
                min_depth=config.min_range_m, max_depth=config.max_range_m,
                # Raw pixels are checked before rectification, in process().
                image_sizes=sizes if config.keypoints_rectified else None,
                image_margin_px=config.image_margin_px)
            self._kernel_key = key
        return self._kernel

    # -- the drift window ----------------------------------------------------

    def _remember(self, tracks, track_config):
        if tracks.shape[0] == 0:
            return
        limit = track_config.drift_window_tracks
        self._window.append(tracks[-limit:])
        self._window_count += min(tracks.shape[0], limit)
        while self._window_count - self._window[0].shape[0] >= limit:
            self._window_count -= self._window.popleft().shape[0]
        excess = self._window_count - limit
        if excess > 0:
            self._window[0] = self._window[0][excess:]
            self._window_count = limit
        self._version += 1

    def window(self) -> np.ndarray:
        """Return the stored tracks of three or more views, (M, n, 2) rectified px."""
        if not self._window:
            return np.empty((0, len(self._names), 2))
        return np.concatenate(self._window)

    def clear(self) -> int:
        """Empty the window; return how many tracks it held."""
        count = self._window_count
        self._window.clear()
        self._window_count = 0
        self._version += 1
        return count

    def drift(self, track_config: TrackConfig) -> _DriftReport:
        """Return the drift monitor's finding on the current window (cached)."""
        key = (self._version, track_config)
        if self._report is not None and self._report_key == key:
            return self._report
        self._report_key = key
        geometry = self.geometry
        count = self._window_count
        if len(self._names) < 3:
            self._report = _DriftReport(
                'undetermined', f'undetermined: the drift needs three or more cameras, the rig '
                f'has {len(self._names)}', None, ())
            return self._report
        if geometry is None or count < DRIFT_MIN_TRACKS:
            self._report = _DriftReport(
                'collecting', f'collecting: {count} of {DRIFT_MIN_TRACKS} tracks seen by '
                'three or more cameras', None, ())
            return self._report
        try:
            estimate = estimate_drift(
                geometry.rig, self.window(), principal_points=geometry.principal_points,
                reference_pair=geometry.reference_pair,
                max_residual_px=track_config.max_track_residual_px)
        except ValueError as exc:
            self._report = _DriftReport('undetermined', f'undetermined: {exc}', None, ())
            return self._report
        hits = tuple(estimate.exceeding(track_config.drift_warn_px, DRIFT_SIGNIFICANCE))
        if hits:
            errors = estimate.along_offset_error_px()
            parts = []
            for k in hits:
                du, dv = estimate.offsets_px[k]
                length = math.hypot(du, dv)
                sigmas = (length - track_config.drift_warn_px) / errors[k]
                parts.append(f'{self._names[k]} off by ({du:+.2f}, {dv:+.2f}) px '
                             f'({length:.2f} px > drift_warn_px {track_config.drift_warn_px:g} '
                             f'px by {sigmas:.0f} standard errors)')
            text = 'principal point drift: ' + '; '.join(parts)
            self._report = _DriftReport('warn', text, estimate, hits)
        else:
            self._report = _DriftReport(
                'ok', f'ok: every offset within {track_config.drift_warn_px:g} px (or not '
                f'significantly beyond) over {estimate.tracks_used} tracks', estimate, ())
        return self._report

    def correction_tracks(self, track_config: TrackConfig) -> np.ndarray:
        """
        Return the window's inlier tracks for the correction, (M, n, 2) rectified px.

        The tracks the drift estimate kept (the outliers with its offsets
        taken out are left out); all stored tracks when it has none.
        """
        tracks = self.window()
        report = self.drift(track_config)
        if report.estimate is not None:
            return tracks[report.estimate.inliers]
        return tracks

    # -- diagnostics ---------------------------------------------------------

    def diagnostic_values(self, track_config: TrackConfig) -> tuple[str | None, dict[str, Any]]:
        """Return ``(warning text or None, {key: value})`` for ``/diagnostics``."""
        report = self.drift(track_config)
        values = {
            'tracks_rig': self.status,
            'drift_status': report.text,
            'drift_window_tracks': self._window_count,
        }
        estimate = report.estimate
        if estimate is not None:
            values['drift_tracks_used'] = estimate.tracks_used
            values['drift_tracks_rejected'] = estimate.tracks_rejected
            values['drift_noise_px'] = f'{estimate.noise_px:.3f}'
            for k, name in enumerate(self._names):
                if estimate.observed[k]:
                    du, dv = estimate.offsets_px[k]
                    su, sv = estimate.standard_error_px[k]
                    values[f'drift.{name}'] = f'{du:+.3f} {dv:+.3f} px (se {su:.3f} {sv:.3f})'
        return (report.text if report.level == 'warn' else None), values
