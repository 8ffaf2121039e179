# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Simulated rigs for the principal-point correction (tests and demos).

A rig of ``n`` cameras with parallel axes orthogonal to the object plane
(``z = 0``), centres at height ``H`` above it, focal length ``f``. A mark at
``(X, Y, z)`` (``z <= 0``: below the plane, "spread in depth") appears in
camera ``j`` at the image offset ``f (X - K_j) / (H - z)`` from the true
principal point (positive-image convention, image axes along the plane's).

The assumed principal point is the true one minus the true correction, so the
measured offsets are ``true offset + true correction + noise`` and the lines
meet exactly at the truth when the noise is zero.

``'plate'``: the common plate frame is the object-plane frame, the plates
laid out so that the true principal points coincide with the camera nadirs
(``plate_scale`` times the centres' plane coordinates); the assumed principal
points are the fiducial crosses. ``'digital'``: the anchors are the camera
centres' plane coordinates, the offsets pixels, the assumed principal points
``(cx, cy)``.
"""

from dataclasses import dataclass
from typing import Any, cast, Dict, Optional

import numpy as np

from stereo_normal_ros.core.concurrency import MODELS
from stereo_normal_ros.core.gauge import gauge_basis, remove_gauge

# Default geometry per model: plane unit, offset unit, ring radius of the
# camera layout, camera height above the plane, focal length (offset unit),
# radius of the disc holding the marks, correction size, noise std.
_DEFAULTS: Dict[str, Dict[str, Any]] = {
    'plate': {'units': 'mm', 'radius': 350.0, 'height': 2500.0, 'focal_length': 120.0,
              'window_radius': 450.0, 'correction_size': 0.05, 'noise': 0.001},
    'digital': {'units': 'px (anchors in m)', 'radius': 0.15, 'height': 2.0,
                'focal_length': 600.0, 'window_radius': 1.0, 'correction_size': 2.0,
                'noise': 0.05},
}
# True principal point of every simulated digital camera, pixels.
_DIGITAL_PRINCIPAL_POINT_PX = (320.0, 240.0)


@dataclass(frozen=True)
class SimulatedRig:
    """
    A simulated rig: the inputs of the correction and the truth.

    Attributes
    ----------
    model : str
        ``'plate'`` or ``'digital'``.
    units : str
        Free text for reports.
    camera_names : tuple of str, length n
    camera_centres : numpy.ndarray, shape (n, 3)
        Plane coordinates and height of each projection centre (plane unit).
    focal_length : float
        Offset unit (plate mm, pixels).
    marks : numpy.ndarray, shape (M, 3)
        Mark positions ``(X, Y, z)``, plane unit, ``z <= 0``.
    mark_ids : tuple of int, length M
    observations : numpy.ndarray, shape (M, n, 2)
        Offsets relative to the assumed principal points; NaN where unseen.
    principal_points : numpy.ndarray, shape (n, 2)
        The assumed principal points (plate: fiducials; digital: ``(cx, cy)``).
    anchors : numpy.ndarray, shape (n, 2), or None
        Digital model: the camera centres' plane coordinates; plate: None.
    references : numpy.ndarray, shape (M, 2)
        Known mark coordinates, in a reference frame (a similarity of the
        plane frame: ``reference_rotation_rad``, ``reference_shift``).
    true_corrections : numpy.ndarray, shape (n, 2)
        Offset unit.
    noise : float
        Standard deviation of the offsets' noise, offset unit.

    """

    model: str
    units: str
    camera_names: tuple
    camera_centres: np.ndarray
    focal_length: float
    marks: np.ndarray
    mark_ids: tuple
    observations: np.ndarray
    principal_points: np.ndarray
    anchors: Optional[np.ndarray]
    references: np.ndarray
    true_corrections: np.ndarray
    noise: float

    def inputs(self) -> Dict[str, Any]:
        """Return the keyword arguments of ``correct_principal_points``."""
        return {'observations': self.observations, 'principal_points': self.principal_points,
                'anchors': self.anchors, 'model': self.model,
                'camera_names': self.camera_names, 'references': self.references,
                'mark_ids': self.mark_ids}

    def true_gauge(self) -> np.ndarray:
        """Return the gauge (3, 2n) at the true corrections."""
        if self.model == 'plate':
            return gauge_basis(self.principal_points, self.true_corrections, model='plate')
        # The digital model has anchors (the camera centres' plane coordinates).
        return gauge_basis(cast(np.ndarray, self.anchors), model='digital')

    def observable_truth(self) -> np.ndarray:
        """Return the true corrections projected orthogonally to the gauge, (n, 2)."""
        gauge = self.true_gauge()
        flat = self.true_corrections.ravel()
        return remove_gauge(gauge, flat).reshape(-1, 2)


def _build(model, names, centres, focal_length, marks, corrections, noise, rng, units,
           plate_scale=1.0, visibility=1.0, reference_rotation_rad=0.0,
           reference_shift=(0.0, 0.0)):
    depth = centres[None, :, 2] - marks[:, None, 2]                       # (M, n)
    offsets = focal_length * (marks[:, None, :2] - centres[None, :, :2]) / depth[..., None]
    observations = offsets + corrections + rng.normal(0.0, noise, offsets.shape)
    if visibility < 1.0:
        hidden = rng.uniform(size=offsets.shape[:2]) >= visibility
        observations[hidden] = np.nan
    if model == 'plate':
        principal_points = plate_scale * centres[:, :2] - corrections
        anchors = None
    else:
        principal_points = np.asarray(_DIGITAL_PRINCIPAL_POINT_PX) - corrections
        anchors = centres[:, :2].copy()
    c, s = np.cos(reference_rotation_rad), np.sin(reference_rotation_rad)
    references = marks[:, :2] @ np.array([[c, -s], [s, c]]).T + np.asarray(reference_shift)
    return SimulatedRig(
        model=model, units=units, camera_names=tuple(names), camera_centres=centres,
        focal_length=float(focal_length), marks=marks,
        mark_ids=tuple(range(1, marks.shape[0] + 1)), observations=observations,
        principal_points=principal_points, anchors=anchors, references=references,
        true_corrections=corrections, noise=float(noise))


def simulate_rig(n_cameras: int = 4, n_marks: int = 14, *, model: str = 'plate',
                 noise: Optional[float] = None, correction_size: Optional[float] = None,
                 depth_spread: float = 0.0, seed: int = 0, visibility: float = 1.0,
                 plate_scale: float = 1.0) -> SimulatedRig:
    """
    Simulate a rig of cameras on a jittered ring above a disc of marks.

    Parameters
    ----------
    n_cameras : int
        Number of cameras, >= 1 (the correction needs 3).
    n_marks : int
        Number of marks, >= 1.
    model : {'plate', 'digital'}
        Plate: mm throughout (ring radius 350, height 2500, focal length
        120, marks in a disc of radius 450). Digital: plane in metres (ring
        radius 0.15, height 2, marks in a disc of radius 1), offsets in
        pixels (focal length 600).
    noise : float, optional
        Standard deviation of the measured offsets, offset unit; default
        0.001 mm (plate) or 0.05 px (digital).
    correction_size : float, optional
        True corrections are uniform in ``[-size, size]``; default 0.05 mm
        (plate) or 2 px (digital).
    depth_spread : float
        Marks' depth below the plane, uniform in ``[0, depth_spread]``
        (plane unit); 0 puts every mark in the plane.
    seed : int
        Seed of ``numpy.random.default_rng``.
    visibility : float
        Probability that a camera sees a mark (1: all see all).
    plate_scale : float
        Plate model: plate-frame units per plane unit.

    Returns
    -------
    SimulatedRig

    Raises
    ------
    ValueError
        On an unknown model or non-positive counts.

    """
    if model not in MODELS:
        raise ValueError(f'model must be one of {MODELS}, got {model!r}')
    if int(n_cameras) < 1 or int(n_marks) < 1:
        raise ValueError(f'need at least one camera and one mark, got {n_cameras} and '
                         f'{n_marks}')
    n, m = int(n_cameras), int(n_marks)
    defaults = _DEFAULTS[model]
    noise = defaults['noise'] if noise is None else float(noise)
    size = defaults['correction_size'] if correction_size is None else float(correction_size)
    if noise < 0 or size < 0 or depth_spread < 0:
        raise ValueError('noise, correction_size and depth_spread must be >= 0, got '
                         f'{noise}, {size}, {depth_spread}')
    rng = np.random.default_rng(seed)
    radius = defaults['radius']
    angle = 2.0 * np.pi * np.arange(n) / n + 0.35 + rng.uniform(-0.15, 0.15, n)
    ring = radius * rng.uniform(0.85, 1.15, n)
    centres = np.column_stack([ring * np.cos(angle), ring * np.sin(angle),
                               np.full(n, defaults['height'])])
    r = defaults['window_radius'] * np.sqrt(rng.uniform(0.0, 1.0, m))
    t = rng.uniform(0.0, 2.0 * np.pi, m)
    marks = np.column_stack([r * np.cos(t), r * np.sin(t),
                             -rng.uniform(0.0, depth_spread, m)])
    corrections = rng.uniform(-size, size, (n, 2))
    names = [f'cam{j + 1}' for j in range(n)]
    return _build(model, names, centres, defaults['focal_length'], marks, corrections, noise,
                  rng, defaults['units'], plate_scale=plate_scale, visibility=visibility)


# A rig like the source's (not its data): four cameras on a square, 14 crosses
# on the chamber window (in the object plane), 9 far from every base line and
# 5 within a few mm of one, corrections between -0.058 and +0.049 mm.
SOURCE_LIKE_CORRECTIONS_MM = ((0.031, -0.058), (-0.024, 0.049), (0.012, 0.027),
                              (-0.045, -0.013))
SOURCE_LIKE_FAR_MARKS_MM = ((150.0, 0.0), (-150.0, 0.0), (0.0, 150.0), (0.0, -150.0),
                            (400.0, 150.0), (150.0, 400.0), (-400.0, -150.0),
                            (-150.0, -400.0), (-200.0, 50.0))
SOURCE_LIKE_NEAR_MARKS_MM = ((0.0, 2.0), (180.0, 182.0), (-230.0, 226.0), (302.0, -60.0),
                             (-90.0, -301.0))


def source_like_rig(seed: int = 0, *, noise: float = 0.002) -> SimulatedRig:
    """
    Return a plate rig like the source's: 4 cameras, 14 window crosses, mm.

    Cameras at ``(+-300, +-300)`` mm, 2500 mm above the window, focal length
    120 mm; references in a chamber frame rotated by 0.02 rad and shifted by
    (12, -7) mm from the rig's plane frame.

    Parameters
    ----------
    seed : int
        Seed of the measurement noise.
    noise : float
        Standard deviation of the measured plate offsets, mm (2 micrometres).

    Returns
    -------
    SimulatedRig

    """
    rng = np.random.default_rng(seed)
    centres = np.array([[300.0, 300.0, 2500.0], [-300.0, 300.0, 2500.0],
                        [-300.0, -300.0, 2500.0], [300.0, -300.0, 2500.0]])
    marks_xy = np.array(SOURCE_LIKE_FAR_MARKS_MM + SOURCE_LIKE_NEAR_MARKS_MM)
    marks = np.column_stack([marks_xy, np.zeros(len(marks_xy))])
    return _build('plate', ['cam1', 'cam2', 'cam3', 'cam4'], centres, 120.0, marks,
                  np.array(SOURCE_LIKE_CORRECTIONS_MM), noise, rng, 'mm',
                  reference_rotation_rad=0.02, reference_shift=(12.0, -7.0))
