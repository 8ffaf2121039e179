# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Random normal rigs, points and tracks for the n-view and drift tests."""

import numpy as np
from stereo_normal_ros.core.gauge import gauge_basis
from stereo_normal_ros.core.nview import NormalRig, project_tracks


def random_rig(rng, n, *, spread=None, focal=None):
    """Return a random normal rig of n cameras: any pose, any layout in the plane."""
    frame, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    i_axis, j_axis, axis = frame.T
    spread = rng.uniform(0.05, 1.0) if spread is None else spread
    layout = rng.normal(size=(n, 2)) * spread
    origin = rng.uniform(-50.0, 50.0, size=3)
    centers = origin + layout[:, :1] * i_axis + layout[:, 1:] * j_axis
    focal = rng.uniform(100.0, 3000.0) if focal is None else focal
    return NormalRig.from_geometry(centers, axis * rng.uniform(0.5, 2.0), i_axis, focal)


def points_in_front(rng, rig, count, *, disparity=(5.0, 200.0)):
    """Return points whose image spread over the layout is ``disparity`` pixels."""
    size = float(np.max(np.linalg.norm(rig.layout, axis=1)))
    depth = rig.focal_length * size / rng.uniform(*disparity, size=(count, 1))
    lateral = rng.uniform(-0.5, 0.5, size=(count, 2)) * depth
    return (rig.centroid + depth * rig.optical_axis + lateral[:, :1] * rig.image_x_axis
            + lateral[:, 1:] * rig.image_y_axis)


def random_visibility(rng, tracks, probability, minimum=0):
    """Hide each camera of each track with a probability (NaN); keep ``minimum`` views."""
    tracks = tracks.copy()
    hidden = rng.random(tracks.shape[:2]) < probability
    keep = np.argsort(rng.random(tracks.shape[:2]), axis=1)[:, :minimum]
    np.put_along_axis(hidden, keep, False, axis=1)
    tracks[hidden] = np.nan
    return tracks


def drift_scene(rng, rig, offsets, count, *, sigma=0.3, outliers=0.03, hide=0.2):
    """Return noisy tracks of random points with principal-point offsets and outliers."""
    truth = points_in_front(rng, rig, count, disparity=(10.0, 150.0))
    uv = project_tracks(rig, truth, principal_points=offsets)
    uv += rng.normal(scale=sigma, size=uv.shape)
    uv = random_visibility(rng, uv, hide, minimum=2)
    wrong = np.flatnonzero(rng.random(count) < outliers)
    camera = rng.integers(0, rig.camera_count, wrong.size)
    sign = rng.choice([-1.0, 1.0], (wrong.size, 2))
    uv[wrong, camera] += rng.uniform(5.0, 40.0, (wrong.size, 2)) * sign
    return uv


def gauge_free(rig, difference):
    """Return ``difference`` (n, 2) flattened, its gauge components removed."""
    gauge = gauge_basis(rig.layout, model='digital')
    flat = np.asarray(difference, dtype=np.float64).ravel()
    return flat - gauge.T @ (gauge @ flat)
