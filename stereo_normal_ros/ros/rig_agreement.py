# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Camera info against the rig: the pair's focal lengths and its baseline.

Pure Python (no rclpy). Both nodes check the triangulating pair's camera
info against the configured rig with these functions and these two
parameters (:data:`TOLERANCE_PARAMETERS`, declared by each node):

- :func:`focal_length_disagreement`: the pair's ``fx`` differ by more than
  ``focal_length_tolerance`` (relative). The triangulation node refuses such
  a pair (it is not normal); the matcher warns and goes on matching.
- :func:`baseline_disagreement`: the camera-info baseline (``Tx``, ``Ty`` of
  ``P``, REP-104) and the distance of the configured centres differ by more
  than ``baseline_tolerance_m``. Both nodes warn (the centres are what the
  points are computed from).

Each returns the disagreement in words, with both values, or ``''``.
"""

import math
from typing import Any

from stereo_normal_ros.ros.parameter_spec import ParameterSpec

__all__ = ['TOLERANCE_PARAMETERS', 'baseline_disagreement', 'camera_info_disagreements',
           'focal_length_disagreement']

#: ``focal_length_tolerance`` and ``baseline_tolerance_m``, as both nodes declare them.
TOLERANCE_PARAMETERS = (
    ParameterSpec('focal_length_tolerance', 'double', 1e-3,
                  'largest relative fx difference of the pair for it to count as normal',
                  0.0, 1.0),
    ParameterSpec('baseline_tolerance_m', 'double', 0.005,
                  'warn when the camera-info baseline (Tx, Ty of P) and the centres differ '
                  'by more, m', 0.0, 1e6),
)


def focal_length_disagreement(pair: tuple, f_left: float, f_right: float,
                              tolerance: float) -> str:
    """
    Return how the pair's focal lengths disagree beyond ``tolerance`` (relative), or ''.

    Parameters
    ----------
    pair : tuple of 2 str
        The cameras (``triangulation_pair``).
    f_left, f_right : float
        Their camera-info ``fx``, px.
    tolerance : float
        ``focal_length_tolerance``.

    """
    f_left, f_right = float(f_left), float(f_right)
    mismatch = abs(f_left - f_right) / max(f_left, f_right)
    if not mismatch > tolerance:
        return ''
    left, right = pair
    return (f'focal lengths differ, {left} fx = {f_left:g} px, {right} fx = {f_right:g} px '
            f'(relative difference {mismatch:.3g} > focal_length_tolerance {tolerance:g})')


def baseline_disagreement(pair: tuple, left_model: Any, right_model: Any,
                          rig_baseline_m: float, tolerance_m: float) -> str:
    """
    Return how the camera-info baseline disagrees with the centres beyond ``tolerance_m``, or ''.

    A horizontal pair has its baseline in ``Tx = -P[0,3]/P[0,0]``, a vertical
    one in ``Ty = -P[1,3]/P[1,1]`` (REP-104); any direction: the length of
    ``(Tx, Ty)`` of the second camera relative to the first.

    Parameters
    ----------
    pair : tuple of 2 str
        The cameras (``triangulation_pair``).
    left_model, right_model : stereo_normal_ros.ros.camera_model.CameraModel
        Their camera info (``baseline_m``, ``baseline_y_m``).
    rig_baseline_m : float
        The distance of the configured centres, m.
    tolerance_m : float
        ``baseline_tolerance_m``.

    """
    info_baseline = math.hypot(float(right_model.baseline_m) - float(left_model.baseline_m),
                               float(right_model.baseline_y_m) - float(left_model.baseline_y_m))
    if not abs(info_baseline - rig_baseline_m) > tolerance_m:
        return ''
    return (f'camera info baseline |(Tx, Ty)| = {info_baseline:.4f} m (-P[0,3]/P[0,0], '
            f'-P[1,3]/P[1,1] of {pair[1]}) disagrees with the configured centres '
            f'({rig_baseline_m:.4f} m apart) by more than baseline_tolerance_m '
            f'{tolerance_m:g}')


def camera_info_disagreements(pair: tuple, left_model: Any, right_model: Any,
                              rig_baseline_m: float, focal_length_tolerance: float,
                              baseline_tolerance_m: float) -> tuple:
    """Return every disagreement of the pair's camera info with the rig (tuple of str)."""
    texts = (focal_length_disagreement(pair, left_model.focal_length_px,
                                       right_model.focal_length_px, focal_length_tolerance),
             baseline_disagreement(pair, left_model, right_model, rig_baseline_m,
                                   baseline_tolerance_m))
    return tuple(text for text in texts if text)
