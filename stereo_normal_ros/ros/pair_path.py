# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node's pair path: camera models, the pair's rig, keypoint_pairs -> points.

No rclpy here. A :class:`PairPath` keeps the current config, every camera's
last good camera info, the triangulating pair built from them
(:func:`stereo_normal_ros.ros.triangulation_config.build_pair`) and its
kernel (:mod:`stereo_normal_ros.core.kernels`). A ``keypoint_pairs`` cloud
arrives as serialized bytes, is read in place (:mod:`stereo_normal_ros.ros.cdr`),
triangulated by one kernel pass straight into the output message's buffer
and handed, serialized, to the ``publish`` callable the node gave.
"""

import math
from typing import Any, Callable

import numpy as np

from stereo_normal_ros.core.kernels import pair_array, SignedPairKernel, triangulate_records
from stereo_normal_ros.core.kernels.pairs import warm_up
from stereo_normal_ros.ros.camera_model import (
    camera_model_from_info, CameraModel, rectify_points)
from stereo_normal_ros.ros.cdr import CloudReader, CloudRecordWriter
from stereo_normal_ros.ros.pointcloud import CloudFormatError, read_keypoint_block
from stereo_normal_ros.ros.reporting import ERROR, OK, Reporter, WARN
from stereo_normal_ros.ros.tracks import (
    add_pair_covariance, COVARIANCE_FIELDS, TrackConfig)
from stereo_normal_ros.ros.triangulation_config import build_pair, NodeConfig, PairGeometry

__all__ = ['POINT_FIELDS', 'PairPath', 'image_bounds']

POINT_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')


def image_bounds(model: CameraModel | None, margin: float) -> tuple:
    """Return (u_low, u_high, v_low, v_high) a keypoint must lie within, px (inf: unknown)."""
    if model is None or model.width <= 0 or model.height <= 0:
        return (-math.inf, math.inf, -math.inf, math.inf)
    # Pixel centres at integers: the image spans -0.5 .. size - 0.5.
    return (-0.5 - margin, model.width - 0.5 + margin,
            -0.5 - margin, model.height - 0.5 + margin)


class PairPath:
    """
    Camera models, the triangulating pair and the keypoint_pairs -> points path.

    Parameters
    ----------
    camera_names : sequence of str
        The rig's cameras.
    config : NodeConfig
        The node's config.
    track_config : TrackConfig
        Its track parameters (covariance).
    reporter : Reporter
        Counters and log lines.
    publish : callable
        Takes the serialized ``points`` message.

    Attributes
    ----------
    config, track_config
        The current configs (:meth:`set_config` replaces them).
    models : dict
        ``{camera: CameraModel or None}``: the last good camera info.
    rejected_info : dict
        ``{camera: reason}`` of cameras whose last camera info was rejected.
    pair : PairGeometry or None
        The triangulating pair, None until camera info makes a valid one.
    rig_status : str
        What the pair's state is, for /diagnostics.
    rig_level : bytes
        Its diagnostic level.
    rig_warnings : tuple of str
        Disagreements of the pair's camera info with the rig (its baseline).
    kernel : SignedPairKernel or None
        The pair's kernel.
    backend : str or None
        The kernel backend; None: the default (numba where it imports).

    """

    def __init__(self, camera_names: tuple, config: NodeConfig, track_config: TrackConfig,
                 reporter: Reporter, publish: Callable[[Any], object]) -> None:
        self.config = config
        self.track_config = track_config
        self.models: dict[str, Any] = dict.fromkeys(camera_names)
        self.rejected_info: dict = {}
        self.pair: PairGeometry | None = None
        self.rig_status = 'waiting for camera info of ' + ' and '.join(
            config.triangulation_pair)
        self.rig_level = WARN
        self.rig_warnings: tuple = ()
        self.kernel: SignedPairKernel | None = None
        self.backend: str | None = None
        self._reporter = reporter
        self._counts = reporter.counts
        self._publish = publish
        # The keypoint clouds arrive and the points leave serialized (ros/cdr.py):
        # no Python message objects on the hot path.
        self._cloud_reader = CloudReader()
        self._output = CloudRecordWriter(POINT_FIELDS)
        self._output_covariance = CloudRecordWriter(POINT_FIELDS + COVARIANCE_FIELDS)
        self._valid = np.empty(0, dtype=np.bool_)

    def set_config(self, config: NodeConfig, track_config: TrackConfig) -> None:
        """Replace the configs (then :meth:`rebuild`)."""
        self.config = config
        self.track_config = track_config

    def warm_up(self) -> None:
        """Compile the pair kernel, or load it from numba's cache, and log how it went."""
        try:
            report = warm_up()
        except Exception as exc:    # noqa: B902 - the numpy kernel gives the same bytes
            self.backend = 'numpy'
            self._reporter.warn(f'the numba kernel failed ({exc!r}); using the numpy kernel')
            return
        self._reporter.info(
            f'triangulation kernel: numba {report["version"]}, '
            f'{"loaded from cache" if report["loaded_from_cache"] else "compiled"} in '
            f'{report["seconds"]:.2f} s')

    # -- camera info and the rig ------------------------------------------

    def camera_info(self, msg: Any, camera: str) -> bool:
        """Take a camera's camera info; return whether its model changed."""
        self._counts['camera_info_received'] += 1
        try:
            model = camera_model_from_info(msg)
        except ValueError as exc:
            self._counts['dropped.bad_camera_info'] += 1
            self.rejected_info[camera] = str(exc)
            self._reporter.warn_throttled(f'bad_camera_info.{camera}',
                                          f'rejected {camera}/camera_info: {exc}')
            return False
        self.rejected_info.pop(camera, None)
        if model == self.models[camera]:
            return False
        self.models[camera] = model
        return True

    def check_update(self, config: NodeConfig) -> None:
        """Raise ValueError if ``config`` breaks a pair that camera info and the config make."""
        left, right = config.triangulation_pair
        if self.models[left] is None or self.models[right] is None:
            return
        try:
            self._pair_and_kernel(config)
        except ValueError:
            # Only a veto when the change broke it: a pair that camera info
            # alone makes invalid is reported on /diagnostics, not held
            # against unrelated parameters.
            try:
                self._pair_and_kernel(self.config)
            except ValueError:
                return
            raise

    def _pair_and_kernel(self, config: NodeConfig) -> tuple:
        """Return the pair and its kernel for ``config``; raise ValueError if invalid."""
        left, right = config.triangulation_pair
        left_model, right_model = self.models[left], self.models[right]
        pair = build_pair(config, left_model, right_model)
        kernel = SignedPairKernel.from_rig(
            pair.rig, pair.principal_point_left, pair.principal_point_right,
            max_epipolar_error_px=config.max_epipolar_error_px,
            min_disparity_px=config.min_disparity_px, min_range=config.min_range_m,
            max_range=config.max_range_m,
            image_bounds_1=image_bounds(left_model, config.image_margin_px),
            image_bounds_2=image_bounds(right_model, config.image_margin_px))
        return pair, kernel

    def rebuild(self) -> bool:
        """Rebuild the pair and its kernel; return False while camera info is missing."""
        left, right = self.config.triangulation_pair
        if self.models[left] is None or self.models[right] is None:
            self.pair = None
            missing = [c for c in (left, right) if self.models[c] is None]
            self.rig_status = 'waiting for camera info of ' + ' and '.join(missing)
            self.rig_level = WARN
            return False
        try:
            pair, kernel = self._pair_and_kernel(self.config)
        except ValueError as exc:
            self.pair = None
            self.rig_status = f'rig invalid: {exc}'
            self.rig_level = ERROR
            self._reporter.warn_throttled('rig_invalid', self.rig_status, error=True)
            return True
        for warning in pair.warnings:
            self._reporter.warn_throttled('rig_warning', warning)
        # Camera info that disagrees with the rig: WARN on /diagnostics.
        self.rig_warnings = pair.warnings
        self.kernel = kernel
        self.pair = pair
        self.rig_status = (f'ready: base {pair.rig.baseline:.4f} m, fx '
                           f'{pair.rig.focal_length:.2f} px')
        self.rig_level = OK
        return True

    # -- the hot path -----------------------------------------------------

    def on_keypoints(self, msg: Any) -> None:
        """Answer one keypoint cloud (serialized bytes, or a PointCloud2) with points."""
        self._counts['messages_received'] += 1
        if self.pair is None:
            self._reporter.drop('no_rig', self.rig_status)
            return
        # One object for the whole message: the kernel carries its rig too.
        kernel = self.kernel
        try:
            if isinstance(msg, bytes):
                msg = self._cloud_reader.read(msg)
            pairs = read_keypoint_block(msg)
        except CloudFormatError as exc:
            self._reporter.drop(exc.reason, str(exc))
            return
        except ValueError as exc:   # bytes that are no PointCloud2
            self._reporter.drop('undecodable', str(exc))
            return
        config = self.config
        if not config.keypoints_rectified:
            left, right = config.triangulation_pair
            pairs = pair_array(rectify_points(pairs[:, 0:2], self.models[left]),
                               rectify_points(pairs[:, 2:4], self.models[right]))
        n = pairs.shape[0]
        self._counts['pairs_received'] += n
        count, dense = self._fill(kernel, pairs, n)  # type: ignore[arg-type]  # with the pair
        self._publish(self._writer().serialized(msg.header.stamp, count, dense))
        self._counts['messages_published'] += 1

    def _fill(self, kernel: SignedPairKernel, pairs: np.ndarray, n: int) -> tuple:
        """Triangulate into the output message's buffer; return (points kept, dense)."""
        columns = self._writer().columns(self.config.base_frame, n)
        drop = self.config.drop_invalid
        if drop and self._valid.shape[0] < n:
            self._valid = np.empty(n, dtype=np.bool_)
        valid = self._valid[:n] if drop else None
        covariance = self.track_config.publish_covariance
        # The kernel writes packed 20-byte records: straight into the message,
        # or (with covariance fields after them) into a block copied in.
        records = np.empty((n, len(POINT_FIELDS)), dtype=np.float32) if covariance \
            else columns
        # One kernel pass: the records, NaN x, y, z where invalid, counts by reason.
        counts = triangulate_records(kernel, pairs, records, valid_out=valid,
                                     backend=self.backend)
        if covariance:
            columns[:, :len(POINT_FIELDS)] = records
        kept, dense = n, True
        if counts.valid != n:
            for reason, count in counts.invalid().items():
                if count:
                    self._counts[f'invalid_pairs.{reason}'] += count
            if drop:
                kept = counts.valid
                columns[:kept] = columns[valid]
            else:
                dense = False
        if covariance:
            add_pair_covariance(columns[:kept], kernel.rig, self.track_config.pixel_noise_px)
        return kept, dense

    def _writer(self) -> CloudRecordWriter:
        """Return the output cloud: with covariance fields or without."""
        return self._output_covariance if self.track_config.publish_covariance \
            else self._output
