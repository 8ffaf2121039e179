# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The node's configuration: parameters in, a validated frozen config out.

Pure Python and numpy (no rclpy): the node hands :func:`config_from_parameters`
a mapping of parameter names to values, and :func:`build_pair` the camera
models of the triangulating pair, and trusts what comes back.
"""

from dataclasses import dataclass
import math
import types

import numpy as np

from stereo_normal_ros.core.geometry import NormalStereoRig

__all__ = ['NodeConfig', 'PairGeometry', 'build_pair', 'config_from_parameters',
           'principal_point', 'rig_cameras']


def _frozen_vector(value, size, name):
    array = np.asarray(value, dtype=np.float64).reshape(-1)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be {size} finite numbers, got {list(np.ravel(value))}')
    array.setflags(write=False)
    return array


def rig_cameras(values):
    """
    Return ``(camera_names, triangulation_pair, {camera: position})``, validated.

    What both nodes' configs read the same way: two or more distinct camera
    names, a pair of two of them, and every camera's ``cameras.<name>.position``
    (three finite numbers, metres; read-only float64 arrays).

    Raises
    ------
    ValueError
        Naming the parameter and what is wrong with it.

    """
    names = tuple(values.get('camera_names') or ())
    if len(names) < 2:
        raise ValueError(f'camera_names must name two or more cameras, got {list(names)}')
    if len(set(names)) != len(names) or not all(names):
        raise ValueError(f'camera_names must be distinct non-empty names, got {list(names)}')
    pair = tuple(values.get('triangulation_pair') or ())
    if len(pair) != 2 or pair[0] == pair[1] or not set(pair) <= set(names):
        raise ValueError(f'triangulation_pair must name two different cameras of '
                         f'camera_names {list(names)}, got {list(pair)}')
    positions = {}
    for name in names:
        key = f'cameras.{name}.position'
        if values.get(key) is None:
            raise ValueError(f'parameter {key} is not set (the projection centre of camera '
                             f'{name!r}, base frame, metres)')
        positions[name] = _frozen_vector(values[key], 3, key)
    return names, pair, positions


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

    def anchors(self):
        """Return the centres projected onto the image plane axes (n, 2), metres."""
        axes = np.stack([self.image_x_axis, self.image_y_axis])
        return np.stack([axes @ self.positions[name] for name in self.camera_names])


def config_from_parameters(values):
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
    names, pair, positions = rig_cameras(values)
    overrides, corrections = {}, {}
    for name in names:
        key = f'cameras.{name}.principal_point_override'
        # Unset: [] or the declared default [nan] (a parameter cannot be None).
        override = list(values.get(key) or [])
        unset = not override or (len(override) == 1 and math.isnan(override[0]))
        overrides[name] = None if unset else _frozen_vector(override, 2, key)
        key = f'cameras.{name}.principal_point_correction'
        corrections[name] = _frozen_vector(values.get(key) or [0.0, 0.0], 2, key)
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
    limits = {}
    for key in ('max_epipolar_error_px', 'min_disparity_px', 'min_range_m', 'max_range_m',
                'focal_length_tolerance', 'baseline_tolerance_m', 'image_margin_px'):
        limits[key] = float(values[key])
        if not limits[key] >= 0.0:
            raise ValueError(f'{key} must be >= 0, got {values[key]!r}')
    if not limits['max_range_m'] > 0.0:
        raise ValueError(f'max_range_m must be > 0, got {values["max_range_m"]!r}')
    if not limits['min_range_m'] < limits['max_range_m']:
        raise ValueError(f'min_range_m ({limits["min_range_m"]:g}) must be less than '
                         f'max_range_m ({limits["max_range_m"]:g})')
    iterations = int(values['correction_iterations'])
    if iterations < 0:
        raise ValueError(f'correction_iterations must be >= 0, got {iterations}')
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


def principal_point(config, name, model):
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


def build_pair(config, left_model, right_model):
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
    left, right = config.triangulation_pair
    f_left = float(left_model.focal_length_px)
    f_right = float(right_model.focal_length_px)
    mismatch = abs(f_left - f_right) / max(f_left, f_right)
    if mismatch > config.focal_length_tolerance:
        raise ValueError(
            f'not a normal pair: focal lengths differ, {left} fx = {f_left:g} px, '
            f'{right} fx = {f_right:g} px (relative difference {mismatch:.3g} > '
            f'focal_length_tolerance {config.focal_length_tolerance:g})')
    rig = NormalStereoRig.from_geometry(
        config.positions[left], config.positions[right], config.optical_axis,
        config.image_x_axis, 0.5 * (f_left + f_right), tolerance=config.normal_tolerance)
    warnings = []
    # A horizontal pair has its baseline in Tx = -P[0,3]/P[0,0], a vertical one
    # in Ty = -P[1,3]/P[1,1] (REP-104); any direction: the length of (Tx, Ty).
    info_baseline = math.hypot(float(right_model.baseline_m) - float(left_model.baseline_m),
                               float(right_model.baseline_y_m) - float(left_model.baseline_y_m))
    if abs(info_baseline - rig.baseline) > config.baseline_tolerance_m:
        warnings.append(
            f'camera info baseline |(Tx, Ty)| = {info_baseline:.4f} m (-P[0,3]/P[0,0], '
            f'-P[1,3]/P[1,1] of {right}) disagrees with the configured centres '
            f'({rig.baseline:.4f} m apart) by more than baseline_tolerance_m '
            f'{config.baseline_tolerance_m:g}')
    pp_left = principal_point(config, left, left_model)
    pp_right = principal_point(config, right, right_model)
    for array in (pp_left, pp_right):
        array.setflags(write=False)
    return PairGeometry(rig=rig, principal_point_left=pp_left,
                        principal_point_right=pp_right, warnings=tuple(warnings))
