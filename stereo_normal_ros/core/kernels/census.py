# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The census descriptor of pixels: their window brighter than its centre, packed in bits.

A numba loop (compiled with :func:`stereo_normal_ros.core.kernels.runtime.jit`)
and a numpy reference (``np.packbits`` of the comparisons) that give the
same bytes: the bits are the same integer comparisons, packed in the same
order (row by row, the centre left out, the first bit the most significant
of the first byte), the unused bits zero.
"""

import numpy as np

from stereo_normal_ros.core.kernels.runtime import backend_or_default, jit, numba

__all__ = ['census_descriptors', 'compiled_kernels']

_BITS = 64


def _census_numpy(gray, columns, rows, half_rows, half_columns):
    dv, du = np.mgrid[-half_rows:half_rows + 1, -half_columns:half_columns + 1]
    dv, du = dv.ravel(), du.ravel()
    centre = dv.size // 2
    dv, du = np.delete(dv, centre), np.delete(du, centre)
    window = gray[rows[:, None] + dv, columns[:, None] + du]
    bits = window > gray[rows, columns][:, None]
    bits = np.pad(bits, ((0, 0), (0, _BITS - bits.shape[1])))
    return np.packbits(bits, axis=1)


def _census_loop(gray, columns, rows, half_rows, half_columns, out):
    bits = (2 * half_rows + 1) * (2 * half_columns + 1) - 1
    for k in range(rows.shape[0]):
        r = rows[k]
        c = columns[k]
        centre = gray[r, c]
        word = np.uint64(0)
        for dv in range(-half_rows, half_rows + 1):
            source = gray[r + dv]
            for du in range(-half_columns, half_columns + 1):
                if dv == 0 and du == 0:
                    continue
                word = (word << np.uint64(1)) | np.uint64(source[c + du] > centre)
        word <<= np.uint64(_BITS - bits)
        for b in range(_BITS // 8):
            out[k, b] = np.uint8((word >> np.uint64(_BITS - 8 - 8 * b)) & np.uint64(0xFF))


def census_descriptors(gray: np.ndarray, columns: np.ndarray, rows: np.ndarray,
                       half_rows: int, half_columns: int, *,
                       backend: str | None = None) -> np.ndarray:
    """
    Return the census descriptor of pixels: their window's pixels brighter than its centre.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        The image.
    columns, rows : ndarray, shape (N,), int64
        Pixels at least `half_columns` columns and `half_rows` rows inside the image.
    half_rows, half_columns : int
        The window's half size: ``2 half_rows + 1`` rows of ``2 half_columns
        + 1`` pixels, at most 65 pixels in all.
    backend : {'numba', 'numpy'}, optional
        Implementation (default: numba where it imports).

    Returns
    -------
    ndarray, shape (N, 8), uint8
        One bit per pixel of the window but its centre (row by row, the
        first bit the most significant of the first byte), then zero bits.

    """
    if (2 * half_rows + 1) * (2 * half_columns + 1) - 1 > _BITS:
        raise ValueError(f'a census window of {2 * half_rows + 1} x {2 * half_columns + 1} '
                         f'pixels needs more than {_BITS} bits')
    columns = np.ascontiguousarray(columns, dtype=np.int64)
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    if backend_or_default(backend) == 'numpy' or numba is None:
        return _census_numpy(gray, columns, rows, half_rows, half_columns)
    out = np.empty((rows.shape[0], _BITS // 8), dtype=np.uint8)
    _census_compiled(np.ascontiguousarray(gray), columns, rows, half_rows, half_columns, out)
    return out


if numba is not None:
    _census_compiled = jit(_census_loop)
else:
    _census_compiled = None


def compiled_kernels() -> tuple:
    """Return this module's numba dispatchers, for a warm-up report (none without numba)."""
    return () if _census_compiled is None else (_census_compiled,)
