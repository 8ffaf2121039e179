# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The rig parameters both nodes share, and how both read them.

Pure Python and numpy (no rclpy). :data:`RIG_PARAMETERS` are the specs of
``camera_names``, ``triangulation_pair``, ``optical_axis``,
``image_x_axis``, ``normal_tolerance`` and ``cameras.{camera}.position``:
the triangulation node and the matcher declare the same ones, and the
shipped parameter file gives them once, in its ``/**`` section. Both also
declare :data:`AUTOSTART` (how the managed node starts).
"""

from typing import Any, Mapping

import numpy as np

from stereo_normal_ros.ros.parameter_spec import ParameterSpec

__all__ = ['AUTOSTART', 'RIG_PARAMETERS', 'frozen_vector', 'rig_cameras']

#: The rig's parameters, in declaration order (the per-camera one last).
RIG_PARAMETERS = (
    ParameterSpec('camera_names', 'string_array', None,
                  'the rig cameras (two or more); each has cameras.<name>.* parameters and '
                  'the <name>/* topics of the node', read_only=True),
    ParameterSpec('triangulation_pair', 'string_array', None,
                  'the two cameras called left and right in keypoint_pairs'),
    ParameterSpec('optical_axis', 'double_array', [1.0, 0.0, 0.0],
                  'common optical axis (camera z) in the base frame'),
    ParameterSpec('image_x_axis', 'double_array', [0.0, -1.0, 0.0],
                  'image x axis (camera x, right) in the base frame; '
                  'y = optical_axis x image_x_axis'),
    ParameterSpec('normal_tolerance', 'double', 1e-6,
                  'largest |cos| between a base and the optical axis', low=0.0, high=0.5),
    ParameterSpec('cameras.{camera}.position', 'double_array', None,
                  'projection centre of camera {camera}, base frame, m'),
)

#: Whether a managed node configures and activates itself at start.
AUTOSTART = ParameterSpec(
    'autostart', 'bool', True,
    'true: configure and activate at start (ros2 run, plain launch); false: stay '
    'unconfigured for a lifecycle manager or ros2 lifecycle set', read_only=True)


def frozen_vector(value: Any, size: int, name: str) -> np.ndarray:
    """
    Return ``value`` as a read-only float64 vector of ``size`` finite numbers.

    Raises
    ------
    ValueError
        Naming the parameter ``name`` and the value, if it is not that.

    """
    array = np.asarray(value, dtype=np.float64).reshape(-1)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be {size} finite numbers, got {list(np.ravel(value))}')
    array.setflags(write=False)
    return array


def rig_cameras(values: Mapping[str, Any]) -> tuple[tuple, tuple, dict]:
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
        positions[name] = frozen_vector(values[key], 3, key)
    return names, pair, positions
