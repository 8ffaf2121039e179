# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher node's configuration: parameters in, a validated frozen config out.

Pure Python and numpy (no rclpy). The rig parameters (``camera_names``,
``triangulation_pair``, ``cameras.<name>.position``, ``optical_axis``,
``image_x_axis``) have the names and meaning of the triangulation node's;
the matcher settings are the fields of
:class:`stereo_normal_ros.core.matching.MatcherConfig`.
"""

from dataclasses import dataclass, fields

import numpy as np

from stereo_normal_ros.core.geometry import NormalStereoRig
from stereo_normal_ros.core.matching import MatcherConfig
from stereo_normal_ros.ros.config import rig_cameras

__all__ = ['MATCHER_SETTINGS', 'MatcherNodeConfig', 'PairLine',
           'matcher_config_from_parameters']

#: Names of the matcher settings (the MatcherConfig fields), in order.
MATCHER_SETTINGS = tuple(f.name for f in fields(MatcherConfig))


@dataclass(frozen=True, eq=False)
class PairLine:
    """
    The epipolar geometry between the reference camera and another camera.

    Attributes
    ----------
    camera : str
        The other camera.
    direction : ndarray, shape (2,)
        Unit image direction of ``uv_reference - uv_camera`` for a point in
        front of the rig (from the centres and axes).
    baseline_ratio : float
        This base's length over the triangulating pair's.

    """

    camera: str
    direction: np.ndarray
    baseline_ratio: float


@dataclass(frozen=True, eq=False)
class MatcherNodeConfig:
    """
    Everything the matcher node needs from its parameters, validated.

    Attributes
    ----------
    camera_names : tuple of str
        The rig's cameras (two or more).
    triangulation_pair : tuple of 2 str
        The cameras called left and right in ``keypoint_pairs``.
    matcher : MatcherConfig
        Detection and matching settings.
    pair_direction : ndarray, shape (2,)
        Epipolar direction of the triangulating pair ((1, 0): horizontal).
    track_lines : tuple of PairLine
        For every camera other than the pair's: its epipolar geometry with
        the pair's first camera (the tracks' reference).
    mono16_bit_depth : int
        Significant bits of mono16 images.

    """

    camera_names: tuple
    triangulation_pair: tuple
    matcher: MatcherConfig
    pair_direction: np.ndarray
    track_lines: tuple
    mono16_bit_depth: int


def matcher_config_from_parameters(values):
    """
    Build and validate the matcher node's config from parameter values.

    Parameters
    ----------
    values : mapping str -> object
        Parameter name to value: the rig parameters, every name of
        `MATCHER_SETTINGS`, ``mono16_bit_depth`` and ``normal_tolerance``.

    Returns
    -------
    MatcherNodeConfig

    Raises
    ------
    ValueError
        Naming the parameter and what is wrong with it.

    """
    names, pair, positions = rig_cameras(values)
    tolerance = float(values.get('normal_tolerance', 1e-6))
    reference, second = pair

    def line(camera):
        try:
            rig = NormalStereoRig.from_geometry(
                positions[reference], positions[camera], values['optical_axis'],
                values['image_x_axis'], 1.0, tolerance=tolerance)
        except ValueError as exc:
            raise ValueError(f'cameras {reference!r} and {camera!r}: {exc}') from None
        direction = np.array(rig.epipolar_direction)
        direction.setflags(write=False)
        return rig.baseline, direction

    pair_baseline, pair_direction = line(second)
    tracks = []
    for camera in names:
        if camera in pair:
            continue
        baseline, direction = line(camera)
        tracks.append(PairLine(camera=camera, direction=direction,
                               baseline_ratio=baseline / pair_baseline))
    settings = {}
    for name in MATCHER_SETTINGS:
        if name in values and values[name] is not None:
            settings[name] = values[name]
    matcher = MatcherConfig.from_mapping(settings)
    depth = values.get('mono16_bit_depth', 16)
    if isinstance(depth, bool) or not isinstance(depth, int) or not 9 <= depth <= 16:
        raise ValueError(f'mono16_bit_depth must be an integer in 9..16, got {depth!r}')
    return MatcherNodeConfig(
        camera_names=names, triangulation_pair=pair, matcher=matcher,
        pair_direction=pair_direction, track_lines=tuple(tracks),
        mono16_bit_depth=int(depth))
