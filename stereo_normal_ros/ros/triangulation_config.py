# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node's parameters and configuration: specs in, a frozen config out.

Pure Python and numpy (no rclpy). :data:`PARAMETERS` describes every
parameter the node declares (the rig's come from
:mod:`stereo_normal_ros.ros.rig_config`); the node hands
:func:`config_from_parameters` a mapping of parameter names to values, and
:func:`build_pair` the camera models of the triangulating pair, and trusts
what comes back.
"""

from dataclasses import dataclass
import math
import types
from typing import Any, Mapping, TYPE_CHECKING

import numpy as np

from stereo_normal_ros.core.geometry import NormalStereoRig
from stereo_normal_ros.core.kernels import SignedPairKernel
from stereo_normal_ros.core.kernels.runtime import float32_limit
from stereo_normal_ros.ros.parameter_spec import check_ranges, ParameterSpec
from stereo_normal_ros.ros.rig_agreement import (
    baseline_disagreement, focal_length_disagreement, TOLERANCE_PARAMETERS)
from stereo_normal_ros.ros.rig_config import AUTOSTART, frozen_vector, rig_cameras, RIG_PARAMETERS

if TYPE_CHECKING:     # a hint only: camera_model loads sensor_msgs
    from stereo_normal_ros.ros.camera_model import CameraModel

__all__ = ['NODE_NAME', 'NodeConfig', 'PARAMETERS', 'PairGeometry', 'build_pair',
           'config_from_parameters', 'principal_point', 'rig_cameras']

NODE_NAME = 'stereo_normal_triangulation'

_S = ParameterSpec
_RIG = {spec.name: spec for spec in RIG_PARAMETERS + TOLERANCE_PARAMETERS}

#: Every parameter of the triangulation node, in declaration order (the
#: per-camera ones, ``cameras.{camera}.*``, after the others).
PARAMETERS = (
    _S('base_frame', 'string', 'base_link',
       'frame of the published points (the base frame the camera positions and axes are '
       'given in)'),
    _RIG['camera_names'],
    _RIG['optical_axis'],
    _RIG['image_x_axis'],
    _RIG['triangulation_pair'],
    _S('keypoints_rectified', 'bool', True,
       'true: keypoints are rectified pixels (camera info P is used); false: raw pixels, '
       'undistorted and rectified with K, D, R, P'),
    _S('max_epipolar_error_px', 'double', 1.0,
       'pairs whose mismatch across the base exceeds this are invalid, px', 0.0, 1e6),
    _S('min_disparity_px', 'double', 0.0,
       'pairs with a smaller (signed) disparity are invalid, px', 0.0, 1e6),
    _S('min_range_m', 'double', 0.0,
       'points closer than this along the optical axis are invalid (rover body, wrong '
       'matches with a huge disparity), m', 0.0, 1e12),
    _S('max_range_m', 'double', 100.0,
       'points deeper than this along the optical axis are invalid, m', 1e-6, 1e12),
    _S('image_margin_px', 'double', 1.0,
       'pairs and tracks with a keypoint farther than this outside the image of camera '
       'info (width x height) are invalid, px', 0.0, 1e9),
    _S('drop_invalid', 'bool', False,
       'true: leave invalid pairs out of points; false: publish them with x, y, z = NaN'),
    _RIG['focal_length_tolerance'],
    _RIG['baseline_tolerance_m'],
    _RIG['normal_tolerance'],
    _S('keypoint_qos_depth', 'integer', 10,
       'history depth of the reliable keypoint_pairs subscription and of the points '
       'publisher (a recorder may fall as far behind)', 1, 100000, read_only=True),
    _S('reference_observations_file', 'string', '',
       'YAML file of reference observations (the correct-principal-points format) whose '
       'marks are in the store; changing it replaces them, empty: none'),
    _S('correction_iterations', 'integer', 3,
       'Gauss-Newton iterations of the principal-point correction after the first step',
       0, 100),
    _S('correction_report_file', 'string', '',
       'where ~/correct_principal_points writes its full JSON report (per-mark residuals, '
       'singular values, verification); empty: nowhere'),
    _S('diagnostics_period_s', 'double', 1.0, 'period of /diagnostics, s', 0.01, 3600.0,
       read_only=True),
    # Tracks over every camera, covariance, the principal-point drift monitor.
    _S('max_track_residual_px', 'double', 1.0,
       'tracks whose RMS residual per degree of freedom exceeds this are invalid, px',
       1e-6, 1e6),
    _S('publish_covariance', 'bool', False,
       'true: points and track_points carry float32 cov_xx, cov_xy, cov_xz, cov_yy, '
       'cov_yz, cov_zz (m^2, base frame)'),
    _S('pixel_noise_px', 'double', 0.3,
       'standard deviation of the keypoint noise per coordinate, for the covariance, px',
       1e-6, 1e3),
    # The low end is the drift monitor's DRIFT_MIN_TRACKS (ros/tracks.py).
    _S('drift_window_tracks', 'integer', 5000,
       'the drift monitor estimates principal-point offsets from this many recent tracks '
       'seen by three or more cameras', 100, 1000000),
    _S('drift_warn_px', 'double', 1.0,
       'diagnostics warn when a principal-point offset exceeds this by 3 standard errors, px',
       0.0, 1e3),
    _S('correction_source', 'string', 'marks',
       'observations of ~/correct_principal_points: marks (reference_observations), '
       'tracks (the drift window of keypoint_tracks) or both'),
    AUTOSTART,
    _RIG['cameras.{camera}.position'],
    _S('cameras.{camera}.principal_point_override', 'double_array', [math.nan],
       'principal point of camera {camera} to use instead of camera info, [cx, cy] px; [] '
       '(or [nan]): use camera info'),
    _S('cameras.{camera}.principal_point_correction', 'double_array', [0.0, 0.0],
       'offset added to the principal point of camera {camera}, [dx, dy] px (set by '
       '~/correct_principal_points)'),
)


@dataclass(frozen=True, eq=False)
class NodeConfig:
    """
    Everything the node needs from its parameters, validated.

    Attributes
    ----------
    base_frame : str
        Frame of the published points.
    camera_names : tuple of str
        The rig's cameras (two or more).
    positions : mapping str -> ndarray, shape (3,)
        Projection centres, base frame, metres.
    optical_axis, image_x_axis, image_y_axis : ndarray, shape (3,)
        Unit camera z, x and y axes in the base frame (orthonormalised).
    triangulation_pair : tuple of 2 str
        The cameras called left and right in ``keypoint_pairs``.
    principal_point_overrides : mapping str -> ndarray (2,) or None
        Principal point to use instead of camera info's, pixels.
    principal_point_corrections : mapping str -> ndarray, shape (2,)
        Offsets added to each camera's principal point, pixels.

    The remaining attributes mirror the parameters of the same name.

    """

    base_frame: str
    camera_names: tuple
    positions: types.MappingProxyType
    optical_axis: np.ndarray
    image_x_axis: np.ndarray
    image_y_axis: np.ndarray
    triangulation_pair: tuple
    keypoints_rectified: bool
    max_epipolar_error_px: float
    min_disparity_px: float
    min_range_m: float
    max_range_m: float
    image_margin_px: float
    drop_invalid: bool
    focal_length_tolerance: float
    baseline_tolerance_m: float
    normal_tolerance: float
    principal_point_overrides: types.MappingProxyType
    principal_point_corrections: types.MappingProxyType
    correction_iterations: int
    reference_observations_file: str
    correction_report_file: str

    def anchors(self) -> np.ndarray:
        """Return the centres projected onto the image plane axes (n, 2), metres."""
        axes = np.stack([self.image_x_axis, self.image_y_axis])
        return np.stack([axes @ self.positions[name] for name in self.camera_names])


def config_from_parameters(values: Mapping[str, Any]) -> NodeConfig:
    """
    Build and validate the node config from parameter values.

    Parameters
    ----------
    values : mapping str -> object
        Parameter name to value, as declared by the node (``cameras.<name>.
        position`` etc. for every camera of ``camera_names``).

    Returns
    -------
    NodeConfig

    Raises
    ------
    ValueError
        Naming the parameter and what is wrong with it, e.g. a rig that is
        not normal (the base of a pair not orthogonal to the optical axis).

    """
    check_ranges(PARAMETERS, values)
    names, pair, positions = rig_cameras(values)
    overrides, corrections = {}, {}
    for name in names:
        key = f'cameras.{name}.principal_point_override'
        # Unset: [] or the declared default [nan] (a parameter cannot be None).
        override = list(values.get(key) or [])
        unset = not override or (len(override) == 1 and math.isnan(override[0]))
        overrides[name] = None if unset else frozen_vector(override, 2, key)
        key = f'cameras.{name}.principal_point_correction'
        corrections[name] = frozen_vector(values.get(key) or [0.0, 0.0], 2, key)
    tolerance = float(values['normal_tolerance'])
    # Validate the rig's geometry now (the focal length comes later from
    # camera info and does not affect it): every pair must be normal.
    # All centres in one plane orthogonal to the axis makes every pair normal.
    rigs = []
    for name in names[1:]:
        if np.array_equal(positions[names[0]], positions[name]):
            raise ValueError(f'cameras {names[0]!r} and {name!r} have the same position '
                             f'{positions[name].tolist()}')
        try:
            rigs.append(NormalStereoRig.from_geometry(
                positions[names[0]], positions[name], values['optical_axis'],
                values['image_x_axis'], 1.0, tolerance=tolerance))
        except ValueError as exc:
            raise ValueError(f'cameras {names[0]!r} and {name!r}: {exc}') from None
    first = rigs[0]
    limits = {key: float(values[key]) for key in (
        'max_epipolar_error_px', 'min_disparity_px', 'min_range_m', 'max_range_m',
        'focal_length_tolerance', 'baseline_tolerance_m', 'image_margin_px')}
    if not limits['min_range_m'] < limits['max_range_m']:
        raise ValueError(f'min_range_m ({limits["min_range_m"]:g}) must be less than '
                         f'max_range_m ({limits["max_range_m"]:g})')
    for name in names:
        # What the kernel subtracts from float32 pixels: override (or camera
        # info's, checked when it comes) plus correction, in float32 range.
        base = overrides[name] if overrides[name] is not None else np.zeros(2)
        with np.errstate(over='ignore'):
            total = base + corrections[name]
        if not all(math.isfinite(float32_limit(v)) for v in total):
            raise ValueError(
                f'cameras.{name}.principal_point_override + principal_point_correction '
                f'= {total.tolist()} overflows (beyond float32, the type of the pixels)')
    # The pair's kernel constants, with a unit focal length until camera info
    # gives the real one (checked again then): what overflows is refused now.
    pair_rig = NormalStereoRig.from_geometry(
        positions[pair[0]], positions[pair[1]], values['optical_axis'],
        values['image_x_axis'], 1.0, tolerance=tolerance)
    centres = [np.zeros(2) if overrides[c] is None else np.asarray(overrides[c]) for c in pair]
    SignedPairKernel.from_rig(
        pair_rig, centres[0], centres[1],
        max_epipolar_error_px=limits['max_epipolar_error_px'],
        min_disparity_px=limits['min_disparity_px'], min_range=limits['min_range_m'],
        max_range=limits['max_range_m'])
    iterations = int(values['correction_iterations'])
    base_frame = str(values['base_frame'])
    if not base_frame:
        raise ValueError('base_frame must not be empty')
    return NodeConfig(
        base_frame=base_frame, camera_names=names,
        positions=types.MappingProxyType(positions),
        optical_axis=first.optical_axis, image_x_axis=first.image_x_axis,
        image_y_axis=first.image_y_axis, triangulation_pair=pair,
        keypoints_rectified=bool(values['keypoints_rectified']),
        drop_invalid=bool(values['drop_invalid']), normal_tolerance=tolerance,
        principal_point_overrides=types.MappingProxyType(overrides),
        principal_point_corrections=types.MappingProxyType(corrections),
        correction_iterations=iterations,
        reference_observations_file=str(values.get('reference_observations_file') or ''),
        correction_report_file=str(values.get('correction_report_file') or ''),
        **limits)


@dataclass(frozen=True, eq=False)
class PairGeometry:
    """
    The triangulating pair, ready for the geometry core.

    Attributes
    ----------
    rig : NormalStereoRig
        Rig constants; image units are rectified pixels.
    principal_point_left, principal_point_right : ndarray, shape (2,)
        Principal points used (camera info or override, plus correction), px.
    warnings : tuple of str
        Disagreements worth a warning (e.g. camera-info baseline vs centres).

    """

    rig: NormalStereoRig
    principal_point_left: np.ndarray
    principal_point_right: np.ndarray
    warnings: tuple


def principal_point(config: NodeConfig, name: str, model: 'CameraModel | None') -> np.ndarray:
    """
    Return the principal point (2,) px of camera ``name``.

    The override if set, else camera info's rectified one (``P``), plus the
    configured correction. ``model`` may be None when an override is set.
    """
    override = config.principal_point_overrides[name]
    if override is None:
        if model is None:
            raise ValueError(f'no camera info received yet for camera {name!r}')
        base = np.asarray(model.principal_point_px, dtype=np.float64)
    else:
        base = override
    return base + config.principal_point_corrections[name]


def build_pair(config: NodeConfig, left_model: 'CameraModel',
               right_model: 'CameraModel') -> PairGeometry:
    """
    Build the triangulating pair from the config and the pair's camera models.

    Parameters
    ----------
    config : NodeConfig
        The validated node config.
    left_model, right_model : stereo_normal_ros.ros.camera_model.CameraModel
        Camera info of the pair's first and second camera.

    Returns
    -------
    PairGeometry

    Raises
    ------
    ValueError
        If the two focal lengths differ beyond ``focal_length_tolerance``
        (not a normal pair), or the rig is invalid.

    """
    pair = config.triangulation_pair
    left, right = pair
    f_left = float(left_model.focal_length_px)
    f_right = float(right_model.focal_length_px)
    focal = focal_length_disagreement(pair, f_left, f_right, config.focal_length_tolerance)
    if focal:
        raise ValueError(f'not a normal pair: {focal}')
    rig = NormalStereoRig.from_geometry(
        config.positions[left], config.positions[right], config.optical_axis,
        config.image_x_axis, 0.5 * (f_left + f_right), tolerance=config.normal_tolerance)
    baseline = baseline_disagreement(pair, left_model, right_model, rig.baseline,
                                     config.baseline_tolerance_m)
    warnings = [baseline] if baseline else []
    pp_left = principal_point(config, left, left_model)
    pp_right = principal_point(config, right, right_model)
    for name, array in ((left, pp_left), (right, pp_right)):
        if not all(math.isfinite(float32_limit(v)) for v in array):
            raise ValueError(f'the principal point of {name} (camera info or override, plus '
                             f'correction) {array.tolist()} overflows float32')
        array.setflags(write=False)
    return PairGeometry(rig=rig, principal_point_left=pp_left,
                        principal_point_right=pp_right, warnings=tuple(warnings))
