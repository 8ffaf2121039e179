# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Bucketing: the strongest points of each grid cell.

A numba loop (compiled with :func:`stereo_normal_ros.core.kernels.runtime.jit`)
and a numpy reference that pick the same points: both rank the points by a
stable sort of their responses (the loop counts FAST's whole-number scores
instead of merge-sorting them: the same order) and fill the cells in that
order.
"""

import numpy as np

from stereo_normal_ros.core.kernels.runtime import backend_or_default, jit, numba

__all__ = ['compiled_kernels', 'strongest_per_cell']

# Whole-number responses of at most this range are ordered by counting.
_COUNTING_RANGE = 65535


def _strongest_numpy(cell, response, cells, per_cell, count):
    order = np.argsort(-response, kind='stable')
    in_order = cell[order]
    by_cell = np.argsort(in_order, kind='stable')
    sorted_cell = in_order[by_cell]
    rank = np.empty(order.shape[0], dtype=np.int64)
    rank[by_cell] = np.arange(order.shape[0]) - np.searchsorted(sorted_cell, sorted_cell)
    keep = rank < per_cell
    kept = np.flatnonzero(keep)
    if kept.shape[0] >= count:
        return order[kept[:count]]
    rest = np.flatnonzero(~keep)[:count - kept.shape[0]]
    return order[np.sort(np.concatenate([kept, rest]))]


def _descending_loop(response):
    # The stable order of descending responses: by counting where they are
    # whole numbers of a narrow range (FAST's scores), else by merge sort.
    # Both order equal responses by index, as numpy's stable argsort does.
    n = response.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int64)
    low = response[0]
    high = response[0]
    countable = True
    for p in range(n):
        r = response[p]
        if not (np.isfinite(r) and r == np.floor(r)):
            countable = False
            break
        low = min(low, r)
        high = max(high, r)
    if not countable or high - low > _COUNTING_RANGE:
        return np.argsort(-response, kind='mergesort')
    # high - r is exact: whole numbers at most _COUNTING_RANGE apart.
    start = np.zeros(int(high - low) + 2, dtype=np.int64)
    for p in range(n):
        start[int(high - response[p]) + 1] += 1
    for v in range(start.shape[0] - 1):
        start[v + 1] += start[v]
    order = np.empty(n, dtype=np.int64)
    for p in range(n):
        key = int(high - response[p])
        order[start[key]] = p
        start[key] += 1
    return order


def _strongest_loop(cell, response, cells, per_cell, count):
    order = _descending_compiled(response)
    taken = np.zeros(cells, dtype=np.int64)
    keep = np.zeros(order.shape[0], dtype=np.bool_)
    kept = 0
    for position in range(order.shape[0]):
        c = cell[order[position]]
        if taken[c] < per_cell:
            taken[c] += 1
            if kept < count:
                keep[position] = True
            kept += 1
    if kept < count:
        for position in range(order.shape[0]):
            if kept >= count:
                break
            c = cell[order[position]]
            if not keep[position] and taken[c] >= per_cell:
                keep[position] = True
                kept += 1
    return order[keep]


def strongest_per_cell(cell: np.ndarray, response: np.ndarray, cells: int, per_cell: int,
                       count: int, *, backend: str | None = None) -> np.ndarray:
    """
    Pick up to `count` points: each cell's strongest `per_cell`, then the strongest of the rest.

    Points rank by response, larger first, equal responses by index (a
    stable sort). Every cell keeps its first ``per_cell`` points in that
    order; if more than `count` are kept, the first `count` of them stay;
    if fewer, the strongest points not kept fill up to `count`.

    Parameters
    ----------
    cell : ndarray, shape (N,), int64
        Grid cell of each point, in ``0 .. cells - 1``.
    response : ndarray, shape (N,), float64
        Strengths; larger is better (no NaN).
    cells, per_cell, count : int
        Number of cells, points kept per cell, points kept in all.
    backend : {'numba', 'numpy'}, optional
        Implementation (default: numba where it imports).

    Returns
    -------
    ndarray, shape (min(N, count),), int64
        Indices of the chosen points, strongest first.

    """
    cell = np.ascontiguousarray(cell, dtype=np.int64)
    response = np.ascontiguousarray(response, dtype=np.float64)
    if backend_or_default(backend) == 'numpy' or numba is None:
        return _strongest_numpy(cell, response, cells, per_cell, count)
    return _strongest_compiled(cell, response, cells, per_cell, count)


if numba is not None:
    _descending_compiled = jit(_descending_loop)
    _strongest_compiled = jit(_strongest_loop)
else:
    _descending_compiled = _strongest_compiled = None


def compiled_kernels() -> tuple:
    """Return this module's numba dispatchers, for a warm-up report (none without numba)."""
    return () if numba is None else (_descending_compiled, _strongest_compiled)
