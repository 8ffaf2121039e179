# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Benchmark of the geometry core: ``python -m stereo_normal_ros bench-core``.

Times, in one run on the same random pairs (float32 pixels of a tilted,
rotated normal rig, 3 % of them wrong matches), with the caches flushed
before every call: the node's kernel (signed (18), epipolar error and the
validity tests into 20-byte records; numba in two threads and in one, and
the numpy reference), the paper's unsigned (18), ``cv2.triangulatePoints``
with the equivalent projection matrices (plus the division out of
homogeneous coordinates), and the kernel's traffic (16 bytes read, 20
written per pair) as plain copies in one and two threads. The memory floor
is the fastest of these copies in the run, whichever it is. Prints points
per second (medians of interleaved rounds) and the ratios to the floor and
to OpenCV; the roofline (the kernel on cold and on warm data against the
floor: memory- or arithmetic-bound, and what its operations cost); then
three-view tracks of a three-camera rig (the n-view solver) against the
pair, timed alternately, with the cost ratio per point. The first line
names the machine: CPU model, cores, load average, date.

Every method is one :class:`Row`; another method is one more row.
"""

from dataclasses import dataclass
import json
import os
import time
import tracemalloc
import typing

import cv2
import numpy as np

from stereo_normal_ros.core import kernels
from stereo_normal_ros.core.geometry import NormalStereoRig, project, solution18, triangulate
from stereo_normal_ros.core.kernels import (
    default_backend, TrackKernel, triangulate_track_records)
from stereo_normal_ros.core.kernels.tracks import warm_up
from stereo_normal_ros.core.nview import NormalRig, project_tracks, triangulate_tracks
from stereo_normal_ros.tools import bench_roofline
from stereo_normal_ros.tools.arguments import positive_int
from stereo_normal_ros.tools.bench_memory import (
    CacheFlusher, last_level_cache_bytes, MemoryFloor)
from stereo_normal_ros.tools.machine import machine_facts, machine_line

#: Share of the pairs that are wrong matches (5 px off the epipolar line):
#: the node's kernel then takes its counting path, as on real frames.
WRONG_MATCH_SHARE = 0.03
# The node's default limits (config/stereo_normal.yaml).
_NODE_LIMITS = {'max_epipolar_error_px': 1.0, 'min_range': 0.5, 'max_range': 100.0}


def random_rig_and_pairs(points, seed=0):
    """
    Return a random normal rig and ``points`` float32 pairs of it.

    Returns
    -------
    rig : NormalStereoRig
    pairs : ndarray, shape (points, 4), float32
        ``[u1, v1, u2, v2]`` relative to the principal points, pixels.
    truth : ndarray, shape (points, 3)
        The scene points, metres.

    """
    rng = np.random.default_rng(seed)
    frame, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    i_axis, j_axis, axis = frame.T
    angle = rng.uniform(0.0, 2.0 * np.pi)
    base = 0.12 * (np.cos(angle) * i_axis + np.sin(angle) * j_axis)
    center_1 = rng.normal(size=3)
    rig = NormalStereoRig.from_geometry(center_1, center_1 + base, axis, i_axis, 700.0)
    depth = rng.uniform(1.0, 30.0, size=(points, 1))
    lateral = rng.uniform(-0.5, 0.5, size=(points, 2)) * depth
    truth = rig.midpoint + depth * axis + lateral[:, :1] * i_axis + lateral[:, 1:] * j_axis
    pairs = np.hstack([project(rig, truth, camera=1), project(rig, truth, camera=2)])
    return rig, pairs.astype(np.float32), truth


def projection_matrices(rig):
    """Return OpenCV 3x4 projection matrices equivalent to ``rig``."""
    rotation = np.vstack([rig.image_x_axis, rig.image_y_axis, rig.optical_axis])
    intrinsics = np.diag([rig.focal_length, rig.focal_length, 1.0])
    return [intrinsics @ np.hstack([rotation, -(rotation @ c)[:, None]])
            for c in (rig.center_1, rig.center_2)]


@dataclass(frozen=True, eq=False)
class Workload:
    """The pairs every row works on, their truth and the node's kernel constants."""

    rig: NormalStereoRig
    pairs: np.ndarray
    truth: np.ndarray
    correct: np.ndarray
    kernel: kernels.SignedPairKernel
    opencv_points: int

    @classmethod
    def build(cls, points, seed=0, opencv_points=1_000_000):
        """Return the workload of ``points`` pairs (OpenCV on the first ``opencv_points``)."""
        rig, pairs, truth = random_rig_and_pairs(points, seed)
        rng = np.random.default_rng(seed + 1)
        wrong = rng.random(points) < WRONG_MATCH_SHARE
        # 5 px across the base: off the epipolar line, whatever its direction.
        pairs[wrong, 2:4] += (5.0 * rig.epipolar_normal).astype(np.float32)
        kernel = kernels.SignedPairKernel.from_rig(rig, **_NODE_LIMITS)
        return cls(rig=rig, pairs=pairs, truth=truth, correct=~wrong, kernel=kernel,
                   opencv_points=min(points, opencv_points))


class Row(typing.NamedTuple):
    """
    One timed method of bench-core.

    ``prepare(workload)`` returns ``(call, check)``, or None where the method
    is not available (numba missing): ``call()`` is timed, ``check()``
    returns its largest error against the truth (m) or None. ``key`` names
    the figure ``<key>_points_per_s``; ``pairs`` says how many pairs one
    call handles ('all' or 'opencv'); ``repeat`` 'opencv' times the row
    only ``--opencv-repeat`` times; ``copy`` marks a way to move the
    kernel's traffic (16 B read, 20 B written per pair): the fastest of
    them is the floor.
    """

    key: str
    label: str
    prepare: typing.Callable
    pairs: str = 'all'
    repeat: str = 'all'
    copy: bool = False


def _max_error(points, workload, rows=None):
    truth = workload.truth if rows is None else workload.truth[:rows]
    correct = workload.correct if rows is None else workload.correct[:rows]
    return float(np.max(np.linalg.norm(points[correct] - truth[correct], axis=1)))


def _floor_row(threads, how):
    def prepare(workload):
        if how != 'numpy' and kernels.numba is None:
            return None
        floor = MemoryFloor(workload.pairs)

        def call():
            if how == 'numpy':
                floor.numpy_copy()
            elif how == 'copy':
                floor.numba_copy(threads)
            else:
                floor.numba_records(threads)

        def check():
            floor.check()
            return None
        return call, check
    return prepare


def _signed_row(backend, threads):
    def prepare(workload):
        if backend == 'numba' and kernels.numba is None:
            return None
        records = np.empty((workload.pairs.shape[0], 5), dtype=np.float32)
        uv_1, uv_2 = workload.pairs[:, 0:2], workload.pairs[:, 2:4]

        def call():
            # As the node does: the pair view of the message, the reused records.
            kernels.triangulate_records(workload.kernel, kernels.pair_array(uv_1, uv_2),
                                        records, backend=backend, threads=threads)

        def check():
            return _max_error(records[:, 0:3].astype(np.float64), workload)
        return call, check
    return prepare


def _prange_row(workload):
    if kernels.numba is None:
        return None
    records = np.empty((workload.pairs.shape[0], 5), dtype=np.float32)

    def call():
        kernels.triangulate_records_prange(workload.kernel, workload.pairs, records)
    return call, lambda: _max_error(records[:, 0:3].astype(np.float64), workload)


def _solution18_row(workload):
    points = np.empty((workload.pairs.shape[0], 3))
    uv_1, uv_2 = workload.pairs[:, 0:2], workload.pairs[:, 2:4]

    def call():
        solution18(workload.rig, uv_1, uv_2, out=points)
    return call, lambda: _max_error(points, workload)


def _opencv_row(workload):
    count = workload.opencv_points
    proj_1, proj_2 = projection_matrices(workload.rig)
    cv_1 = np.ascontiguousarray(workload.pairs[:count, 0:2].T)
    cv_2 = np.ascontiguousarray(workload.pairs[:count, 2:4].T)
    result = {}

    def call():
        homogeneous = cv2.triangulatePoints(proj_1, proj_2, cv_1, cv_2)
        result['points'] = cv2.convertPointsFromHomogeneous(homogeneous.T)[:, 0, :]
    return call, lambda: _max_error(result['points'], workload, count)


#: The rows, in the order they are reported. ``signed`` is the node's own
#: path: the default backend, the default thread choice.
ROWS = (
    Row('floor_numpy', 'memory floor: numpy copy + fill, 1 thread', _floor_row(1, 'numpy'),
        copy=True),
    Row('floor_one_thread', 'memory floor: numba copy loop, 1 thread', _floor_row(1, 'copy'),
        copy=True),
    Row('floor_two_threads', 'memory floor: numba copy loop, 2 threads',
        _floor_row(2, 'copy'), copy=True),
    Row('floor_records_one_thread', 'record-writing copy loop, 1 thread',
        _floor_row(1, 'records'), copy=True),
    Row('floor_records_two_threads', 'record-writing copy loop, 2 threads',
        _floor_row(2, 'records'), copy=True),
    Row('signed', "signed (18) + ε + validity, the node's kernel",
        _signed_row(None, None)),
    Row('signed_numba_one_thread', '  the same, numba, 1 thread', _signed_row('numba', 1)),
    Row('signed_numba_two_threads', '  the same, numba, 2 threads', _signed_row('numba', 2)),
    Row('signed_numba_prange', '  the same, numba prange, 2 fixed halves', _prange_row),
    Row('signed_numpy', '  the same, numpy reference', _signed_row('numpy', None)),
    Row('solution18', 'solution (18), |p1 - p2|, float64 (N, 3)', _solution18_row),
    Row('opencv', 'cv2.triangulatePoints (+ division)', _opencv_row, 'opencv', 'opencv'),
)


def _time_rows(workload, rows, repeat, opencv_repeat, flush):
    """Time the rows in interleaved rounds; return {key: [seconds]} and the errors."""
    prepared = {row.key: row.prepare(workload) for row in rows}
    errors = {}
    for row in rows:        # warm-up: compile, fault the buffers in, check
        if prepared[row.key] is not None:
            call, check = prepared[row.key]
            call()
            error = check()
            if error is not None:
                errors[row.key] = error
    times = {row.key: [] for row in rows if prepared[row.key] is not None}
    for round_index in range(repeat):
        for row in rows:
            if prepared[row.key] is None:
                continue
            if row.repeat == 'opencv' and round_index >= opencv_repeat:
                continue
            call = prepared[row.key][0]
            flush()
            start = time.perf_counter()
            call()
            times[row.key].append(time.perf_counter() - start)
    return times, errors


def _peak_extra_bytes(workload):
    """Peak memory of solution18 beyond its input and output."""
    uv_1, uv_2 = workload.pairs[:, 0:2], workload.pairs[:, 2:4]
    tracemalloc.start()
    tracemalloc.reset_peak()
    base_memory = tracemalloc.get_traced_memory()[0]
    result = solution18(workload.rig, uv_1, uv_2)
    peak_extra = tracemalloc.get_traced_memory()[1] - base_memory - result.nbytes
    tracemalloc.stop()
    return int(peak_extra)


def run(points=1_000_000, repeat=7, opencv_repeat=1, seed=0, *, flush_bytes=None,
        opencv_points=1_000_000, rows=ROWS):
    """
    Run the benchmark on ``points`` pairs and return its figures as a dict.

    ``flush_bytes`` (default: twice the last-level cache) is written before
    every timed call; 0 times warm caches. The memory floor is the fastest
    of the ``copy`` rows; the roofline times the kernel (and its variants,
    :mod:`~stereo_normal_ros.tools.bench_roofline`) on warm data after them.
    """
    machine = machine_facts()
    warm_up = kernels.pairs.warm_up()
    workload = Workload.build(points, seed, opencv_points)
    load_before = _load_average()
    cache_bytes = last_level_cache_bytes()
    flusher = CacheFlusher(2 * cache_bytes if flush_bytes is None else flush_bytes)
    times, errors = _time_rows(workload, rows, repeat, opencv_repeat, flusher)
    per_s = {}
    for row in rows:
        if row.key in times:
            count = workload.opencv_points if row.pairs == 'opencv' else points
            per_s[row.key] = count / float(np.median(times[row.key]))
    floor_key, floor = honest_floor(per_s, rows)
    figures = {
        'machine_facts': machine,
        'points': points,
        'repeat': repeat,
        'cold_cache': flusher.nbytes > 0,
        'flush_bytes': flusher.nbytes,
        'wrong_match_share': WRONG_MATCH_SHARE,
        'opencv_points': workload.opencv_points,
        'opencv_repeat': min(opencv_repeat, repeat),
    }
    figures.update({f'{key}_points_per_s': value for key, value in per_s.items()})
    figures['memory_floor_points_per_s'] = floor
    figures['memory_floor'] = floor_key
    figures['memory_floor_label'] = next(row.label for row in rows if row.key == floor_key)
    for key in ('solution18', 'signed', 'signed_numpy'):
        if key in per_s:
            figures[f'{key}_over_opencv'] = per_s[key] / per_s['opencv']
            figures[f'{key}_fraction_of_floor'] = per_s[key] / floor
    figures.update({
        'signed_threads': 2 if points >= kernels.PARALLEL_MIN_PAIRS
        and warm_up['backend'] == 'numba' else 1,
        'input_bytes': int(workload.pairs.nbytes),
        'output_bytes': int(points * 3 * np.dtype(np.float64).itemsize),
        'record_bytes': int(points * 5 * np.dtype(np.float32).itemsize),
        'peak_extra_bytes': _peak_extra_bytes(workload),
        'max_error_m': errors,
        'kernel': warm_up,
        'load_average': [load_before, _load_average()],
        'machine': f'{machine["cpu_model"]}, {machine["cores"]} cores, '
                   f'numpy {np.__version__}, OpenCV {cv2.__version__}',
    })
    figures.update(roofline_figures(workload, figures, cache_bytes, repeat, flusher))
    figures.update(tracks_figures(points, repeat, seed))
    return figures


def honest_floor(per_s, rows=ROWS):
    """
    Return ``(key, pairs per second)`` of the fastest copy row measured.

    Every ``copy`` row moves the kernel's traffic, 16 bytes read and 20
    written per pair, one way or another (numpy or numba, one thread or
    two): the fastest of them in the run is what this machine can do, the
    floor the kernel's share is taken against.
    """
    copies = {row.key: per_s[row.key] for row in rows if row.copy and row.key in per_s}
    if not copies:
        raise ValueError('no copy row was measured: no memory floor')
    key = max(copies, key=copies.get)
    return key, copies[key]


def roofline_figures(workload, figures, cache_bytes, repeat, flusher):
    """
    Return the roofline figures: the kernel warm, its variants, the verdict.

    ``roofline_cold_one_thread`` and ``roofline_cold_two_threads`` are the
    kernel's rows of the table (the numpy reference's rate for both where
    numba is missing); ``warm_*`` the same calls on cache-resident pairs
    (:func:`bench_roofline.roofline`); ``cold_cpu_ns_per_pair`` and
    ``warm_cpu_ns_per_pair`` the node's call's CPU time per pair on cold
    and on warm data; ``roofline_bound`` 'memory' or 'arithmetic'
    (:func:`bench_roofline.verdict`); ``operation_cost_ns`` what each
    removed operation saves per pair (one thread, warm, CPU time), largest
    first.
    """
    warm = bench_roofline.roofline(workload.pairs, workload.kernel, cache_bytes,
                                   repeat=repeat)
    numpy_rate = figures.get('signed_numpy_points_per_s')
    result = dict(warm)
    result['cold_cpu_ns_per_pair'] = bench_roofline.cold_cpu_ns_per_pair(
        workload.pairs, workload.kernel, flusher, repeat)
    result['warm_cpu_ns_per_pair'] = 1e9 / warm['warm_one_thread_cpu_points_per_s']
    result['roofline_cold_one_thread_points_per_s'] = figures.get(
        'signed_numba_one_thread_points_per_s', numpy_rate)
    result['roofline_cold_two_threads_points_per_s'] = figures.get(
        'signed_numba_two_threads_points_per_s', numpy_rate)
    bound, reason = bench_roofline.verdict({**figures, **result})
    result['roofline_bound'] = bound
    result['roofline_reason'] = reason
    result['operation_cost_ns'] = {
        variant.key: ns for variant, ns in bench_roofline.costs(warm)}
    return result


def _load_average():
    """Return the 1-minute load average (other work on the machine), or None."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def random_rig_and_tracks(points, seed=0):
    """
    Return a tilted, rotated three-camera normal rig and ``points`` float32 tracks.

    The pair of :func:`random_rig_and_pairs` (12 cm base) plus a camera 12 cm
    above its midpoint along the image y axis; every camera sees every point.
    """
    pair, _, truth = random_rig_and_pairs(points, seed)
    top = pair.midpoint - 0.12 * pair.image_y_axis
    rig = NormalRig.from_geometry([pair.center_1, pair.center_2, top], pair.optical_axis,
                                  pair.image_x_axis, pair.focal_length)
    return rig, project_tracks(rig, truth).astype(np.float32), truth


def _seconds(function):
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def tracks_figures(points=1_000_000, repeat=7, seed=0):
    """Time three-view tracks and the signed pair kernel alternately; return figures."""
    pair, pairs, _ = random_rig_and_pairs(points, seed)
    rig, tracks, truth = random_rig_and_tracks(points, seed)
    uv_1, uv_2 = pairs[:, 0:2], pairs[:, 2:4]
    error = float(np.max(np.linalg.norm(triangulate_tracks(rig, tracks).points - truth, axis=1)))
    triangulate(pair, uv_1, uv_2)
    pair_times, track_times = [], []
    for _ in range(repeat):
        pair_times.append(_seconds(lambda: triangulate(pair, uv_1, uv_2)))
        track_times.append(_seconds(lambda: triangulate_tracks(rig, tracks)))
    t_pair, t_tracks = float(np.median(pair_times)), float(np.median(track_times))
    return {'tracks_points_per_s': points / t_tracks,
            'tracks_pair_points_per_s': points / t_pair,
            'tracks_cost_over_pair': t_tracks / t_pair,
            'tracks_max_error_m': error,
            **tracks_kernel_figures(points, repeat, seed)}


def tracks_report_lines(figures):
    """Return the three-view lines of the report."""
    f = figures
    return [
        f'  three-view tracks (n-view ML)   {f["tracks_points_per_s"]:>14,.0f} tracks/s '
        f'(signed pair alternately: {f["tracks_pair_points_per_s"]:,.0f} points/s)',
        f'  three views / pair, cost per point: {f["tracks_cost_over_pair"]:.2f}x   '
        f'(max error vs truth {f["tracks_max_error_m"]:.1e} m)',
        f'  three-view tracks, node kernel   {f["tracks_kernel_points_per_s"]:>14,.0f} tracks/s '
        f'({f["tracks_kernel_backend"]}: records, validity, counts)',
        f'  node kernel / pair, cost per point: {f["tracks_kernel_cost_over_pair"]:.2f}x   '
        f'(max error vs truth {f["tracks_kernel_max_error_m"]:.1e} m, '
        f'{f["tracks_kernel_valid"]:,} valid)',
    ]


def tracks_kernel_figures(points=1_000_000, repeat=7, seed=0, pair_kernel=None):
    """
    Time the node's per-track kernel and a pair kernel alternately; return figures.

    Three-view tracks of :func:`random_rig_and_tracks` through the compiled
    kernel (records, statuses and counts against the node's default range
    and residual limits), and ``pair_kernel(pairs)`` (default: the signed
    (18) with validity) on the same points' pairs.
    """
    pair, pairs, _ = random_rig_and_pairs(points, seed)
    rig, tracks, truth = random_rig_and_tracks(points, seed)
    if pair_kernel is None:
        def pair_kernel(pairs):
            return triangulate(pair, pairs[:, 0:2], pairs[:, 2:4])
    kernel = TrackKernel.from_rig(rig, max_residual_px=1.0, min_depth=0.5, max_depth=100.0)
    records = np.empty((points, 5), dtype=np.float32)
    status = np.empty(points, dtype=np.uint8)
    warm_up((rig.camera_count,), (tracks.dtype,))

    def compiled():
        return triangulate_track_records(kernel, tracks, records, status_out=status)

    valid = compiled().valid
    error = float(np.max(np.linalg.norm(records[:, 0:3] - truth, axis=1)))
    pair_kernel(pairs)
    pair_times, kernel_times = [], []
    for _ in range(repeat):
        for function, times in ((lambda: pair_kernel(pairs), pair_times),
                                (compiled, kernel_times)):
            start = time.perf_counter()
            function()
            times.append(time.perf_counter() - start)
    t_pair, t_kernel = float(np.median(pair_times)), float(np.median(kernel_times))
    return {'tracks_kernel_backend': default_backend(),
            'tracks_kernel_points_per_s': points / t_kernel,
            'tracks_kernel_pair_points_per_s': points / t_pair,
            'tracks_kernel_cost_over_pair': t_kernel / t_pair,
            'tracks_kernel_valid': int(valid),
            'tracks_kernel_max_error_m': error}


def _kernel_text(report):
    if report['backend'] != 'numba':
        return f'kernel: numpy ({report["reason"]})'
    source = 'loaded from the cache' if report['loaded_from_cache'] else 'compiled'
    return f'kernel: numba {report["version"]}, {source} in {report["seconds"]:.2f} s'


def format_report(figures, rows=ROWS):
    """Return the benchmark figures as readable lines."""
    f = figures
    flush = (f'cold cache ({f["flush_bytes"] / 2 ** 20:,.0f} MiB written before every call)'
             if f['cold_cache'] else 'warm cache')
    lines = [
        f'bench-core: {machine_line(f["machine_facts"])}',
        f'  {f["points"]:,} float32 pairs ({100 * f["wrong_match_share"]:.0f} % '
        f'wrong matches), {flush}, median of {f["repeat"]} interleaved rounds',
        f'  {f["machine"]}; {_kernel_text(f["kernel"])}; load average '
        f'{f["load_average"][0]} before, {f["load_average"][1]} after',
        f'  {"method":<56} {"pairs/s":>10} {"of floor":>9} {"x OpenCV":>9}',
    ]
    floor = f['memory_floor_points_per_s']
    for row in rows:
        value = f.get(f'{row.key}_points_per_s')
        if value is None:
            lines.append(f'  {row.label:<56} {"n/a":>10}')
            continue
        label = row.label
        if row.key == 'signed':
            threads = f['signed_threads']
            label += f' ({threads} thread{"s" if threads > 1 else ""})'
        if row.key == 'opencv':
            label += f', {f["opencv_points"]:,} pairs'
        lines.append(f'  {label:<56} {value / 1e6:>8.1f} M {100 * value / floor:>8.1f} % '
                     f'{value / f["opencv_points_per_s"]:>8.0f}x'
                     + ('  <- floor' if row.key == f['memory_floor'] else ''))
    lines += [
        f'  floor = the fastest copy of 16 B read, 20 B written per pair: '
        f'{f["memory_floor_label"]} ({f["memory_floor"]}), {floor / 1e6:.1f} M pairs/s; '
        f'signed (the node\'s): {100 * f["signed_fraction_of_floor"]:.1f} % of it, '
        f'{f["signed_over_opencv"]:.0f}x OpenCV',
        *roofline_report_lines(f),
        f'  peak extra memory of (18): {f["peak_extra_bytes"] / 2**20:.2f} MiB beyond its '
        f'{f["input_bytes"] / 2**20:.1f} MiB input and {f["output_bytes"] / 2**20:.1f} MiB '
        'output',
        '  max error vs truth, correct matches (m): ' + ', '.join(
            f'{k} {v:.1e}' for k, v in f['max_error_m'].items()),
    ]
    lines += tracks_report_lines(f)
    return '\n'.join(lines)


def _million(value):
    return 'n/a' if value is None else f'{value / 1e6:.1f} M'


def roofline_report_lines(figures):
    """Return the roofline line and, where the variants ran, the operations' costs."""
    f = figures
    lines = [
        f'  roofline: kernel cold 1 thread {_million(f["roofline_cold_one_thread_points_per_s"])}'
        f', 2 threads {_million(f["roofline_cold_two_threads_points_per_s"])}; warm '
        f'({f["warm_bytes"] / 2 ** 20:.1f} MiB, cache-resident) 1 thread '
        f'{_million(f.get("warm_one_thread_points_per_s"))} (per CPU-second '
        f'{_million(f.get("warm_one_thread_cpu_points_per_s"))}), 2 threads '
        f'{_million(f.get("warm_two_threads_points_per_s"))}; floor '
        f'{_million(f["memory_floor_points_per_s"])} -> {f["roofline_bound"]}-bound '
        f'({f["roofline_reason"]})',
    ]
    complete = f.get('variant_complete_points_per_s')
    if complete:
        operations = {variant.key: variant.operation for variant in bench_roofline.VARIANTS}
        lines.append(
            f'  cost per pair, 1 thread warm, CPU time (the loop compiled here: '
            f'{1e9 / complete:.2f} ns; saved without one operation): ' + ', '.join(
                f'{operations[key]} {ns:.2f} ns' for key, ns in f['operation_cost_ns'].items()))
    return lines


def _run(args):
    for points in args.points:
        if points < 1:
            raise ValueError(f'--points must be at least 1, got {points}')
    if args.repeat < 1:
        raise ValueError(f'--repeat must be at least 1, got {args.repeat}')
    if args.flush_mib is not None and not args.flush_mib >= 0.0:
        raise ValueError(f'--flush-mib must be >= 0, got {args.flush_mib}')
    flush_bytes = None if args.flush_mib is None else int(args.flush_mib * 2 ** 20)
    results = []
    for points in args.points:
        figures = run(points, args.repeat, args.opencv_repeat, flush_bytes=flush_bytes,
                      opencv_points=args.opencv_points)
        results.append(figures)
        if not args.json:
            print(format_report(figures), flush=True)
    if args.json:
        # The first size's figures at the top level, as with one size; every
        # size's under 'runs'.
        figures = dict(results[0])
        if len(results) > 1:
            figures['runs'] = results
        print(json.dumps(figures, indent=2))
    return 0


def register(subparsers):
    """Add the ``bench-core`` command."""
    parser = subparsers.add_parser(
        'bench-core', help="time the node's kernel, (18) and OpenCV against the memory floor",
        description=__doc__.split('\n\n')[1])
    parser.add_argument('--points', type=int, nargs='+', default=[1_000_000, 10_000_000],
                        help='numbers of pairs, one run each (default 1,000,000 and '
                             '10,000,000)')
    parser.add_argument('--repeat', type=int, default=7,
                        help='interleaved rounds; the median is quoted (default 7)')
    parser.add_argument('--opencv-repeat', type=int, default=1,
                        help='timed runs of cv2.triangulatePoints (slow: ~8 s per million)')
    parser.add_argument('--opencv-points', type=positive_int, default=1_000_000,
                        help='pairs given to cv2.triangulatePoints (at most --points; '
                             'its rate does not depend on the count)')
    parser.add_argument('--flush-mib', type=float, default=None,
                        help='MiB written before every timed call (default: twice the '
                             'last-level cache; 0: warm caches)')
    parser.add_argument('--json', action='store_true',
                        help="print the figures as JSON (the first --points' at the top "
                             "level, every one's under 'runs')")
    parser.set_defaults(func=_run)
