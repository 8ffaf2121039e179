# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The roofline of bench-core: whether memory or arithmetic bounds the node's kernel.

Two ceilings bound the kernel's rate: the memory floor (the fastest copy of
its traffic, 16 bytes read and 20 written per pair, measured in the same
run) and its arithmetic alone, measured on warm data: pairs and records
that stay in the last-level cache, called over and over without a flush.
The kernel on cold data reaches at most the lower of the two; the lower one
names what limits it.

Where arithmetic limits it, :data:`VARIANTS` say which operations cost most:
each is the kernel's per-pair loop with one operation removed (the
division, the image-bound tests, every validity test, the NaN
canonicalisation, the per-block counting), compiled here, timed warm in one
thread in interleaved rounds beside the same loop complete. They compute
wrong records on purpose and serve only this measurement; the product
kernel is :mod:`stereo_normal_ros.core.kernels`.
"""

import time
import typing

import numpy as np

from stereo_normal_ros.core import kernels
from stereo_normal_ros.core.kernels.runtime import numba

#: Bytes one pair occupies in a cache: 16 read, 20 written.
BYTES_PER_PAIR = 36
#: Pairs per block of the variants' loop, as the kernel's.
_BLOCK_PAIRS = 8192
# The kernel's compile options (core/compiled.py), cached on disk.
_JIT_OPTIONS = {'nogil': True, 'error_model': 'numpy', 'fastmath': False, 'cache': True}


def _jit(function, **options):
    return numba.njit(**_JIT_OPTIONS, **options)(function)


class Variant(typing.NamedTuple):
    """
    The kernel's loop with operations switched off.

    ``key`` names the figure ``variant_<key>_points_per_s``; ``operation``
    says what the variant leaves out (empty: nothing).
    """

    key: str
    operation: str
    division: bool = True
    bounds: bool = True
    validity: bool = True
    nan_canonical: bool = True
    counting: bool = True


#: The complete loop first (the reference the others are compared with).
VARIANTS = (
    Variant('complete', ''),
    Variant('no_division', 'the division (a multiplication by δ_s instead)', division=False),
    Variant('no_bounds', 'the 8 image-bound tests', bounds=False),
    Variant('no_validity', 'every validity test (all pairs valid)', validity=False,
            bounds=False),
    Variant('no_nan_canonical', 'the NaN canonicalisation', nan_canonical=False),
    Variant('no_counting', 'the per-block counting', counting=False),
)


def _make_loop(variant):
    """Return the compiled ``loop(src, n, out, constants)`` of one variant."""
    # Only booleans are free variables: numba caches such a closure on disk
    # (a compiled function as a free variable would defeat its cache key).
    division, bounds, validity = variant.division, variant.bounds, variant.validity
    nan_canonical, counting = variant.nan_canonical, variant.counting

    def loop(src, n, out, constants):
        (e0, e1, k_delta, k_eps, k_su, k_sv, a0, a1, a2, tu0, tu1, tu2, tv0, tv1, tv2,
         m0, m1, m2, max_eps, low, high, lu1, hu1, lv1, hv1, lu2, hu2, lv2, hv2) = constants
        size = max(1, min(n, _BLOCK_PAIRS))
        passed = np.empty(size, dtype=np.uint8)
        histogram = np.zeros(7, dtype=np.int64)
        for start in range(0, n, size):
            stop = min(start + size, n)
            m = stop - start
            # Slices from 0, as the kernel's blocks: the loop then vectorises.
            block_src = src[4 * start:4 * stop]
            block_out = out[5 * start:5 * stop]
            for i in range(m):
                j = 4 * i
                k = 5 * i
                u1 = np.float64(block_src[j])
                v1 = np.float64(block_src[j + 1])
                u2 = np.float64(block_src[j + 2])
                v2 = np.float64(block_src[j + 3])
                a = u1 - u2
                b = v1 - v2
                ds = (e0 * a + e1 * b) - k_delta
                ep = (e0 * b - e1 * a) - k_eps
                if nan_canonical:
                    d32 = np.float32(ds if ds == ds else np.nan)
                    e32 = np.float32(ep if ep == ep else np.nan)
                else:
                    d32 = np.float32(ds)
                    e32 = np.float32(ep)
                if validity:
                    finite = (abs(d32) < np.float32(np.inf)) & (abs(e32) < np.float32(np.inf))
                    if bounds:
                        inside = (finite & (u1 >= lu1) & (u1 <= hu1) & (v1 >= lv1)
                                  & (v1 <= hv1) & (u2 >= lu2) & (u2 <= hu2) & (v2 >= lv2)
                                  & (v2 <= hv2))
                    else:
                        inside = finite
                    positive = inside & (d32 > np.float32(0.0))
                    within = positive & (abs(e32) <= np.float32(max_eps))
                    not_far = within & (d32 >= np.float32(low))
                    valid = not_far & (d32 <= np.float32(high))
                else:
                    finite = inside = positive = within = not_far = valid = True
                su = (u1 + u2) - k_su if valid else 0.0
                sv = (v1 + v2) - k_sv if valid else 0.0
                if division:
                    inv = 1.0 / ds if valid else np.nan
                else:
                    inv = ds if valid else np.nan
                block_out[k] = np.float32(m0 + ((a0 + tu0 * su) + tv0 * sv) * inv)
                block_out[k + 1] = np.float32(m1 + ((a1 + tu1 * su) + tv1 * sv) * inv)
                block_out[k + 2] = np.float32(m2 + ((a2 + tu2 * su) + tv2 * sv) * inv)
                block_out[k + 3] = d32
                block_out[k + 4] = e32
                passed[i] = (np.uint8(finite) + np.uint8(inside) + np.uint8(positive)
                             + np.uint8(within) + np.uint8(not_far) + np.uint8(valid))
            if counting:
                for first in range(0, m, 504):
                    packed = 0
                    for i in range(first, min(first + 504, m)):
                        packed += np.int64(1) << (9 * np.int64(passed[i]))
                    for t in range(7):
                        histogram[t] += (packed >> (9 * t)) & 511
        return histogram[6]

    return _jit(loop)


def warm_pairs(points, cache_bytes):
    """Return how many pairs the warm runs use: a quarter of the cache, at most ``points``."""
    return max(16, min(points, cache_bytes // 4 // BYTES_PER_PAIR // 16 * 16))


def _rate(call, pairs, min_seconds, clock):
    """Return pairs per second of ``call`` repeated for at least ``min_seconds`` of ``clock``."""
    calls = 0
    start = clock()
    while True:
        call()
        calls += 1
        elapsed = clock() - start
        if elapsed >= min_seconds:
            return calls * pairs / elapsed


def roofline(workload_pairs, kernel, cache_bytes, repeat=7, min_seconds=0.02,
             variants=VARIANTS):
    """
    Time the kernel and its variants on warm data; return their figures.

    Parameters
    ----------
    workload_pairs : ndarray, shape (N, 4), float32, C-contiguous
        The benchmark's pairs; the first :func:`warm_pairs` of them are used.
    kernel : SignedPairKernel
        The node's kernel constants.
    cache_bytes : int
        The last-level cache size.
    repeat : int, optional
        Interleaved rounds; the median is quoted.
    min_seconds : float, optional
        Each timed sample repeats its call for at least this long.
    variants : sequence of Variant, optional
        The variants to time (numba only; none without numba).

    Returns
    -------
    dict
        ``warm_pairs``, ``warm_bytes``, ``warm_one_thread_points_per_s`` and
        ``warm_two_threads_points_per_s`` (the node's kernel, wall time),
        ``warm_one_thread_cpu_points_per_s`` (the same one thread per second
        of its CPU time), and ``variant_<key>_points_per_s`` for every
        variant (CPU time); the kernel's one-thread figures only (numpy
        backend) without numba.

    """
    count = warm_pairs(workload_pairs.shape[0], cache_bytes)
    pairs = np.ascontiguousarray(workload_pairs[:count])
    records = np.empty((count, 5), dtype=np.float32)
    flat_pairs, flat_records = pairs.reshape(-1), records.reshape(-1)
    calls = {}
    if numba is None:
        calls['warm_one_thread'] = lambda: kernels.triangulate_records(
            kernel, pairs, records, backend='numpy')
    else:
        for threads, key in ((1, 'warm_one_thread'), (2, 'warm_two_threads')):
            calls[key] = (lambda threads=threads: kernels.triangulate_records(
                kernel, pairs, records, backend='numba', threads=threads))
        for variant in variants:
            loop = _make_loop(variant)
            calls[f'variant_{variant.key}'] = (lambda loop=loop: loop(
                flat_pairs, count, flat_records, kernel.constants))
    calls['warm_one_thread_cpu'] = calls['warm_one_thread']
    for call in calls.values():     # compile, fault in, warm the cache
        call()
    samples = {key: [] for key in calls}
    for _ in range(repeat):
        for key, call in calls.items():
            # One thread's CPU time leaves out the time other processes held
            # the core: the variants and ``warm_one_thread_cpu`` are timed so.
            clock = time.thread_time if key.startswith('variant_') or key.endswith('_cpu') \
                else time.perf_counter
            samples[key].append(_rate(call, count, min_seconds, clock))
    figures = {'warm_pairs': count, 'warm_bytes': count * BYTES_PER_PAIR}
    figures.update({f'{key}_points_per_s': float(np.median(values))
                    for key, values in samples.items()})
    return figures


def cold_cpu_ns_per_pair(pairs, kernel, flush, repeat=7):
    """
    Return the CPU time per pair of the node's call on cold data, ns (median).

    ``flush()`` evicts the caches before every call; the call is the node's
    (default backend and threads), its CPU time that of every thread of
    this process.
    """
    records = np.empty((pairs.shape[0], 5), dtype=np.float32)
    kernels.triangulate_records(kernel, pairs, records)
    seconds = []
    for _ in range(repeat):
        flush()
        start = time.process_time()
        kernels.triangulate_records(kernel, pairs, records)
        seconds.append(time.process_time() - start)
    return 1e9 * float(np.median(seconds)) / pairs.shape[0]


#: Extra CPU time per pair on cold data, against warm, up to which the
#: kernel counts as arithmetic-bound: memory stalls are CPU time too.
STALL_TOLERANCE = 0.2


def verdict(figures):
    """
    Return what limits the kernel: ``('memory' | 'arithmetic', reason)``.

    A kernel that waits for memory spends the waiting in its CPU time: where
    its CPU time per pair on cold data (``cold_cpu_ns_per_pair``) exceeds
    that on warm data (``warm_cpu_ns_per_pair``) by more than
    :data:`STALL_TOLERANCE`, memory limits it, else arithmetic. CPU time
    leaves out the time other processes hold the cores, so the verdict
    stands on a shared machine. The reason also compares the two ceilings
    in wall time: the kernel's best warm rate and the memory floor.
    """
    cold_ns, warm_ns = figures['cold_cpu_ns_per_pair'], figures['warm_cpu_ns_per_pair']
    extra = cold_ns / warm_ns - 1.0
    bound = 'memory' if extra > STALL_TOLERANCE else 'arithmetic'
    warm = max(figures.get('warm_one_thread_points_per_s', 0.0),
               figures.get('warm_two_threads_points_per_s', 0.0))
    floor = figures['memory_floor_points_per_s']
    reason = (f'CPU time per pair cold {cold_ns:.2f} ns, warm {warm_ns:.2f} ns: cold data adds '
              f'{100 * extra:.0f} %; best warm rate {warm / 1e6:.1f} M '
              f'{"<" if warm < floor else ">="} floor {floor / 1e6:.1f} M pairs/s')
    return bound, reason


def costs(figures, variants=VARIANTS):
    """
    Return ``[(variant, ns per pair saved)]`` against the complete loop, largest first.

    A variant without an operation that costs something runs faster: the
    time per pair it saves, in one thread on warm data, is that operation's
    cost. Empty where the variants were not timed.
    """
    complete = figures.get('variant_complete_points_per_s')
    if not complete:
        return []
    saved = []
    for variant in variants[1:]:
        rate = figures.get(f'variant_{variant.key}_points_per_s')
        if rate:
            saved.append((variant, 1e9 / complete - 1e9 / rate))
    return sorted(saved, key=lambda item: -item[1])
