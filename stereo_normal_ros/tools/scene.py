# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
A synthetic rover scene for the demo and the tests: the rig, the terrain, the truth.

The rig comes from the node's parameter file (``config/stereo_normal.yaml``):
camera centres, optical axis, image x axis, the triangulating pair. Every
camera gets the same pinhole intrinsics (1280 x 720 px, fx = fy = 700 px,
principal point (640, 360) px by default); some cameras' *true* principal
points can be off from what their camera info says (the top camera by
(+3, -2) px by default), which is what the principal-point correction has to
find.

The terrain in front of the rover (base frame, REP-103: x forward, y left,
z up) is flat ground with a little roughness plus a few rocks (half
ellipsoids up to 1 m high), 2-15 m ahead and +-4 m to the side. A frame is
N matched keypoint pairs of terrain points visible in both cameras of the
pair, with Gaussian pixel noise in both images and a few wrong matches (the
right point replaced by a random point on roughly the same row). The same
features tracked over every camera of the rig make a frame of tracks (the
other cameras' pixels noisy too, NaN where a feature is outside their
image). Reference marks (3-10 m ahead) are seen by every camera of the rig.

Image coordinates follow the node's model: a base-frame point ``r`` seen by
the camera with centre ``K`` is at pixel
``(cx, cy) + fx M (r - K) / (ζ0 · (r - K))`` with ``M = [iᵀ; jᵀ]``.

Occlusion is not modelled. Everything random comes from a
``numpy.random.Generator`` the caller passes (seeded
``np.random.default_rng``). This module is numpy (and the maths' rig); the
messages of a scene are built by :mod:`stereo_normal_ros.tools.scene_messages`.
"""

from dataclasses import dataclass
import math
import pathlib
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike
from stereo_normal_ros.core.geometry import NormalStereoRig
from stereo_normal_ros.ros.parameter_file import load_node_parameters as read_node_parameters

__all__ = [
    'DEFAULT_MARK_NOISE_PX',
    'DEFAULT_PIXEL_NOISE_PX',
    'DEFAULT_PRINCIPAL_POINT_ERRORS_PX',
    'DEFAULT_WRONG_MATCH_FRACTION',
    'KeypointFrame',
    'NODE_NAME',
    'ReferenceMarks',
    'RoverScene',
    'SceneCamera',
    'TrackFrame',
    'load_node_parameters',
    'simulate_frame',
    'simulate_reference_marks',
    'simulate_tracks',
]

#: Name of the node whose parameters the scene reads.
NODE_NAME = 'stereo_normal_triangulation'

DEFAULT_IMAGE_SIZE_PX = (1280, 720)
DEFAULT_FOCAL_LENGTH_PX = 700.0
DEFAULT_PRINCIPAL_POINT_PX = (640.0, 360.0)
#: True principal point minus the one camera info states, per camera, pixels.
DEFAULT_PRINCIPAL_POINT_ERRORS_PX = {'top': (3.0, -2.0)}
DEFAULT_PIXEL_NOISE_PX = 0.3
DEFAULT_WRONG_MATCH_FRACTION = 0.03
DEFAULT_MARK_NOISE_PX = 0.05

# Terrain: ahead (base x) and lateral (base y) extent, metres.
_AHEAD_M = (2.0, 15.0)
_LATERAL_M = 4.0
_GROUND_ROUGHNESS_M = 0.03
_ROCK_FRACTION = 0.3
_ROCK_COUNT = 12
_ROCK_RADIUS_M = (0.15, 0.5)
_ROCK_MAX_HEIGHT_M = 1.0
# Reference marks: ahead and height ranges, metres; image margin, pixels.
_MARK_AHEAD_M = (3.0, 10.0)
_MARK_HEIGHT_M = (0.0, 2.0)
_MARK_MARGIN_PX = 20.0
# A wrong match's right point: row offset range, pixels, and the least
# distance from the right point it replaces.
_WRONG_ROW_OFFSET_PX = 3.0
_WRONG_MIN_SHIFT_PX = 3.0


def load_node_parameters(path: Union[str, pathlib.Path]) -> Dict[str, Any]:
    """
    Read the node's ``ros__parameters`` from a ROS 2 parameter YAML file.

    Parameters
    ----------
    path : str or pathlib.Path
        A parameter file with the keys under
        ``stereo_normal_triangulation: ros__parameters:`` (or
        ``/stereo_normal_triangulation``) and ``/**`` (merged as rclpy does,
        :func:`stereo_normal_ros.ros.parameter_file.node_parameters`).

    Returns
    -------
    dict
        The parameters, nested as in the file.

    Raises
    ------
    OSError
        If the file cannot be read.
    ValueError
        If it is not YAML or holds no parameters for the node.

    """
    return read_node_parameters(path, NODE_NAME)


@dataclass(frozen=True, eq=False)
class SceneCamera:
    """
    One simulated camera: where it is and what its camera info says.

    Attributes
    ----------
    name : str
        Camera name (``cameras.<name>`` in the parameters).
    position_m : numpy.ndarray, shape (3,)
        Projection centre, base frame, metres.
    focal_length_px : float
        fx = fy of the rectified image, pixels.
    principal_point_px : numpy.ndarray, shape (2,)
        (cx, cy) as the camera info states it, pixels.
    principal_point_error_px : numpy.ndarray, shape (2,)
        True principal point minus `principal_point_px`, pixels: the images
        are made with the true one.
    width_px, height_px : int
        Image size, pixels.
    projection_tx_px : float
        ``P[0, 3]`` of the camera info: ``-fx * B`` for the right camera of
        the triangulating pair, 0 for the others.

    """

    name: str
    position_m: np.ndarray
    focal_length_px: float
    principal_point_px: np.ndarray
    principal_point_error_px: np.ndarray
    width_px: int
    height_px: int
    projection_tx_px: float

    @property
    def true_principal_point_px(self) -> np.ndarray:
        """Principal point the images are made with, shape (2,), pixels."""
        return self.principal_point_px + self.principal_point_error_px


def _frozen_vector(value, shape, name):
    array = np.array(value, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f'{name} must have shape {shape}, got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class RoverScene:
    """
    The simulated rig and terrain.

    Build it with :meth:`from_parameters` or :meth:`from_config_file`.

    Attributes
    ----------
    base_frame : str
        Frame of the points (``base_frame`` parameter).
    camera_names : tuple of str
        The rig's cameras, in parameter order.
    cameras : tuple of SceneCamera
        Same order as `camera_names`.
    optical_axis, image_x_axis, image_y_axis : numpy.ndarray, shape (3,)
        Unit ``ζ0``, ``i`` and ``j = ζ0 × i`` in the base frame.
    triangulation_pair : tuple of (str, str)
        The (left, right) cameras of the keypoint pairs.
    pair_rig : NormalStereoRig
        The triangulating pair's rig (focal length in pixels).
    max_epipolar_error_px : float
        The node's limit on the epipolar error, pixels.
    depth_limits_m : tuple of (float, float)
        The node's ``min_range_m`` and ``max_range_m`` (depth along the axis).
    rocks : numpy.ndarray, shape (K, 4)
        Rock centre x, y on the ground, radius and height, metres.

    """

    base_frame: str
    camera_names: Tuple[str, ...]
    cameras: Tuple[SceneCamera, ...]
    optical_axis: np.ndarray
    image_x_axis: np.ndarray
    image_y_axis: np.ndarray
    triangulation_pair: Tuple[str, str]
    pair_rig: NormalStereoRig
    max_epipolar_error_px: float
    depth_limits_m: Tuple[float, float]
    rocks: np.ndarray

    @classmethod
    def from_parameters(
            cls, parameters: Mapping[str, Any], rng: np.random.Generator, *,
            focal_length_px: float = DEFAULT_FOCAL_LENGTH_PX,
            image_size_px: Tuple[int, int] = DEFAULT_IMAGE_SIZE_PX,
            principal_point_px: Sequence[float] = DEFAULT_PRINCIPAL_POINT_PX,
            principal_point_errors_px: Optional[Mapping[str, Sequence[float]]] = None,
    ) -> 'RoverScene':
        """
        Build the scene from the node's parameters.

        Parameters
        ----------
        parameters : dict
            The node's ``ros__parameters`` (see :func:`load_node_parameters`).
        rng : numpy.random.Generator
            Source of the rocks' layout.
        focal_length_px : float, optional
            fx = fy of every camera, pixels.
        image_size_px : tuple of (int, int), optional
            (width, height), pixels.
        principal_point_px : array_like, shape (2,), optional
            (cx, cy) every camera info states, pixels.
        principal_point_errors_px : dict, optional
            Camera name -> (du, dv): true minus stated principal point,
            pixels. ``DEFAULT_PRINCIPAL_POINT_ERRORS_PX`` (top camera
            (+3, -2)) when None; names not in the rig are ignored.

        Returns
        -------
        RoverScene

        Raises
        ------
        ValueError
            If a parameter is missing or malformed, the pair is not two
            distinct rig cameras, or some camera pair is not normal.

        """
        try:
            names = tuple(str(name) for name in parameters['camera_names'])
            cameras = parameters['cameras']
            positions = {name: cameras[name]['position'] for name in names}
            optical_axis = parameters['optical_axis']
            image_x_axis = parameters['image_x_axis']
            pair = tuple(str(name) for name in parameters['triangulation_pair'])
        except (KeyError, TypeError) as exc:
            raise ValueError(f'node parameters lack {exc}: need camera_names, '
                             'cameras.<name>.position, optical_axis, image_x_axis and '
                             'triangulation_pair') from None
        if len(pair) != 2 or pair[0] == pair[1] or not set(pair) <= set(names):
            raise ValueError(f'triangulation_pair must be two distinct cameras of {names}, '
                             f'got {pair}')
        focal = float(focal_length_px)
        width, height = (int(v) for v in image_size_px)
        centre = _frozen_vector(principal_point_px, (2,), 'principal_point_px')
        errors = (DEFAULT_PRINCIPAL_POINT_ERRORS_PX if principal_point_errors_px is None
                  else principal_point_errors_px)
        pair_rig = NormalStereoRig.from_geometry(
            positions[pair[0]], positions[pair[1]], optical_axis, image_x_axis, focal)
        for name in names:
            if name != pair[0]:
                # Validates that every camera forms a normal pair with the left one.
                NormalStereoRig.from_geometry(
                    positions[pair[0]], positions[name], optical_axis, image_x_axis, focal)
        built = []
        for name in names:
            tx = -focal * pair_rig.baseline if name == pair[1] else 0.0
            built.append(SceneCamera(
                name=name,
                position_m=_frozen_vector(positions[name], (3,), f'cameras.{name}.position'),
                focal_length_px=focal, principal_point_px=centre,
                principal_point_error_px=_frozen_vector(
                    errors.get(name, (0.0, 0.0)), (2,), f'principal point error of {name}'),
                width_px=width, height_px=height, projection_tx_px=tx))
        return cls(
            base_frame=str(parameters.get('base_frame', 'base_link')),
            camera_names=names, cameras=tuple(built),
            optical_axis=pair_rig.optical_axis, image_x_axis=pair_rig.image_x_axis,
            image_y_axis=pair_rig.image_y_axis, triangulation_pair=pair, pair_rig=pair_rig,
            max_epipolar_error_px=float(parameters.get('max_epipolar_error_px', 1.0)),
            depth_limits_m=(float(parameters.get('min_range_m', 0.0)),
                            float(parameters.get('max_range_m', 100.0))),
            rocks=_random_rocks(rng))

    @classmethod
    def from_config_file(cls, path: Union[str, pathlib.Path], rng: np.random.Generator,
                         **options: Any) -> 'RoverScene':
        """
        Build the scene from a node parameter file.

        Parameters
        ----------
        path : str or pathlib.Path
            Parameter YAML (e.g. ``config/stereo_normal.yaml``).
        rng : numpy.random.Generator
            Source of the rocks' layout.
        **options
            Passed to :meth:`from_parameters`.

        Returns
        -------
        RoverScene

        Raises
        ------
        OSError, ValueError
            As :func:`load_node_parameters` and :meth:`from_parameters`.

        """
        return cls.from_parameters(load_node_parameters(path), rng, **options)

    def camera(self, name: str) -> SceneCamera:
        """
        Return the camera called `name`.

        Raises
        ------
        ValueError
            If the rig has no such camera.

        """
        for camera in self.cameras:
            if camera.name == name:
                return camera
        raise ValueError(f'no camera {name!r} in the rig {self.camera_names}')

    def project(self, points_base_m: ArrayLike, camera_name: str, *,
                true_principal_point: bool = True) -> np.ndarray:
        """
        Project base-frame points into one camera's image.

        Parameters
        ----------
        points_base_m : array_like, shape (N, 3)
            Points, base frame, metres; in front of the camera.
        camera_name : str
            Which camera.
        true_principal_point : bool, optional
            Use the true principal point (True, how the images are made) or
            the one the camera info states.

        Returns
        -------
        numpy.ndarray, shape (N, 2)
            Pixel coordinates (u, v).

        Raises
        ------
        ValueError
            On a wrong shape or a point not in front of the camera.

        """
        camera = self.camera(camera_name)
        points = np.asarray(points_base_m, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f'points_base_m must have shape (N, 3), got {points.shape}')
        relative = points - camera.position_m
        depth = relative @ self.optical_axis
        if not np.all(depth > 0.0):
            bad = int(np.flatnonzero(~(depth > 0.0))[0])
            raise ValueError(f'point {bad} {points[bad].tolist()} is not in front of camera '
                             f'{camera_name!r}')
        image_from_base = np.stack([self.image_x_axis, self.image_y_axis])
        offsets = camera.focal_length_px * (relative @ image_from_base.T) / depth[:, None]
        centre = camera.true_principal_point_px if true_principal_point \
            else camera.principal_point_px
        return offsets + centre

    def in_image(self, uv_px: ArrayLike, camera_name: str,
                 margin_px: float = 0.0) -> np.ndarray:
        """
        Return which pixels lie inside a camera's image, `margin_px` from its border.

        Parameters
        ----------
        uv_px : array_like, shape (N, 2)
            Pixel coordinates.
        camera_name : str
            Which camera.
        margin_px : float, optional
            Distance to keep from the border, pixels.

        Returns
        -------
        numpy.ndarray of bool, shape (N,)

        """
        camera = self.camera(camera_name)
        uv = np.asarray(uv_px, dtype=np.float64)
        return ((uv[:, 0] >= margin_px) & (uv[:, 0] <= camera.width_px - 1 - margin_px)
                & (uv[:, 1] >= margin_px) & (uv[:, 1] <= camera.height_px - 1 - margin_px))

    @property
    def anchors_m(self) -> np.ndarray:
        """Camera centres along the image axes (i, j), shape (n, 2), metres."""
        positions = np.stack([camera.position_m for camera in self.cameras])
        return positions @ np.stack([self.image_x_axis, self.image_y_axis]).T

    def gauge_basis(self) -> np.ndarray:
        """
        Return the directions of principal-point corrections that concurrency cannot see.

        A common shift in u, a common shift in v, and a common scaling of
        the camera layout (the anchors) about its centroid.

        Returns
        -------
        numpy.ndarray, shape (3, 2n)
            Orthonormal rows over ``[du_1, dv_1, du_2, dv_2, ...]`` in the
            order of `camera_names`.

        """
        n = len(self.cameras)
        basis = np.zeros((3, 2 * n))
        basis[0, 0::2] = 1.0
        basis[1, 1::2] = 1.0
        anchors = self.anchors_m
        basis[2] = (anchors - anchors.mean(axis=0)).ravel()
        return basis / np.linalg.norm(basis, axis=1, keepdims=True)

    def predicted_error_m(self, points_base_m: ArrayLike,
                          noise_px: float) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return the first-order 3-D error scale of the pair's triangulation.

        Equal isotropic Gaussian noise of `noise_px` in both images: the
        disparity has ``σ_δ = √2 σ``, which moves the point along its ray
        by ``range · σ_δ / δ`` with ``δ = fx B / depth``; the mean image
        point has ``σ / √2`` per axis, which moves it across the ray by
        ``depth · σ / (√2 fx)`` per axis.

        Parameters
        ----------
        points_base_m : array_like, shape (N, 3)
            True points, base frame, metres.
        noise_px : float
            Standard deviation of the pixel noise per coordinate.

        Returns
        -------
        along_ray_m : numpy.ndarray, shape (N,)
            Standard deviation along the ray from the base midpoint, metres.
        across_ray_m : numpy.ndarray, shape (N,)
            Standard deviation across the ray, per axis, metres.

        """
        rig = self.pair_rig
        relative = np.asarray(points_base_m, dtype=np.float64) - rig.midpoint
        depth = relative @ rig.optical_axis
        disparity = rig.focal_length * rig.baseline / depth
        along = np.linalg.norm(relative, axis=1) * math.sqrt(2.0) * noise_px / disparity
        across = depth * noise_px / (math.sqrt(2.0) * rig.focal_length)
        return along, across


def _random_rocks(rng):
    """Return (K, 4) rocks: ground centre x, y, radius, height (<= 1 m), metres."""
    count = _ROCK_COUNT
    radius = rng.uniform(*_ROCK_RADIUS_M, count)
    rocks = np.column_stack([
        rng.uniform(_AHEAD_M[0] + 1.0, _AHEAD_M[1] - 1.0, count),
        rng.uniform(-_LATERAL_M + 0.5, _LATERAL_M - 0.5, count),
        radius,
        np.minimum(_ROCK_MAX_HEIGHT_M, radius * rng.uniform(0.8, 2.0, count)),
    ])
    rocks.setflags(write=False)
    return rocks


def _terrain_candidates(scene, rng, count):
    """Return (count, 3) terrain points: rough ground and rock surfaces."""
    points = np.empty((count, 3))
    on_rock = rng.random(count) < _ROCK_FRACTION
    ground = ~on_rock
    k = int(ground.sum())
    points[ground, 0] = rng.uniform(*_AHEAD_M, k)
    points[ground, 1] = rng.uniform(-_LATERAL_M, _LATERAL_M, k)
    points[ground, 2] = rng.uniform(0.0, _GROUND_ROUGHNESS_M, k)
    k = count - k
    rock = scene.rocks[rng.integers(0, len(scene.rocks), k)]
    # Uniform over the rock's footprint, lifted onto its half-ellipsoid surface.
    rho = np.sqrt(rng.random(k))
    angle = rng.uniform(0.0, 2.0 * np.pi, k)
    points[on_rock, 0] = rock[:, 0] + rock[:, 2] * rho * np.cos(angle)
    points[on_rock, 1] = rock[:, 1] + rock[:, 2] * rho * np.sin(angle)
    points[on_rock, 2] = rock[:, 3] * np.sqrt(np.clip(1.0 - rho * rho, 0.0, 1.0))
    return points


@dataclass(frozen=True, eq=False)
class KeypointFrame:
    """
    One frame of matched keypoint pairs and its truth.

    Attributes
    ----------
    uv_left_px, uv_right_px : numpy.ndarray, shape (N, 2)
        Measured pixels (u, v) in the pair's left and right images, noise
        and wrong matches included (what the keypoint message carries).
    points_base_m : numpy.ndarray, shape (N, 3)
        The true point behind the left keypoint, base frame, metres.
    wrong_match : numpy.ndarray of bool, shape (N,)
        True where the right keypoint is a wrong match.

    """

    uv_left_px: np.ndarray
    uv_right_px: np.ndarray
    points_base_m: np.ndarray
    wrong_match: np.ndarray

    def __len__(self) -> int:
        """Return the number of pairs."""
        return int(self.points_base_m.shape[0])


def simulate_frame(scene: RoverScene, rng: np.random.Generator, n_pairs: int = 2000, *,
                   noise_px: float = DEFAULT_PIXEL_NOISE_PX,
                   wrong_match_fraction: float = DEFAULT_WRONG_MATCH_FRACTION) -> KeypointFrame:
    """
    Simulate one frame of matched keypoint pairs of the triangulating pair.

    Parameters
    ----------
    scene : RoverScene
        Rig and terrain.
    rng : numpy.random.Generator
        Source of points, noise and wrong matches.
    n_pairs : int, optional
        Number of pairs N (>= 0).
    noise_px : float, optional
        Standard deviation of the Gaussian noise on every pixel coordinate.
    wrong_match_fraction : float, optional
        Fraction of pairs (rounded) whose right point is replaced by a random
        point of the right image within +-3 rows of the left point's row and
        at least 3 px from the true match.

    Returns
    -------
    KeypointFrame

    Raises
    ------
    ValueError
        On a negative count, noise or a fraction outside [0, 1].

    """
    n_pairs = int(n_pairs)
    if n_pairs < 0:
        raise ValueError(f'n_pairs must be >= 0, got {n_pairs}')
    if not noise_px >= 0.0:
        raise ValueError(f'noise_px must be >= 0, got {noise_px}')
    if not 0.0 <= wrong_match_fraction <= 1.0:
        raise ValueError(f'wrong_match_fraction must be in [0, 1], got {wrong_match_fraction}')
    left, right = scene.triangulation_pair
    margin = 1.0 + 4.0 * noise_px
    chunks, total = [], 0
    while total < n_pairs:
        candidates = _terrain_candidates(scene, rng, 2 * (n_pairs - total) + 64)
        uv_left = scene.project(candidates, left)
        uv_right = scene.project(candidates, right)
        visible = scene.in_image(uv_left, left, margin) & scene.in_image(uv_right, right, margin)
        chunks.append(candidates[visible])
        total += int(visible.sum())
    points = np.concatenate(chunks)[:n_pairs] if chunks else np.empty((0, 3))
    uv_left = scene.project(points, left) + rng.normal(0.0, noise_px, (n_pairs, 2))
    uv_right = scene.project(points, right) + rng.normal(0.0, noise_px, (n_pairs, 2))

    wrong = np.zeros(n_pairs, dtype=bool)
    wrong[rng.choice(n_pairs, int(round(wrong_match_fraction * n_pairs)), replace=False)] = True
    k = int(wrong.sum())
    camera = scene.camera(right)
    u = rng.uniform(0.0, camera.width_px - 1.0, k)
    close = np.abs(u - uv_right[wrong, 0]) < _WRONG_MIN_SHIFT_PX
    # Move a draw that landed on the true match half an image away.
    u[close] = np.mod(u[close] + 0.5 * camera.width_px, camera.width_px - 1.0)
    v = np.clip(uv_left[wrong, 1] + rng.uniform(-_WRONG_ROW_OFFSET_PX, _WRONG_ROW_OFFSET_PX, k),
                0.0, camera.height_px - 1.0)
    uv_right[wrong] = np.column_stack([u, v])
    for array in (uv_left, uv_right, points, wrong):
        array.setflags(write=False)
    return KeypointFrame(uv_left_px=uv_left, uv_right_px=uv_right, points_base_m=points,
                         wrong_match=wrong)


@dataclass(frozen=True, eq=False)
class TrackFrame:
    """
    One frame of feature tracks over every camera of the rig, and its truth.

    Attributes
    ----------
    camera_names : tuple of str
        The cameras of the second axis of `uv_px`.
    uv_px : numpy.ndarray, shape (N, n, 2)
        Measured pixels (u, v) of track t in camera c, made with the
        cameras' true principal points, noise included; NaN where the
        feature is outside the camera's image.
    points_base_m : numpy.ndarray, shape (N, 3)
        The true point of each track, base frame, metres.
    wrong_match : numpy.ndarray of bool, shape (N,)
        True where the right camera's pixel is a wrong match.

    """

    camera_names: Tuple[str, ...]
    uv_px: np.ndarray
    points_base_m: np.ndarray
    wrong_match: np.ndarray

    def __len__(self) -> int:
        """Return the number of tracks."""
        return int(self.points_base_m.shape[0])


def simulate_tracks(scene: RoverScene, rng: np.random.Generator, frame: KeypointFrame, *,
                    noise_px: float = DEFAULT_PIXEL_NOISE_PX) -> TrackFrame:
    """
    Track the features of a frame of pairs over every camera of the rig.

    The pair's cameras keep the frame's pixels exactly (noise and wrong
    matches included), so pairs and tracks are the same measurements; every
    other camera sees the true point through its true principal point, with
    Gaussian noise, NaN where the pixel falls outside its image.

    Parameters
    ----------
    scene : RoverScene
        Rig.
    rng : numpy.random.Generator
        Source of the other cameras' noise.
    frame : KeypointFrame
        The pairs (from :func:`simulate_frame`).
    noise_px : float, optional
        Standard deviation of the noise of the other cameras' pixels.

    Returns
    -------
    TrackFrame

    """
    if not noise_px >= 0.0:
        raise ValueError(f'noise_px must be >= 0, got {noise_px}')
    left, right = scene.triangulation_pair
    uv = np.full((len(frame), len(scene.camera_names), 2), np.nan)
    for index, name in enumerate(scene.camera_names):
        if name == left:
            uv[:, index] = frame.uv_left_px
        elif name == right:
            uv[:, index] = frame.uv_right_px
        elif len(frame):
            pixels = scene.project(frame.points_base_m, name)
            pixels += rng.normal(0.0, noise_px, pixels.shape)
            pixels[~scene.in_image(pixels, name)] = np.nan
            uv[:, index] = pixels
    uv.setflags(write=False)
    return TrackFrame(camera_names=scene.camera_names, uv_px=uv,
                      points_base_m=frame.points_base_m, wrong_match=frame.wrong_match)


@dataclass(frozen=True, eq=False)
class ReferenceMarks:
    """
    Reference marks seen by every camera of the rig, and their truth.

    Attributes
    ----------
    camera_names : tuple of str
        The cameras of the second axis of `uv_px`.
    points_base_m : numpy.ndarray, shape (M, 3)
        True mark positions, base frame, metres.
    uv_px : numpy.ndarray, shape (M, n, 2)
        Measured pixels (u, v) of mark m in camera c, made with the cameras'
        true principal points, noise included.

    """

    camera_names: Tuple[str, ...]
    points_base_m: np.ndarray
    uv_px: np.ndarray

    def __len__(self) -> int:
        """Return the number of marks."""
        return int(self.points_base_m.shape[0])


def simulate_reference_marks(scene: RoverScene, rng: np.random.Generator, n_marks: int = 30, *,
                             noise_px: float = DEFAULT_MARK_NOISE_PX) -> ReferenceMarks:
    """
    Simulate reference marks 3-10 m ahead, seen by all cameras of the rig.

    Parameters
    ----------
    scene : RoverScene
        Rig.
    rng : numpy.random.Generator
        Source of mark positions and noise.
    n_marks : int, optional
        Number of marks M (>= 0).
    noise_px : float, optional
        Standard deviation of the Gaussian noise on every pixel coordinate
        (marks are measured better than keypoints).

    Returns
    -------
    ReferenceMarks

    Raises
    ------
    ValueError
        On a negative count or noise.

    """
    n_marks = int(n_marks)
    if n_marks < 0:
        raise ValueError(f'n_marks must be >= 0, got {n_marks}')
    if not noise_px >= 0.0:
        raise ValueError(f'noise_px must be >= 0, got {noise_px}')
    chunks, total = [], 0
    while total < n_marks:
        count = 4 * (n_marks - total) + 16
        candidates = np.column_stack([
            rng.uniform(*_MARK_AHEAD_M, count),
            rng.uniform(-_LATERAL_M, _LATERAL_M, count),
            rng.uniform(*_MARK_HEIGHT_M, count)])
        visible = np.ones(count, dtype=bool)
        for name in scene.camera_names:
            visible &= scene.in_image(scene.project(candidates, name), name, _MARK_MARGIN_PX)
        chunks.append(candidates[visible])
        total += int(visible.sum())
    points = np.concatenate(chunks)[:n_marks] if chunks else np.empty((0, 3))
    uv = np.stack([scene.project(points, name) for name in scene.camera_names], axis=1)
    uv += rng.normal(0.0, noise_px, uv.shape)
    points.setflags(write=False)
    uv.setflags(write=False)
    return ReferenceMarks(camera_names=scene.camera_names, points_base_m=points, uv_px=uv)
