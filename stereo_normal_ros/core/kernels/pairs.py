# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The node's per-pair kernel: signed (18), epipolar error and validity in one pass.

For every matched pair ``(u1, v1, u2, v2)`` (pixels) the kernel writes one
20-byte float32 record ``(x, y, z, disparity, epipolar_error)`` into a caller
buffer and counts the invalid pairs by reason. The arithmetic is the signed
solution (18) of :mod:`stereo_normal_ros.core.geometry`, with the principal
points and every constant folded in once per rig (float64 throughout)::

    a = u1 - u2,  b = v1 - v2
    δ_s = (e0 a + e1 b) - kδ                    signed disparity, (p1 - p2) · e
    ε   = (e0 b - e1 a) - kε                    epipolar error, (p1 - p2) · e⊥
    s   = (u1 + u2, v1 + v2) - (c1 + c2)        = p1 + p2
    r_P = r_Kcp + ((B r0 + (B/2) T_u s_u) + (B/2) T_v s_v) · (1 / δ_s)   (18)

A pair is valid when it passes, in this order (the first failed test is its
reason): ``non_finite`` (δ_s or ε not finite), ``outside_image`` (a pixel
outside its camera's image bounds, a margin included; infinite bounds where
the image size is unknown), ``non_positive_disparity``
(δ_s <= 0: behind the rig or at infinity), ``epipolar_error``
(|ε| > the limit), ``too_far`` (δ_s below the disparity of the far range
limit) and ``too_near`` (δ_s above that of the near limit). The tests are
made on the float32 disparity and epipolar error that the record carries,
against float32 limits, so what a consumer reads is what was tested. Invalid
pairs have ``x, y, z`` NaN; disparity and epipolar error are always written
(NaN canonical: 0x7fc00000).

Two implementations compute the same bytes: a numba loop (flat 1-D
indexing, no fast-math flag that changes a result, ``error_model='numpy'``
so that a division stays vectorisable, two threads for large inputs) and a
numpy reference that performs the same IEEE operations in the same order,
block by block. The numpy one runs where numba cannot be imported
(:data:`NUMBA_UNAVAILABLE` says why); callers log that.

numba caches the compiled kernels on disk (``cache=True``): beside this
file when its ``__pycache__`` is writable, else in the user's cache
directory (``$XDG_CACHE_HOME/numba`` or ``~/.cache/numba``), or wherever
``NUMBA_CACHE_DIR`` points. Where none is writable the kernels compile at
every start. :func:`warm_up` compiles or loads them ahead of the first pair.
"""

from dataclasses import dataclass
import math
import typing
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

from stereo_normal_ros.core.geometry import (
    adjacent_columns, NormalStereoRig, pair_principal_points)
from stereo_normal_ros.core.kernels.runtime import (
    backend_or_default, describe, float32_limit, jit, numba, read_only, require_numba,
    run_in_two_threads, ThreadScratch, warm_up_kernels)


__all__ = [
    'INVALID_REASONS',
    'PARALLEL_MIN_PAIRS',
    'RECORD_FIELDS',
    'RecordCounts',
    'SignedPairKernel',
    'pair_array',
    'triangulate_records',
    'triangulate_records_prange',
    'warm_up',
]

#: Fields of one output record, float32 each (20 bytes).
RECORD_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')
#: Why a pair is invalid, in the order the tests are made.
INVALID_REASONS = ('non_finite', 'outside_image', 'non_positive_disparity', 'epipolar_error',
                   'too_far', 'too_near')

# Inputs of at least this many pairs run in two threads (numba only). On
# this 2-core machine (load ~0.6) two threads took 1.7x the time of one at
# 65,536 pairs, the same at 131,072, 0.85x at 262,144, 0.72x at 524,288.
PARALLEL_MIN_PAIRS = 262144
# Pairs per chunk of the two threads: big enough that the ~5 us per chunk
# (Python, dispatch) is small, small enough that an unscheduled thread
# leaves little to wait for.
_MIN_CHUNK_PAIRS = 16384
_MAX_CHUNK_PAIRS = 131072
# The numpy kernel works through blocks of this many pairs, so that its
# temporaries stay in the CPU cache.
_BLOCK_PAIRS = 8192
_NAN32 = np.float32(np.nan)


class RecordCounts(typing.NamedTuple):
    """Pairs of one call of :func:`triangulate_records`, by outcome."""

    non_finite: int
    outside_image: int
    non_positive_disparity: int
    epipolar_error: int
    too_far: int
    too_near: int
    valid: int

    def invalid(self) -> Dict[str, int]:
        """Return ``{reason: count}`` of the invalid pairs (every reason, zeros too)."""
        return dict(zip(INVALID_REASONS, self[:len(INVALID_REASONS)]))


@dataclass(frozen=True, eq=False)
class SignedPairKernel:
    """
    The constants of the per-pair kernel for one rig, principal points and limits.

    Build it with :meth:`from_rig` (once per rig, not per message).

    Attributes
    ----------
    rig : NormalStereoRig
        The rig.
    principal_point_1, principal_point_2 : tuple of 2 float
        Principal points subtracted from camera 1's and camera 2's pixels.
    max_epipolar_error_px : float
        Largest accepted ``|ε|``, px (float32-rounded).
    min_disparity_px, max_disparity_px : float
        Accepted range of the signed disparity, px (float32-rounded; the
        far and near range limits in disparity).
    constants : tuple of 29 float
        The folded constants the loop reads, in its order.

    """

    rig: NormalStereoRig
    principal_point_1: Tuple[float, ...]
    principal_point_2: Tuple[float, ...]
    max_epipolar_error_px: float
    min_disparity_px: float
    max_disparity_px: float
    constants: Tuple[float, ...]

    @classmethod
    def from_rig(cls, rig: NormalStereoRig, principal_point_1: ArrayLike = (0.0, 0.0),
                 principal_point_2: ArrayLike = (0.0, 0.0), *,
                 max_epipolar_error_px: float = math.inf, min_disparity_px: float = 0.0,
                 min_range: float = 0.0, max_range: float = math.inf,
                 image_bounds_1: Optional[Sequence[float]] = None,
                 image_bounds_2: Optional[Sequence[float]] = None) -> 'SignedPairKernel':
        """
        Fold a rig, its principal points and the validity limits into constants.

        Parameters
        ----------
        rig : NormalStereoRig
            The rig constants.
        principal_point_1, principal_point_2 : array_like, shape (2,)
            Principal points of camera 1 and camera 2, px.
        max_epipolar_error_px : float, optional
            Pairs with ``|ε|`` above this are invalid (default: no limit).
        min_disparity_px : float, optional
            Pairs with a smaller signed disparity are invalid (default 0).
        min_range, max_range : float, optional
            Pairs whose point lies nearer / farther than this along the optical
            axis from the base are invalid (unit of the camera centres; the
            depth is ``B d / δ_s``, so these are disparity limits).
        image_bounds_1, image_bounds_2 : sequence of 4 float, optional
            ``(u_low, u_high, v_low, v_high)`` the pixels of camera 1 / 2 must
            lie within, bounds included (default: unbounded).

        Returns
        -------
        SignedPairKernel

        Raises
        ------
        ValueError
            If a principal point is not a finite 2-vector, or a limit is NaN,
            negative, or ``max_range`` is not positive.

        """
        centre_1, centre_2 = pair_principal_points(principal_point_1, principal_point_2)
        limits = {'max_epipolar_error_px': max_epipolar_error_px,
                  'min_disparity_px': min_disparity_px, 'min_range': min_range,
                  'max_range': max_range}
        for name, value in limits.items():
            value = float(value)
            if not value >= 0.0:
                raise ValueError(f'{name} must be >= 0, got {limits[name]!r}')
            limits[name] = value
        if not limits['max_range'] > 0.0:
            raise ValueError(f'max_range must be > 0, got {max_range!r}')
        bounds: typing.List[float] = []
        for name, given in (('image_bounds_1', image_bounds_1),
                            ('image_bounds_2', image_bounds_2)):
            box = (-math.inf, math.inf, -math.inf, math.inf) if given is None else \
                tuple(float(v) for v in given)
            if len(box) != 4 or any(math.isnan(v) for v in box) or \
                    not (box[0] <= box[1] and box[2] <= box[3]):
                raise ValueError(f'{name} must be (u_low, u_high, v_low, v_high) with '
                                 f'low <= high, got {box!r}')
            bounds.extend(box)
        # The depth along the axis is B d / δ_s: range limits are disparity limits.
        with np.errstate(over='ignore', invalid='ignore'):
            scale = rig.baseline * rig.focal_length
            low = max(limits['min_disparity_px'], scale / limits['max_range'])
            high = scale / limits['min_range'] if limits['min_range'] > 0.0 else math.inf
            e = rig.epipolar_direction
            difference = centre_1 - centre_2
            half_base = 0.5 * rig.baseline * rig.base_from_image     # (B/2) T, (3, 2)
            axis_term = rig.baseline * rig.axis_vector               # B r0
            folded = np.array([e[0] * difference[0] + e[1] * difference[1],
                               e[0] * difference[1] - e[1] * difference[0],
                               *(centre_1 + centre_2), *axis_term, *half_base.ravel()])
        if not (np.all(np.isfinite(folded)) and math.isfinite(scale) and math.isfinite(low)):
            raise ValueError(
                f'the kernel constants overflow: baseline {rig.baseline!r} x focal length '
                f'{rig.focal_length!r}, principal points {centre_1.tolist()} and '
                f'{centre_2.tolist()}, max_range {limits["max_range"]!r} are too large '
                'or too small together')
        constants = (
            float(e[0]), float(e[1]),
            float(e[0] * difference[0] + e[1] * difference[1]),      # kδ = e · (c1 - c2)
            float(e[0] * difference[1] - e[1] * difference[0]),      # kε = e⊥ · (c1 - c2)
            float(centre_1[0] + centre_2[0]), float(centre_1[1] + centre_2[1]),
            *(float(v) for v in axis_term),
            *(float(v) for v in half_base[:, 0]),
            *(float(v) for v in half_base[:, 1]),
            *(float(v) for v in rig.midpoint),
            float32_limit(limits['max_epipolar_error_px']), float32_limit(low),
            float32_limit(high), *bounds)
        return cls(rig=rig, principal_point_1=tuple(float(v) for v in centre_1),
                   principal_point_2=tuple(float(v) for v in centre_2),
                   max_epipolar_error_px=constants[18], min_disparity_px=constants[19],
                   max_disparity_px=constants[20], constants=constants)


# --------------------------------------------------------------------------
# numpy reference
# --------------------------------------------------------------------------

_SCRATCH = ThreadScratch()


def _scratch(block):
    """Return this thread's block temporaries: 12 float64, then 2 float32."""
    return tuple(_SCRATCH.array(f'float64_{i}', (block,)) for i in range(12)) + tuple(
        _SCRATCH.array(f'float32_{i}', (block,), np.float32) for i in range(2))


def _records_numpy(pairs, out, valid_out, constants):
    """
    Write the records of ``pairs`` (N, 4) into ``out`` (N, 5); return the counts.

    Every float operation is the numba loop's, in its order: each numpy call
    below is one IEEE operation per element.
    """
    n = pairs.shape[0]
    block = max(1, min(_BLOCK_PAIRS, n))
    scratch = _scratch(block)
    totals = np.zeros(6, dtype=np.int64)
    with np.errstate(all='ignore'):     # inf and NaN are results here, not errors
        for start in range(0, n, block):
            _numpy_block(pairs, out, valid_out, start, min(start + block, n), scratch,
                         constants, totals)
    return tuple(int(count) for count in totals)


def _numpy_block(pairs, out, valid_out, start, stop, scratch, constants, totals):
    """Compute the records of pairs ``start:stop``; add the counts to ``totals``."""
    (e0, e1, k_delta, k_eps, k_su, k_sv, a0, a1, a2, tu0, tu1, tu2, tv0, tv1, tv2,
     m0, m1, m2, max_eps, low, high, lu1, hu1, lv1, hv1, lu2, hu2, lv2, hv2) = constants
    k = stop - start
    u1, v1, u2, v2, a, b, ds, ep, su, sv, inv, t = (buffer[:k] for buffer in scratch[:12])
    d32, e32 = scratch[12][:k], scratch[13][:k]
    q = pairs[start:stop]
    for column, target in enumerate((u1, v1, u2, v2)):
        np.copyto(target, q[:, column])
    np.subtract(u1, u2, out=a)
    np.subtract(v1, v2, out=b)
    np.multiply(a, e0, out=ds)          # δ_s = (e0 a + e1 b) - kδ
    np.multiply(b, e1, out=t)
    np.add(ds, t, out=ds)
    np.subtract(ds, k_delta, out=ds)
    np.multiply(b, e0, out=ep)          # ε = (e0 b - e1 a) - kε
    np.multiply(a, e1, out=t)
    np.subtract(ep, t, out=ep)
    np.subtract(ep, k_eps, out=ep)
    np.add(u1, u2, out=su)
    np.subtract(su, k_su, out=su)
    np.add(v1, v2, out=sv)
    np.subtract(sv, k_sv, out=sv)
    np.divide(1.0, ds, out=inv)
    records = out[start:stop]
    for column, (ac, tuc, tvc, mc) in enumerate(
            ((a0, tu0, tv0, m0), (a1, tu1, tv1, m1), (a2, tu2, tv2, m2))):
        # m + ((a + tu su) + tv sv) · inv; x + y and x y are commutative bit for bit.
        np.multiply(su, tuc, out=a)
        np.add(a, ac, out=a)
        np.multiply(sv, tvc, out=t)
        np.add(a, t, out=a)
        np.multiply(a, inv, out=a)
        np.add(a, mc, out=a)
        np.copyto(records[:, column], a, casting='same_kind')
    np.copyto(d32, ds, casting='same_kind')
    np.copyto(e32, ep, casting='same_kind')
    finite = np.isfinite(d32)
    finite &= np.isfinite(e32)
    inside = finite.copy()
    for coordinate, low_bound, high_bound in ((u1, lu1, hu1), (v1, lv1, hv1), (u2, lu2, hu2),
                                              (v2, lv2, hv2)):
        inside &= coordinate >= low_bound
        inside &= coordinate <= high_bound
    positive = inside & (d32 > 0.0)
    within = positive & (np.abs(e32) <= np.float32(max_eps))
    far = within & (d32 < np.float32(low))
    near = within & ~far & (d32 > np.float32(high))
    counts = [int(np.count_nonzero(mask))
              for mask in (finite, inside, positive, within, far, near)]
    totals += (k - counts[0], counts[0] - counts[1], counts[1] - counts[2],
               counts[2] - counts[3], counts[4], counts[5])
    if counts[0] != k:
        d32[np.isnan(d32)] = _NAN32
        e32[np.isnan(e32)] = _NAN32
    records[:, 3] = d32
    records[:, 4] = e32
    valid = within & ~far & ~near
    if counts[3] - counts[4] - counts[5] != k:
        records[~valid, 0:3] = _NAN32
    if valid_out is not None:
        valid_out[start:stop] = valid


# --------------------------------------------------------------------------
# numba
# --------------------------------------------------------------------------

def _record(src, j, out, k, constants):
    """
    Compute pair ``src[j : j + 4]`` into record ``out[k : k + 5]``.

    Returns how many of the six validity tests, nested in their order,
    the pair passes (6: valid). Inlined into the loops below.
    """
    (e0, e1, k_delta, k_eps, k_su, k_sv, a0, a1, a2, tu0, tu1, tu2, tv0, tv1, tv2,
     m0, m1, m2, max_eps, low, high, lu1, hu1, lv1, hv1, lu2, hu2, lv2, hv2) = constants
    u1 = np.float64(src[j])
    v1 = np.float64(src[j + 1])
    u2 = np.float64(src[j + 2])
    v2 = np.float64(src[j + 3])
    a = u1 - u2
    b = v1 - v2
    ds = (e0 * a + e1 * b) - k_delta
    ep = (e0 * b - e1 * a) - k_eps
    d32 = np.float32(ds if ds == ds else np.nan)
    e32 = np.float32(ep if ep == ep else np.nan)
    # float32 tests against float32 limits, as a consumer of the record sees it.
    finite = (abs(d32) < np.float32(np.inf)) & (abs(e32) < np.float32(np.inf))
    inside = (finite & (u1 >= lu1) & (u1 <= hu1) & (v1 >= lv1) & (v1 <= hv1)
              & (u2 >= lu2) & (u2 <= hu2) & (v2 >= lv2) & (v2 <= hv2))
    positive = inside & (d32 > np.float32(0.0))
    within = positive & (abs(e32) <= np.float32(max_eps))
    not_far = within & (d32 >= np.float32(low))
    valid = not_far & (d32 <= np.float32(high))
    # An invalid pair computes m + (a + tu 0 + tv 0) · NaN, the canonical NaN
    # whatever its input. (Selecting NaN for the stored x, y, z instead made
    # LLVM store the records with scatter instructions, 1.5x the time per pair.)
    su = (u1 + u2) - k_su if valid else 0.0
    sv = (v1 + v2) - k_sv if valid else 0.0
    inv = 1.0 / ds if valid else np.nan
    out[k] = np.float32(m0 + ((a0 + tu0 * su) + tv0 * sv) * inv)
    out[k + 1] = np.float32(m1 + ((a1 + tu1 * su) + tv1 * sv) * inv)
    out[k + 2] = np.float32(m2 + ((a2 + tu2 * su) + tv2 * sv) * inv)
    out[k + 3] = d32
    out[k + 4] = e32
    return (np.uint8(finite) + np.uint8(inside) + np.uint8(positive) + np.uint8(within)
            + np.uint8(not_far) + np.uint8(valid))


def _block(src, step, n, out, passed, constants):
    """Compute ``n`` records; ``passed[i]`` receives pair i's passed-test count."""
    # Two copies of one loop: a literal stride vectorises, a variable one
    # (a PointCloud2 with more fields than the four) does not.
    if step == 4:
        for i in range(n):
            passed[i] = _record(src, 4 * i, out, 5 * i, constants)
    else:
        for i in range(n):
            passed[i] = _record(src, step * i, out, 5 * i, constants)


def _records_loop(src, step, n, out, valid_out, constants):
    """
    Write ``n`` records from the flat input ``src`` into the flat ``out``.

    Pair ``i`` is ``src[step * i : step * i + 4]``, its record
    ``out[5 * i : 5 * i + 5]``; ``valid_out`` is empty or receives ``n``
    flags. Returns the six invalid counts. The pairs go in blocks: the
    per-pair loop only stores how many tests each pair passed (a reduction
    in it would halve its vector width), a short loop per block counts them.
    """
    block = max(1, min(n, _BLOCK_PAIRS))
    passed = np.empty(block, dtype=np.uint8)
    want_valid = valid_out.shape[0] != 0
    # histogram[t]: pairs that passed exactly t tests (failed test t + 1).
    histogram = np.zeros(7, dtype=np.int64)
    for start in range(0, n, block):
        stop = min(start + block, n)
        m = stop - start
        tests = passed[:m]
        # Slices starting at 0: the loops index from 0, with no wraparound check.
        _block(src[step * start:step * (stop - 1) + 4], step, m, out[5 * start:5 * stop],
               tests, constants)
        # Seven 9-bit counters in one int64, one vector reduction: 504 pairs a time.
        for first in range(0, m, 504):
            part = tests[first:min(first + 504, m)]
            packed = 0
            for i in range(part.shape[0]):
                packed += np.int64(1) << (9 * np.int64(part[i]))
            for t in range(7):
                histogram[t] += (packed >> (9 * t)) & 511
        if want_valid:
            flags = valid_out[start:stop]
            for i in range(m):
                flags[i] = tests[i] == 6
    return (histogram[0], histogram[1], histogram[2], histogram[3], histogram[4],
            histogram[5])


def _records_two_chunks(src, step, n, out, valid_out, constants):
    """
    Run :func:`_records_loop` on two fixed halves in numba's thread pool.

    Not what :func:`triangulate_records` runs: a half waits for its thread,
    so when another process holds the second core (measured: load 1-2 on
    two cores) the call took up to 5x the one-thread time. bench-core times
    it (:func:`triangulate_records_prange`) beside the chunked two threads.
    """
    counts = np.zeros((2, 6), dtype=np.int64)
    # Split on a multiple of 16 pairs: 16 records are 5 cache lines.
    half = (n // 2) // 16 * 16
    want_valid = valid_out.shape[0] != 0
    for chunk in numba.prange(2):
        start = 0 if chunk == 0 else half
        stop = half if chunk == 0 else n
        count = stop - start
        if count > 0:
            valid_part = valid_out[start:stop] if want_valid else valid_out[0:0]
            part = _records_serial(src[step * start:step * (stop - 1) + 4], step, count,
                                   out[5 * start:5 * stop], valid_part, constants)
            for reason in range(6):
                counts[chunk, reason] = part[reason]
    total = counts[0] + counts[1]
    return (total[0], total[1], total[2], total[3], total[4], total[5])


if numba is not None:
    _record = jit(_record, inline='always')
    _block = jit(_block)
    _records_serial = jit(_records_loop)
    _records_prange = jit(_records_two_chunks, parallel=True)
else:
    _records_serial = _records_prange = None


def _chunk_pairs(n):
    """Return the pairs per chunk for two threads: 8+ chunks, 16k to 128k pairs."""
    return max(_MIN_CHUNK_PAIRS, min(_MAX_CHUNK_PAIRS, n // 8)) // 16 * 16


def pair_array(uv_1: ArrayLike, uv_2: ArrayLike) -> np.ndarray:
    """
    Return the pairs as one (N, 4) array ``[u1, v1, u2, v2]`` for the kernel.

    A view when ``uv_1`` and ``uv_2`` are adjacent columns of one buffer (an
    (N, 4) array, the four fields of a PointCloud2 in order), else a packed
    copy (float32 if both are float32, else float64).

    Parameters
    ----------
    uv_1, uv_2 : array_like, shape (N, 2)
        Pixels of camera 1 and camera 2.

    Returns
    -------
    ndarray, shape (N, 4)

    Raises
    ------
    ValueError
        If the shapes are not (N, 2) and equal.

    """
    uv_1 = np.asarray(uv_1)
    uv_2 = np.asarray(uv_2)
    if uv_1.ndim != 2 or uv_1.shape[1] != 2 or uv_1.shape != uv_2.shape:
        raise ValueError(f'uv_1 and uv_2 must both have shape (N, 2), got {uv_1.shape} and '
                         f'{uv_2.shape}')
    if uv_1.dtype in (np.float32, np.float64):
        view = adjacent_columns(uv_1, uv_2)
        if view is not None:
            return view
    dtype = np.float32 if uv_1.dtype == uv_2.dtype == np.float32 else np.float64
    pairs = np.empty((uv_1.shape[0], 4), dtype=dtype)
    pairs[:, 0:2] = uv_1
    pairs[:, 2:4] = uv_2
    return pairs


def _flat_input(pairs):
    """Return ``(flat, step)``: a read-only 1-D view of the pairs' buffer, or None."""
    if pairs.flags.c_contiguous:
        return read_only(pairs.reshape(-1)), 4
    item = pairs.dtype.itemsize
    row = pairs.strides[0]
    if pairs.strides[1] != item or row % item or row < 4 * item or not pairs.flags.aligned:
        return None
    step = row // item
    flat = np.lib.stride_tricks.as_strided(
        pairs, shape=((pairs.shape[0] - 1) * step + 4,), strides=(item,), writeable=False)
    return flat, step


def _check(pairs, out, valid_out):
    pairs = np.asarray(pairs)
    if pairs.ndim != 2 or pairs.shape[1] != 4:
        raise ValueError(f'pairs must have shape (N, 4) [u1, v1, u2, v2], got {pairs.shape}')
    if pairs.dtype not in (np.float32, np.float64):
        pairs = pairs.astype(np.float64)
    n = pairs.shape[0]
    if not (isinstance(out, np.ndarray) and out.dtype == np.float32 and out.shape == (n, 5)
            and out.flags.c_contiguous and out.flags.writeable):
        raise ValueError(f'out must be a writeable C-contiguous float32 array of shape '
                         f'({n}, 5), got {describe(out)}')
    if valid_out is not None and not (
            isinstance(valid_out, np.ndarray) and valid_out.dtype == np.bool_
            and valid_out.shape == (n,) and valid_out.flags.c_contiguous
            and valid_out.flags.writeable):
        raise ValueError(f'valid_out must be a writeable contiguous bool array of shape '
                         f'({n},), got {describe(valid_out)}')
    return pairs


_NO_VALID = np.zeros(0, dtype=np.bool_)


def triangulate_records(kernel: SignedPairKernel, pairs: np.ndarray, out: np.ndarray, *,
                        valid_out: Optional[np.ndarray] = None, backend: Optional[str] = None,
                        threads: Optional[int] = None) -> RecordCounts:
    """
    Triangulate pairs into 20-byte records and count the invalid ones.

    Parameters
    ----------
    kernel : SignedPairKernel
        Rig, principal points and limits, folded.
    pairs : ndarray, shape (N, 4)
        ``[u1, v1, u2, v2]`` in pixels, float32 or float64; rows may be
        strided (e.g. a view of a PointCloud2 buffer, see :func:`pair_array`).
    out : ndarray, shape (N, 5), float32, C-contiguous
        Receives ``(x, y, z, disparity, epipolar_error)`` per pair; ``x, y,
        z`` NaN where the pair is invalid.
    valid_out : ndarray, shape (N,), bool, optional
        Receives whether each pair is valid.
    backend : {'numba', 'numpy'}, optional
        Which implementation (default :func:`default_backend`); both write
        the same bytes.
    threads : {1, 2}, optional
        Threads of the numba kernel (default: 2 from
        ``PARALLEL_MIN_PAIRS`` pairs on, else 1). Two threads take chunks
        of the pairs as they come free (:func:`run_in_two_threads`).

    Returns
    -------
    RecordCounts
        Invalid pairs by reason, and the valid ones.

    Raises
    ------
    ValueError
        On a wrong shape, dtype or layout of ``pairs``, ``out`` or
        ``valid_out``, or an unknown or unavailable backend.

    """
    pairs = _check(pairs, out, valid_out)
    backend = backend_or_default(backend)
    if threads not in (None, 1, 2):
        raise ValueError(f'threads must be 1, 2 or None, got {threads!r}')
    n = pairs.shape[0]
    if n == 0:
        return RecordCounts(0, 0, 0, 0, 0, 0, 0)
    if backend == 'numpy':
        counts = _records_numpy(pairs, out, valid_out, kernel.constants)
    else:
        require_numba()
        flat = _flat_input(pairs)
        if flat is None:
            flat = _flat_input(np.ascontiguousarray(pairs))
        src, step = flat
        records = out.reshape(-1)
        flags = _NO_VALID if valid_out is None else valid_out
        parallel = threads == 2 or (threads is None and n >= PARALLEL_MIN_PAIRS)
        if parallel:
            want_valid = valid_out is not None

            def work(start, stop):
                return _records_serial(src[step * start:step * (stop - 1) + 4], step,
                                       stop - start, records[5 * start:5 * stop],
                                       flags[start:stop] if want_valid else flags,
                                       kernel.constants)
            parts = run_in_two_threads(work, n, _chunk_pairs(n))
            counts = [sum(part[reason] for part in parts) for reason in range(6)]
        else:
            counts = _records_serial(src, step, n, records, flags, kernel.constants)
    # mypy miscounts a starred sequence before a positional argument
    return RecordCounts(*counts, n - sum(counts))  # type: ignore[call-arg]


def triangulate_records_prange(kernel: SignedPairKernel, pairs: np.ndarray,
                               out: np.ndarray) -> RecordCounts:
    """
    Run the numba kernel in numba's prange over two fixed halves, for comparison.

    The same records and counts as :func:`triangulate_records` (no
    ``valid_out``); bench-core times it beside the two threads that
    :func:`triangulate_records` uses. Compiled on first use.
    """
    pairs = _check(pairs, out, None)
    require_numba('numba')
    n = pairs.shape[0]
    if n == 0:
        return RecordCounts(0, 0, 0, 0, 0, 0, 0)
    src, step = _flat_input(pairs) or _flat_input(np.ascontiguousarray(pairs))
    threads_before = numba.get_num_threads()
    try:
        numba.set_num_threads(min(2, threads_before))
        counts = _records_prange(src, step, n, out.reshape(-1), _NO_VALID, kernel.constants)
    finally:
        numba.set_num_threads(threads_before)
    # mypy miscounts a starred sequence before a positional argument
    return RecordCounts(*counts, n - sum(counts))  # type: ignore[call-arg]


def warm_up() -> Dict[str, Any]:
    """
    Compile, or load from numba's cache, every variant the node can call.

    Returns
    -------
    dict
        The report of :func:`~stereo_normal_ros.core.kernels.runtime.warm_up_kernels`
        (``backend``, ``seconds``, whether anything was compiled).

    """
    return warm_up_kernels(_warm_up_calls, (_records_serial,))


def _warm_up_calls() -> None:
    """Call the numba kernel with each input dtype, thread count and output."""
    rig = NormalStereoRig.from_geometry([0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0],
                                        [1.0, 0.0, 0.0], 500.0)
    kernel = SignedPairKernel.from_rig(rig)
    out = np.empty((2, 5), dtype=np.float32)
    valid = np.empty(2, dtype=np.bool_)
    for dtype in (np.float32, np.float64):
        pairs = np.array([[10.0, 0.0, 0.0, 0.0], [12.0, 1.0, 2.0, 1.0]], dtype=dtype)
        for threads in (1, 2):
            triangulate_records(kernel, pairs, out, threads=threads, backend='numba')
            triangulate_records(kernel, pairs, out, valid_out=valid, threads=threads,
                                backend='numba')
