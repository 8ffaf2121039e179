# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The matcher node's parameters and configuration: specs in, a frozen config out.

Pure Python and numpy (no rclpy). :data:`PARAMETERS` describes every
parameter the node declares. The rig parameters (``camera_names``,
``triangulation_pair``, ``cameras.{camera}.position``, ``optical_axis``,
``image_x_axis``, ``normal_tolerance``) are the triangulation node's
(:data:`stereo_normal_ros.ros.rig_config.RIG_PARAMETERS`), and so are
``focal_length_tolerance`` and ``baseline_tolerance_m``
(:data:`stereo_normal_ros.ros.rig_agreement.TOLERANCE_PARAMETERS`: how far
the pair's camera info may disagree with the rig before the status is
WARN); the matcher settings are the fields of
:class:`stereo_normal_ros.core.matching.MatcherConfig`, with its defaults and ranges.
"""

from dataclasses import dataclass, fields
import math
from typing import Any, Mapping

import numpy as np

from stereo_normal_ros.core.geometry import NormalStereoRig
from stereo_normal_ros.core.matching import DETECTORS, MatcherConfig
from stereo_normal_ros.ros.parameter_spec import check_ranges, ParameterSpec
from stereo_normal_ros.ros.rig_agreement import TOLERANCE_PARAMETERS
from stereo_normal_ros.ros.rig_config import AUTOSTART, rig_cameras, RIG_PARAMETERS

__all__ = ['IMAGE_TRANSPORTS', 'MATCHER_SETTINGS', 'MatcherNodeConfig', 'NODE_NAME',
           'PARAMETERS', 'PairLine', 'image_topic', 'matcher_config_from_parameters']

NODE_NAME = 'stereo_keypoint_matcher'

#: The image transports the matcher subscribes (image_transport's names).
IMAGE_TRANSPORTS = ('raw', 'compressed')

#: Names of the matcher settings (the MatcherConfig fields), in order.
MATCHER_SETTINGS = tuple(f.name for f in fields(MatcherConfig))

# name: (description, range or None); the defaults are MatcherConfig's, the
# ranges those MatcherConfig checks.
_SETTINGS = {
    'detector': ('feature detector: ' + '; '.join(f'{k}: {v}' for k, v in DETECTORS.items()),
                 None),
    'max_features': ('features kept per image after grid bucketing', (1, 1_000_000)),
    'grid_columns': ('bucketing grid columns (each cell keeps its strongest features)',
                     (1, 1000)),
    'grid_rows': ('bucketing grid rows', (1, 1000)),
    'candidate_factor': ('ORB with several levels and SIFT are asked for this many times '
                         'max_features candidates (one ORB level, AKAZE: all they find)',
                         (1.0, 100.0)),
    'orb_levels': ('ORB pyramid levels (1: one scale, FAST then rotated BRIEF)', (1, 16)),
    'orb_scale_factor': ('ORB pyramid decimation ratio', (1.0 + 1e-6, 4.0)),
    'fast_threshold': ('FAST threshold of ORB, intensity levels', (1, 254)),
    'corner_threshold': ("FAST threshold of the row search's corners, intensity levels",
                         (1, 254)),
    'max_row_difference_px': ('largest distance across the base (rows) of a candidate pair, '
                              'px', (0.0, 1e4)),
    'min_disparity_px': ('smallest disparity along the base (u_left - u_right), px',
                         (-1e5, 1e5)),
    'max_disparity_px': ('largest disparity along the base (u_left - u_right), px',
                         (-1e5, 1e5)),
    'ratio': ("Lowe's ratio: best distance < ratio * second best on the same line",
              (1e-6, 1.0)),
    'uniqueness_ratio': ('row search: 1 - best correlation < uniqueness_ratio * (1 - second '
                         'best more than 1 px away)', (1e-6, 1.0)),
    'search_step_px': ('row search: sampling step of its correlation patch, px (at most '
                       'patch_radius_px)', (1, 15)),
    'cross_check': ('keep only mutual best matches (left-right check)', None),
    'subpixel': ('refine the disparity by patch correlation along the row', None),
    'patch_radius_px': ('half size of the refinement patch, px', (1, 15)),
    'search_radius_px': ('refinement search around the descriptor match, px', (1, 16)),
    'min_correlation': ('smallest accepted correlation of the refinement', (-1.0, 1.0)),
}
_KIND = {bool: 'bool', int: 'integer', float: 'double', str: 'string'}
_DEFAULTS = MatcherConfig()
_RIG = {spec.name: spec for spec in RIG_PARAMETERS + TOLERANCE_PARAMETERS}

#: Every parameter of the matcher node, in declaration order (the
#: per-camera ``cameras.{camera}.position`` last).
PARAMETERS = (
    _RIG['camera_names'],
    _RIG['triangulation_pair'],
    _RIG['optical_axis'],
    _RIG['image_x_axis'],
    _RIG['normal_tolerance'],
    _RIG['focal_length_tolerance'],
    _RIG['baseline_tolerance_m'],
    ParameterSpec('mono16_bit_depth', 'integer', 16,
                  'significant bits of mono16 images (scaled to 8 bits for detection)', 9, 16),
    ParameterSpec('image_transport', 'string', 'raw',
                  'raw: sensor_msgs/Image on <camera>/<image>; compressed: '
                  'sensor_msgs/CompressedImage (JPEG or PNG) on <camera>/<image>/compressed',
                  read_only=True),
    ParameterSpec('rectify', 'bool', False,
                  'false: subscribe <camera>/image_rect; true: subscribe <camera>/image_raw '
                  'and rectify it with the camera info (K, D, R, P; plumb_bob, '
                  'rational_polynomial, equidistant)', read_only=True),
    ParameterSpec('sync_tolerance_s', 'double', 0.0,
                  '0: pair identical stamps; > 0: pair the first camera of triangulation_pair '
                  'with the nearest frames of the others within this many seconds',
                  0.0, 10.0, read_only=True),
    ParameterSpec('sync_queue_size', 'integer', 10,
                  'incomplete stamps kept while waiting for every camera', 1, 1000,
                  read_only=True),
    ParameterSpec('image_qos_depth', 'integer', 5, 'history depth of the image subscriptions',
                  1, 1000, read_only=True),
    ParameterSpec('keypoint_qos_depth', 'integer', 10,
                  'history depth of the keypoint_pairs and keypoint_tracks publishers '
                  '(reliable)', 1, 100000, read_only=True),
    ParameterSpec('diagnostics_period_s', 'double', 1.0, 'period of /diagnostics, s',
                  0.01, 3600.0, read_only=True),
    *(ParameterSpec(name, _KIND[type(getattr(_DEFAULTS, name))], getattr(_DEFAULTS, name),
                    text, *(limits or (None, None)))
      for name, (text, limits) in _SETTINGS.items()),
    AUTOSTART,
    _RIG['cameras.{camera}.position'],
)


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
    image_transport : str
        One of `IMAGE_TRANSPORTS`.
    rectify : bool
        Whether raw images are rectified with the camera info.
    sync_tolerance_s : float
        0: exact stamps; above: approximate pairing within it.
    pair_baseline_m : float
        Distance of the pair's configured centres, m.
    focal_length_tolerance, baseline_tolerance_m : float
        How far the pair's camera info may disagree with the rig before the
        status is WARN (:mod:`stereo_normal_ros.ros.rig_agreement`).

    """

    camera_names: tuple
    triangulation_pair: tuple
    matcher: MatcherConfig
    pair_direction: np.ndarray
    track_lines: tuple
    mono16_bit_depth: int
    image_transport: str = 'raw'
    rectify: bool = False
    sync_tolerance_s: float = 0.0
    pair_baseline_m: float = math.nan
    focal_length_tolerance: float = _RIG['focal_length_tolerance'].default
    baseline_tolerance_m: float = _RIG['baseline_tolerance_m'].default


def matcher_config_from_parameters(values: Mapping[str, Any]) -> MatcherNodeConfig:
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
    check_ranges(PARAMETERS, values)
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
        with np.errstate(over='ignore', under='ignore'):
            ratio = baseline / pair_baseline
        if not (math.isfinite(ratio) and ratio > 0.0):
            raise ValueError(
                f'cameras.{camera}.position: its base to {reference!r} ({baseline!r} m) over '
                f'the pair base ({pair_baseline!r} m) overflows or underflows ({ratio!r})')
        tracks.append(PairLine(camera=camera, direction=direction, baseline_ratio=ratio))
    settings = {}
    for name in MATCHER_SETTINGS:
        if name in values and values[name] is not None:
            settings[name] = values[name]
    matcher = MatcherConfig.from_mapping(settings)
    for track in tracks:
        # The track lines search this base's disparity range: the pair's, scaled.
        widest = track.baseline_ratio * max(abs(matcher.min_disparity_px),
                                            abs(matcher.max_disparity_px), 1.0)
        if not math.isfinite(widest) or widest > 1e9:
            raise ValueError(
                f'cameras.{track.camera}.position: its base is {track.baseline_ratio:.6g} '
                f'times the pair base, which makes its disparity range ({widest:.6g} px) '
                'overflow; the cameras are too far apart for the pair')
    depth = values.get('mono16_bit_depth', 16)
    transport = values.get('image_transport') or 'raw'
    if transport not in IMAGE_TRANSPORTS:
        raise ValueError(f'image_transport must be one of {", ".join(IMAGE_TRANSPORTS)}, '
                         f'got {transport!r}')
    return MatcherNodeConfig(
        camera_names=names, triangulation_pair=pair, matcher=matcher,
        pair_direction=pair_direction, track_lines=tuple(tracks),
        mono16_bit_depth=int(depth), image_transport=transport,
        rectify=bool(values.get('rectify') or False),
        sync_tolerance_s=float(values.get('sync_tolerance_s') or 0.0),
        pair_baseline_m=float(pair_baseline),
        **{spec.name: float(spec.default if values.get(spec.name) is None else values[spec.name])
           for spec in TOLERANCE_PARAMETERS})


def image_topic(camera: str, config: MatcherNodeConfig) -> str:
    """Return the relative image topic of ``camera`` before ``/compressed`` (rect or raw)."""
    return f'{camera}/image_raw' if config.rectify else f'{camera}/image_rect'
