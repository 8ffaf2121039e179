# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The per-track kernel: numba and the numpy reference, bit for bit, and the n-view solver."""

import subprocess
import sys

import numpy as np
from nview_scenes import points_in_front, random_rig, random_visibility
import pytest
from stereo_normal_ros.core.kernels import tracks as track_kernels
from stereo_normal_ros.core.kernels.tracks import (
    INVALID_REASONS, TRACK_RECORD_FIELDS, TrackKernel, triangulate_track_records)
from stereo_normal_ros.core.nview import NormalRig, project_tracks, triangulate_tracks

VALID = len(INVALID_REASONS)
CANONICAL_NAN = 0x7fc00000


def both(kernel, tracks, *, width=5, outside=None):
    """Run both backends; assert the same bytes, statuses and counts; return them."""
    results = []
    for backend in ('numba', 'numpy'):
        out = np.full((len(tracks), width), 7.0, dtype=np.float32)
        status = np.full(len(tracks), 99, dtype=np.uint8)
        counts = triangulate_track_records(kernel, tracks, out, status_out=status,
                                           outside=outside, backend=backend)
        results.append((out, status, counts))
    (out, status, counts), (out_np, status_np, counts_np) = results
    np.testing.assert_array_equal(out.view(np.uint32), out_np.view(np.uint32))
    np.testing.assert_array_equal(status, status_np)
    assert counts == counts_np
    # The counts are the statuses' histogram; other columns are left alone.
    assert list(counts) == np.bincount(status, minlength=VALID + 1).tolist()
    assert np.all(out[:, len(TRACK_RECORD_FIELDS):] == 7.0)
    return out, status, counts


def noisy_scene(rng, n, count):
    """Return a random rig, principal points and noisy tracks hitting every invalid reason."""
    rig = random_rig(rng, n)
    truth = points_in_front(rng, rig, count)
    tracks = project_tracks(rig, truth)
    # Mirrored about their mean: the same track behind the rig (a < 0).
    behind = rng.random(count) < 0.05
    tracks[behind] = 2.0 * tracks[behind].mean(axis=1, keepdims=True) - tracks[behind]
    # Principal points that put a few keypoints of each camera left of or above the image.
    centres = rng.uniform(0.0, 50.0, size=(n, 2)) - np.quantile(tracks, 0.01 / n, axis=0)
    tracks += centres
    # Noise on most tracks; the rest are exact, so their residual (rounding error
    # alone) tells any difference in the float64 arithmetic.
    tracks[:count * 3 // 4] += rng.normal(scale=0.3, size=(count * 3 // 4, n, 2))
    wrong = rng.random(count) < 0.05
    tracks[wrong, rng.integers(0, n, count)[wrong]] += rng.uniform(-20.0, 20.0, (wrong.sum(), 2))
    tracks = random_visibility(rng, tracks, 0.2)
    depth = (truth - rig.centroid) @ rig.optical_axis
    # Image sizes that leave a few keypoints of each camera right of or below the image.
    sizes = np.nanquantile(tracks, 1.0 - 0.01 / n, axis=0)
    sizes[0] = 0.0                                   # camera 0: size unknown, not checked
    kernel = TrackKernel.from_rig(
        rig, centres, max_residual_px=1.0, min_depth=float(np.quantile(depth, 0.05)),
        max_depth=float(np.quantile(depth, 0.9)), image_sizes=sizes, image_margin_px=0.5)
    return rig, centres, tracks, kernel


@pytest.mark.parametrize('n', [2, 3, 5])
def test_numba_and_numpy_write_the_same_bytes_on_random_rigs(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(4):
        rig, centres, tracks, kernel = noisy_scene(rng, n, 3000)
        out, status, counts = both(kernel, tracks)
        # Every invalid reason occurs, and many tracks are valid.
        assert all(counts) and counts.valid > 0.4 * len(tracks), counts
        # Output rows wider than the record (covariance columns), a strided view (a
        # cloud with more fields): the same bytes.
        wider, _, _ = both(kernel, tracks, width=11)
        np.testing.assert_array_equal(wider[:, :5].view(np.uint32), out.view(np.uint32))
        wide = np.full((len(tracks), n + 1, 2), -1.0)
        wide[:, :n] = tracks
        strided, _, _ = both(kernel, wide[:, :n])
        np.testing.assert_array_equal(strided.view(np.uint32), out.view(np.uint32))
        # Blocks that every camera saw take the folded constants: the same bits.
        every = np.isfinite(tracks).all(axis=(1, 2))
        alone, _, _ = both(kernel, tracks[every])
        np.testing.assert_array_equal(alone.view(np.uint32), out[every].view(np.uint32))
    if n == 3:
        both(kernel, tracks.astype(np.float32))     # float32 pixels, as most clouds carry


def test_nan_inf_and_extreme_inputs_are_bit_identical_with_canonical_nan():
    rig = NormalRig.from_geometry([[0.0, 0.06, 0.8], [0.0, -0.06, 0.8], [0.0, 0.0, 0.92]],
                                  [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], 700.0)
    good = project_tracks(rig, [[5.0, 0.3, 0.2]], principal_points=[[640.0, 360.0]] * 3)[0]
    rows = []
    for value in (np.nan, np.inf, -np.inf, 1e300, -1e300, 3e38, 1e-310, 0.0, -0.0):
        for camera in range(3):
            for axis in range(2):
                row = good.copy()
                row[camera, axis] = value
                rows.append(row)
        rows.append(np.full((3, 2), value))
    rows.append(np.full((3, 2), [640.0, 360.0]))     # every camera at its centre: a = 0
    rows.append(good)
    tracks = np.array(rows)
    kernels = [TrackKernel.from_rig(rig, [[640.0, 360.0]] * 3),
               TrackKernel.from_rig(rig, [[640.0, 360.0]] * 3, max_residual_px=1.0,
                                    min_depth=0.5, max_depth=100.0,
                                    image_sizes=[[1280, 720]] * 3, image_margin_px=1.0)]
    with np.errstate(over='ignore'):
        inputs = (tracks, tracks.astype(np.float32))
    for kernel in kernels:
        for array in inputs:
            out, status, _ = both(kernel, array)
            bits = out.view(np.uint32)
            nan = np.isnan(out)
            assert np.all(bits[nan] == CANONICAL_NAN)
            assert np.all(nan[status != VALID, 0:3])
            assert status[-1] == VALID and status[-2] == INVALID_REASONS.index(
                'behind_or_at_infinity')
            # NaN and infinite coordinates are unseen cameras, never numbers.
            unseen = ~np.isfinite(array).all(axis=2)
            np.testing.assert_array_equal(out[:, 3], 3 - unseen.sum(axis=1))


def test_each_track_counts_under_the_first_test_it_fails():
    rig = NormalRig.from_geometry([[0.0, 0.06, 0.8], [0.0, -0.06, 0.8], [0.0, 0.0, 0.92]],
                                  [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], 700.0)
    centres = np.full((3, 2), [640.0, 360.0])
    truth = np.array([[5.0, 0.3, 0.2]] * 8 + [[0.7, 0.0, 0.8], [60.0, 1.0, 0.5]])
    # Within the margin of the image: seen by right (the leftmost view) at u = -1.49,
    # by left (the rightmost) at u = 1280.2.
    for row, camera, u in ((5, 1, -1.49), (6, 0, 1280.2)):
        truth[row] = rig.centers[camera] + 10.0 * (
            rig.optical_axis + (u - 640.0) / 700.0 * rig.image_x_axis)
    tracks = project_tracks(rig, truth, principal_points=centres)
    tracks[0, 1:] = np.nan                           # one view
    tracks[1, 2] = [1400.0, 300.0]                   # outside top's image, also a bad residual
    tracks[2] = 2.0 * tracks[2].mean(axis=0) - tracks[2]    # behind the rig
    tracks[3, 2, 1] += 5.0                           # residual
    tracks[4, 2] = np.nan                            # two views: valid
    kernel = TrackKernel.from_rig(rig, centres, max_residual_px=1.0, min_depth=1.0,
                                  max_depth=50.0, image_sizes=[[1280, 720]] * 3,
                                  image_margin_px=1.0)
    out, status, counts = both(kernel, tracks)
    reasons = [INVALID_REASONS[s] if s < VALID else 'valid' for s in status]
    assert reasons == ['too_few_views', 'outside_image', 'behind_or_at_infinity', 'residual',
                       'valid', 'valid', 'valid', 'valid', 'too_near', 'too_far']
    np.testing.assert_allclose([tracks[5, 1, 0], tracks[6, 0, 0]], [-1.49, 1280.2])
    assert counts.invalid() == {'too_few_views': 1, 'outside_image': 1,
                                'behind_or_at_infinity': 1, 'too_near': 1, 'too_far': 1,
                                'residual': 1}
    assert counts.valid == 4
    good = [4, 5, 6, 7]
    np.testing.assert_allclose(out[good, 0:3], truth[good], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(out[:, 3], [1, 3, 3, 3, 2, 3, 3, 3, 3, 3])
    assert np.isnan(out[0, 4]) and out[3, 4] > 1.0 and np.all(out[good, 4] < 1e-3)
    # The caller's flags (keypoints checked before rectification) fail the same test.
    flags = np.zeros(len(tracks), dtype=bool)
    flags[[0, 4, 7]] = True
    _, flagged, counts = both(kernel, tracks, outside=flags)
    assert flagged[0] == 0 and flagged[4] == flagged[7] == INVALID_REASONS.index(
        'outside_image')
    assert counts.outside_image == 3 and counts.valid == 2


@pytest.mark.parametrize('n', [2, 3, 5])
def test_the_kernel_is_the_n_view_solver_to_float32_rounding(n):
    rng = np.random.default_rng(7 + n)
    rig, centres, tracks, _ = noisy_scene(rng, n, 2000)
    kernel = TrackKernel.from_rig(rig, centres)
    out, status, _ = both(kernel, tracks)
    reference = triangulate_tracks(rig, tracks, principal_points=centres)
    np.testing.assert_array_equal(out[:, 3], reference.views)
    np.testing.assert_array_equal(status == VALID, reference.valid)
    valid = reference.valid
    np.testing.assert_allclose(out[valid, 0:3], reference.points[valid], rtol=2e-6,
                               atol=1e-6 * np.abs(reference.points[valid]).max())
    seen = reference.views >= 2
    np.testing.assert_allclose(out[seen, 4], reference.residual[seen], rtol=1e-5, atol=1e-6)


def test_bad_arguments_are_rejected_saying_what_was_expected():
    rig = NormalRig.from_geometry([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], [0.0, 0.0, 1.0],
                                  [1.0, 0.0, 0.0], 500.0)
    kernel = TrackKernel.from_rig(rig)
    tracks = np.zeros((4, 2, 2))
    out = np.empty((4, 5), dtype=np.float32)
    cases = [
        (lambda: triangulate_track_records(kernel, np.zeros((4, 3, 2)), out),
         r'tracks must have shape \(N, 2, 2\)'),
        (lambda: triangulate_track_records(kernel, tracks, out[:, :4]),
         r'out must be a writeable C-contiguous float32 array of shape \(4, >= 5\)'),
        (lambda: triangulate_track_records(kernel, tracks, out.astype(np.float64)),
         'out must be'),
        (lambda: triangulate_track_records(kernel, tracks, out,
                                           status_out=np.zeros(4, dtype=np.int32)),
         r'status_out must be a contiguous uint8 array of shape \(4,\)'),
        (lambda: triangulate_track_records(kernel, tracks, out, outside=np.zeros(3, bool)),
         r'outside must be a contiguous bool array of shape \(4,\)'),
        (lambda: triangulate_track_records(kernel, tracks, out, backend='cuda'),
         'backend must be one of'),
        (lambda: TrackKernel.from_rig(rig, [[0.0, 0.0]]), r'principal_points must be'),
        (lambda: TrackKernel.from_rig(rig, max_residual_px=0.0), 'max_residual_px must be > 0'),
        (lambda: TrackKernel.from_rig(rig, min_depth=float('nan')), 'min_depth must be >= 0'),
        (lambda: TrackKernel.from_rig(rig, image_sizes=[[640, 480]]), 'image_sizes must be'),
        (lambda: TrackKernel.from_rig(rig, image_sizes=[[640, 480]] * 2,
                                      image_margin_px=-1.0), 'image_margin_px must be'),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message):
            call()
    assert triangulate_track_records(kernel, np.zeros((0, 2, 2)),
                                     np.empty((0, 5), dtype=np.float32)).valid == 0


def test_warm_up_reports_the_backend():
    report = track_kernels.warm_up((2, 3))
    assert report['backend'] == 'numba' and report['version']
    assert report['seconds'] >= 0.0 and report['cache_error'] is None


def test_without_numba_the_numpy_kernel_runs_and_says_why():
    code = '\n'.join([
        'import sys, warnings',
        "sys.modules['numba'] = None",
        'import numpy as np',
        'from stereo_normal_ros.core import kernels as k',
        'from stereo_normal_ros.core.nview import NormalRig',
        'rig = NormalRig.from_geometry([[0, 0, 0], [0.1, 0, 0]], [0, 0, 1], [1, 0, 0], 500.0)',
        'out = np.empty((1, 5), dtype=np.float32)',
        'counts = k.triangulate_track_records(k.TrackKernel.from_rig(rig),',
        '                                     np.array([[[10.0, 0.0], [-10.0, 0.0]]]), out)',
        'print(k.default_backend(), counts.valid, out[0, 2])',
        'print(k.NUMBA_UNAVAILABLE)',
    ])
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    first, second = result.stdout.splitlines()
    assert first == 'numpy 1 2.5'
    assert second.startswith('numba cannot be imported') and 'numpy kernel' in second


def test_float64_records_are_bit_identical_too():
    # float32 records hide most float64 rounding: the loops also write float64 ones.
    rng = np.random.default_rng(5)
    for n in (3, 5):
        _, _, tracks, kernel = noisy_scene(rng, n, 3000)
        every = np.isfinite(tracks).all(axis=(1, 2))
        for part in (tracks, tracks[every]):         # masked sums; folded constants
            records = []
            for backend in ('numba', 'numpy'):
                out = np.zeros((len(part), 5))
                status = np.zeros(len(part), dtype=np.uint8)
                if backend == 'numba':
                    src = part.reshape(-1)
                    src.flags.writeable = False
                    track_kernels._records_compiled(src, len(part), out.reshape(-1), status,
                                                    track_kernels._NO_FLAGS, kernel.constants)
                else:
                    track_kernels._records_numpy(part, out, status, None, kernel.constants)
                records.append(out)
            np.testing.assert_array_equal(records[0].view(np.uint64),
                                          records[1].view(np.uint64))
            assert np.isfinite(records[0][:, 0]).sum() > 0.4 * len(part)
