# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The per-pair record kernel: numba and numpy bit for bit, and against (18)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from stereo_normal_ros.core import kernels
from stereo_normal_ros.core.geometry import NormalStereoRig, project, triangulate
from stereo_normal_ros.core.kernels.pairs import (
    INVALID_REASONS, pair_array, RecordCounts, SignedPairKernel, triangulate_records)

RIG_CODE = ('from stereo_normal_ros.core.geometry import NormalStereoRig\n'
            'rig = NormalStereoRig.from_geometry([0, 0, 0], [0.1, 0, 0], [0, 0, 1], [1, 0, 0], '
            '500.0)\n')


def random_rig(rng):
    """Return a random normal rig: any pose, the base in any in-plane direction."""
    frame, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    i_axis, j_axis, axis = frame.T
    angle = rng.uniform(0.0, 2.0 * np.pi)
    base = rng.uniform(0.05, 1.0) * (np.cos(angle) * i_axis + np.sin(angle) * j_axis)
    center_1 = rng.uniform(-20.0, 20.0, size=3)
    return NormalStereoRig.from_geometry(center_1, center_1 + base, axis, i_axis,
                                         rng.uniform(200.0, 2000.0))


def random_kernel(rng, rig):
    """Return a kernel of ``rig`` with random principal points, limits and image bounds."""
    # Every projected pixel lies within +-2000 px: only the shifted ones fall outside.
    bounds = [(-rng.uniform(2000.0, 3000.0), rng.uniform(3000.0, 4000.0),
               -rng.uniform(2000.0, 3000.0), rng.uniform(3000.0, 4000.0)) for _ in range(2)]
    return SignedPairKernel.from_rig(
        rig, rng.uniform(300.0, 700.0, 2), rng.uniform(300.0, 700.0, 2),
        max_epipolar_error_px=rng.uniform(0.5, 2.0), min_disparity_px=rng.uniform(0.0, 1.0),
        min_range=rng.uniform(0.5, 2.0), max_range=rng.uniform(20.0, 60.0),
        image_bounds_1=bounds[0], image_bounds_2=bounds[1])


def hard_pairs(rng, kernel, count, dtype=np.float64):
    """
    Return (count, 4) pixels that reach every branch of the kernel.

    Noise-free pairs (an epipolar error that cancels to rounding), noisy ones,
    wrong matches, pairs behind the rig, at zero disparity, too near, too
    far, NaN and ±inf in every column, and values beyond float32's range.
    """
    rig = kernel.rig
    depth = rng.uniform(0.2, 120.0, size=(count, 1))
    lateral = rng.uniform(-0.6, 0.6, size=(count, 2)) * depth
    truth = (rig.midpoint + depth * rig.optical_axis + lateral[:, :1] * rig.image_x_axis
             + lateral[:, 1:] * rig.image_y_axis)
    pairs = np.hstack([project(rig, truth, camera=1) + kernel.principal_point_1,
                       project(rig, truth, camera=2) + kernel.principal_point_2])
    rows = rng.permutation(count)
    noisy, wrong, behind, zero, special, huge, outside = np.array_split(rows[:count // 2], 7)
    pairs[noisy] += rng.normal(scale=0.7, size=(len(noisy), 4))
    pairs[wrong, 3] += rng.uniform(-30.0, 30.0, len(wrong))
    pairs[behind] = pairs[behind][:, [2, 3, 0, 1]]
    pairs[zero, 2:4] = pairs[zero, 0:2] - kernel.principal_point_1 + kernel.principal_point_2
    pairs[special, rng.integers(0, 4, len(special))] = rng.choice(
        [np.nan, np.inf, -np.inf], len(special))
    pairs[huge, rng.integers(0, 4, len(huge))] = rng.choice([1e38, -1e38, 1e300], len(huge))
    # Far outside an image (bounds of a few thousand px) but otherwise a match.
    pairs[outside] += rng.choice([-1.0, 1.0], (len(outside), 1)) * np.array([6000.0, 0, 6000.0, 0])
    with np.errstate(over='ignore'):
        return pairs.astype(dtype)


def run_both(kernel, pairs, threads=None):
    """Run both backends; return (numpy records, counts, valid), (numba ...)."""
    results = []
    for backend in ('numpy', 'numba'):
        out = np.full((pairs.shape[0], 5), 7.0, dtype=np.float32)
        valid = np.zeros(pairs.shape[0], dtype=np.bool_)
        counts = triangulate_records(kernel, pairs, out, valid_out=valid, backend=backend,
                                     threads=threads)
        results.append((out, counts, valid))
    return results


def assert_same_bytes(first, second):
    (out_1, counts_1, valid_1), (out_2, counts_2, valid_2) = first, second
    differing = np.flatnonzero(np.any(out_1.view(np.uint32) != out_2.view(np.uint32), axis=1))
    assert differing.size == 0, f'{differing.size} records differ, first {differing[:5]}'
    assert counts_1 == counts_2
    np.testing.assert_array_equal(valid_1, valid_2)


@pytest.mark.parametrize('dtype', [np.float32, np.float64])
@pytest.mark.parametrize('threads', [1, 2])
def test_numba_and_numpy_write_the_same_bytes_on_random_rigs(dtype, threads):
    rng = np.random.default_rng(11)
    reasons_seen = np.zeros(len(INVALID_REASONS) + 1, dtype=np.int64)
    for _ in range(12):
        kernel = random_kernel(rng, random_rig(rng))
        pairs = hard_pairs(rng, kernel, 3001, dtype)
        numpy_result, numba_result = run_both(kernel, pairs, threads)
        assert_same_bytes(numpy_result, numba_result)
        reasons_seen += numpy_result[1]
        assert sum(numpy_result[1]) == pairs.shape[0]
    # Every reason, and valid pairs, occurred (the test covers every branch).
    assert (reasons_seen > 100).all(), dict(zip(RecordCounts._fields, reasons_seen))


def test_invalid_rows_are_canonical_nan_and_valid_rows_finite():
    rng = np.random.default_rng(12)
    kernel = random_kernel(rng, random_rig(rng))
    pairs = hard_pairs(rng, kernel, 4000, np.float32)
    for out, counts, valid in run_both(kernel, pairs):
        bits = out.view(np.uint32)
        assert (bits[~valid, 0:3] == 0x7FC00000).all()
        assert np.isfinite(out[valid]).all()
        nan = np.isnan(out[:, 3:5])
        assert (bits[:, 3:5][nan] == 0x7FC00000).all()
        assert counts.valid == np.count_nonzero(valid)
        # A consumer re-testing the published values (and the pixels against the
        # image bounds) finds the same validity.
        disparity, epipolar = out[:, 3], out[:, 4]
        pixels = pairs.astype(np.float64)
        constants = kernel.constants
        inside = np.ones(len(pairs), dtype=bool)
        for column in range(4):
            low, high = constants[21 + 2 * column], constants[22 + 2 * column]
            inside &= (pixels[:, column] >= low) & (pixels[:, column] <= high)
        again = (inside & (disparity > 0.0) & (disparity >= kernel.min_disparity_px)
                 & (disparity <= kernel.max_disparity_px)
                 & (np.abs(epipolar) <= kernel.max_epipolar_error_px))
        np.testing.assert_array_equal(again, valid)


def _previous_node_validation(kernel, result, max_epipolar, low, high):
    """Validate as the node did before the kernel: float32 columns, the same order."""
    with np.errstate(over='ignore'):
        disparity = result.disparity.astype(np.float32)
        epipolar = result.epipolar_error.astype(np.float32)
    tri_valid = (disparity > 0.0) & (disparity < np.inf) & (np.abs(epipolar) < np.inf)
    within = np.abs(epipolar) <= max_epipolar
    finite = np.isfinite(disparity) & np.isfinite(epipolar)
    counts = {'non_finite': ~finite, 'outside_image': np.zeros_like(finite),
              'non_positive_disparity': finite & ~tri_valid,
              'epipolar_error': tri_valid & ~within,
              'too_far': tri_valid & within & (disparity < low),
              'too_near': tri_valid & within & (disparity > high)}
    valid = tri_valid & within & (disparity >= low) & (disparity <= high)
    return {k: int(np.count_nonzero(v)) for k, v in counts.items()}, valid


@pytest.mark.parametrize('backend', kernels.BACKENDS)
def test_points_agree_with_triangulate_to_float32_rounding(backend):
    rng = np.random.default_rng(13)
    for _ in range(10):
        rig = random_rig(rng)
        limits = {'max_epipolar_error_px': 1.0, 'min_disparity_px': 0.5, 'min_range': 1.0,
                  'max_range': 50.0}
        kernel = SignedPairKernel.from_rig(rig, (320.5, 240.25), (318.0, 241.0), **limits)
        pairs = hard_pairs(rng, kernel, 2000)
        # Pairs at zero disparity are positive or not by rounding: (18) in
        # another operation order may decide them otherwise.
        result = triangulate(rig, pairs[:, 0:2], pairs[:, 2:4],
                             principal_point_1=kernel.principal_point_1,
                             principal_point_2=kernel.principal_point_2)
        pairs = pairs[~(np.abs(result.disparity) < 1e-6)]
        out = np.empty((pairs.shape[0], 5), dtype=np.float32)
        valid = np.empty(pairs.shape[0], dtype=np.bool_)
        counts = triangulate_records(kernel, pairs, out, valid_out=valid, backend=backend)
        result = triangulate(rig, pairs[:, 0:2], pairs[:, 2:4],
                             principal_point_1=kernel.principal_point_1,
                             principal_point_2=kernel.principal_point_2)
        # The same validity and counters as the node's previous path.
        scale = rig.baseline * rig.focal_length
        previous, previous_valid = _previous_node_validation(
            kernel, result, 1.0, max(0.5, scale / 50.0), scale / 1.0)
        assert counts.invalid() == previous
        np.testing.assert_array_equal(valid, previous_valid)
        # Within one float32 step of (18) in float64 (plus its own rounding).
        reference = result.points[valid]
        bound = np.spacing(np.abs(reference).astype(np.float32)) + 1e-12 * np.abs(reference)
        assert (np.abs(out[valid, 0:3] - reference) <= bound).all()
        bound = np.spacing(np.abs(result.disparity[valid]).astype(np.float32))
        assert (np.abs(out[valid, 3] - result.disparity[valid]) <= bound).all()
        np.testing.assert_allclose(out[valid, 4], result.epipolar_error[valid],
                                   rtol=1.2e-7, atol=1e-9)


def test_each_reason_is_counted_by_its_first_failed_test():
    rig = NormalStereoRig.from_geometry([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0],
                                        [1.0, 0.0, 0.0], 500.0)
    # B d = 50 px m: range 1..25 m is disparity 2..50 px.
    kernel = SignedPairKernel.from_rig(rig, max_epipolar_error_px=1.0, min_range=1.0,
                                       max_range=25.0, image_bounds_1=(-100, 100, -50, 50),
                                       image_bounds_2=(-100, 100, -50, 50))
    assert (kernel.min_disparity_px, kernel.max_disparity_px) == (2.0, 50.0)
    pairs = np.array([
        [10.0, 0.0, 0.0, 0.0],          # valid: 10 px, 5 m
        [np.nan, 0.0, 0.0, 0.0],        # non_finite
        [0.0, 0.0, 0.0, np.inf],        # non_finite (ε)
        [0.0, 0.0, 5.0, 0.0],           # non_positive_disparity (behind)
        [3.0, 0.0, 3.0, 0.0],           # non_positive_disparity (zero)
        [0.0, 9.0, -60.0, 0.0],         # epipolar_error, although too near as well
        [1.0, 0.0, 0.0, 0.0],           # too_far (50 m)
        [60.0, 0.0, 0.0, 0.5],          # too_near (0.83 m), within the epipolar limit
        [2.0, 0.0, 0.0, 1.0],           # valid at the far and the epipolar limit
        [50.0, 0.0, 0.0, 0.0],          # valid at the near limit
        [110.0, 0.0, 100.0, 0.0],       # outside_image (u1 beyond 100)
        [10.0, -60.0, 0.0, -60.0],      # outside_image (v beyond -50), else valid
        [100.0, 50.0, 90.0, 50.0],      # valid on the image bounds
    ])
    expected = RecordCounts(non_finite=2, outside_image=2, non_positive_disparity=2,
                            epipolar_error=1, too_far=1, too_near=1, valid=4)
    for backend in kernels.BACKENDS:
        for dtype in (np.float32, np.float64):
            out = np.empty((len(pairs), 5), dtype=np.float32)
            valid = np.empty(len(pairs), dtype=np.bool_)
            counts = triangulate_records(kernel, pairs.astype(dtype), out, valid_out=valid,
                                         backend=backend)
            assert counts == expected
            assert counts.invalid() == dict(zip(INVALID_REASONS, expected[:6]))
            np.testing.assert_array_equal(valid, [1, 0, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 1])
            np.testing.assert_allclose(out[0], [0.1, 0.0, 5.0, 10.0, 0.0], atol=1e-6)
            assert np.isnan(out[1:8, 0:3]).all() and np.isfinite(out[8:10, 0:3]).all()
            assert np.isnan(out[10:12, 0:3]).all() and np.isfinite(out[12, 0:3]).all()
            assert out[5, 4] == 9.0         # the reason stays visible in the record


def test_strided_cloud_columns_give_the_packed_result():
    rng = np.random.default_rng(14)
    kernel = random_kernel(rng, random_rig(rng))
    pairs = hard_pairs(rng, kernel, 1000, np.float32)
    expected = run_both(kernel, pairs)[0]
    # A PointCloud2-like buffer: 28-byte points, an extra field first.
    for point_step in (16, 28):
        buffer = np.zeros(pairs.shape[0] * point_step + 8, dtype=np.uint8)
        view = np.ndarray((pairs.shape[0], 4), dtype=np.float32, buffer=buffer,
                          offset=point_step - 16, strides=(point_step, 4))
        view[:] = pairs
        view.flags.writeable = False
        uv_left, uv_right = view[:, 0:2], view[:, 2:4]
        columns = pair_array(uv_left, uv_right)
        assert np.shares_memory(columns, buffer)
        for numba_or_numpy in run_both(kernel, columns):
            assert_same_bytes(expected, numba_or_numpy)
    # Columns of separate arrays are packed into one copy.
    columns = pair_array(pairs[:, 0:2].copy(), pairs[:, 2:4].astype(np.float64))
    assert columns.dtype == np.float64 and columns.flags.c_contiguous
    for numba_or_numpy in run_both(kernel, columns):
        assert_same_bytes(expected, numba_or_numpy)


def test_two_threads_split_any_length_like_one():
    rng = np.random.default_rng(15)
    kernel = random_kernel(rng, random_rig(rng))
    pairs = hard_pairs(rng, kernel, 70000, np.float32)
    for count in (1, 2, 15, 17, 33, 1001, 70000):
        one = run_both(kernel, pairs[:count], threads=1)[1]
        two = run_both(kernel, pairs[:count], threads=2)[1]
        assert_same_bytes(one, two)
        out = np.empty((count, 5), dtype=np.float32)
        counts = kernels.triangulate_records_prange(kernel, pairs[:count], out)
        assert_same_bytes(one, (out, counts, one[2]))


@pytest.mark.parametrize('backend', kernels.BACKENDS)
def test_empty_input_writes_nothing_and_counts_nothing(backend):
    rig = NormalStereoRig.from_geometry([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0],
                                        [1.0, 0.0, 0.0], 500.0)
    kernel = SignedPairKernel.from_rig(rig)
    out = np.empty((0, 5), dtype=np.float32)
    counts = triangulate_records(kernel, np.empty((0, 4), dtype=np.float32), out,
                                 valid_out=np.empty(0, dtype=np.bool_), backend=backend)
    assert counts == (0, 0, 0, 0, 0, 0, 0)


def test_wrong_buffers_and_limits_are_value_errors():
    rig = NormalStereoRig.from_geometry([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0],
                                        [1.0, 0.0, 0.0], 500.0)
    kernel = SignedPairKernel.from_rig(rig)
    pairs = np.zeros((3, 4), dtype=np.float32)
    with pytest.raises(ValueError, match=r'pairs must have shape \(N, 4\).*\(3, 3\)'):
        triangulate_records(kernel, pairs[:, :3], np.empty((3, 5), np.float32))
    with pytest.raises(ValueError, match=r'out must be .* float32 .*\(3, 5\), got float64'):
        triangulate_records(kernel, pairs, np.empty((3, 5)))
    with pytest.raises(ValueError, match=r'out must be .*got float32 \(3, 5\) \(strided\)'):
        triangulate_records(kernel, pairs, np.empty((3, 6), np.float32)[:, :5])
    with pytest.raises(ValueError, match=r'valid_out must be .*\(3,\), got int64'):
        triangulate_records(kernel, pairs, np.empty((3, 5), np.float32),
                            valid_out=np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="backend must be one of .*got 'cuda'"):
        triangulate_records(kernel, pairs, np.empty((3, 5), np.float32), backend='cuda')
    with pytest.raises(ValueError, match='threads must be 1, 2 or None, got 4'):
        triangulate_records(kernel, pairs, np.empty((3, 5), np.float32), threads=4)
    with pytest.raises(ValueError, match='max_epipolar_error_px must be >= 0, got nan'):
        SignedPairKernel.from_rig(rig, max_epipolar_error_px=float('nan'))
    with pytest.raises(ValueError, match='max_range must be > 0, got 0'):
        SignedPairKernel.from_rig(rig, max_range=0)
    with pytest.raises(ValueError, match='principal_point_1 must be a finite 2-vector'):
        SignedPairKernel.from_rig(rig, (1.0, np.nan))


def _python(code, **env):
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env={**os.environ, **env}, check=True, timeout=120).stdout


def test_without_numba_the_numpy_kernel_runs_and_says_why():
    out = _python(
        "import sys; sys.modules['numba'] = None\n"
        'import numpy as np\n'
        'from stereo_normal_ros.core import kernels as k\n' + RIG_CODE
        + 'out = np.empty((1, 5), np.float32)\n'
        'print(k.default_backend(), k.pairs.warm_up()["backend"])\n'
        'print(k.triangulate_records(k.SignedPairKernel.from_rig(rig), '
        'np.array([[10.0, 0, 0, 0]]), out).valid, out[0, 2])\n'
        'print(k.NUMBA_UNAVAILABLE)\n')
    lines = out.splitlines()
    assert lines[0] == 'numpy numpy'
    assert lines[1] == '1 5.0'
    assert lines[2].startswith('numba cannot be imported (') and 'numpy kernel' in lines[2]


def test_a_second_process_loads_the_compiled_kernel_from_the_cache(tmp_path):
    code = ('import numpy as np\n'
            'from stereo_normal_ros.core import kernels as k\n' + RIG_CODE
            + 'k.triangulate_records(k.SignedPairKernel.from_rig(rig), '
            'np.zeros((1, 4), np.float32), np.empty((1, 5), np.float32), threads=1)\n'
            'stats = k.pairs._records_serial.stats\n'
            'print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()))\n')
    assert _python(code, NUMBA_CACHE_DIR=str(tmp_path)).split() == ['0', '1']
    assert list(tmp_path.rglob('*.nbi'))
    assert _python(code, NUMBA_CACHE_DIR=str(tmp_path)).split() == ['1', '0']


def test_warm_up_reports_the_backend_and_leaves_everything_compiled():
    report = kernels.pairs.warm_up()
    assert report['backend'] == 'numba' and report['version'] == kernels.numba.__version__
    assert report['seconds'] >= 0.0 and report['cache_error'] is None
    # Every variant the node calls is compiled: float32 and float64 input.
    assert len(kernels.pairs._records_serial.signatures) == 2
