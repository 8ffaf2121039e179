# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The node's per-track kernel: n-view triangulation, residual and validity in one pass.

For every feature track (pixels ``(u_k, v_k)`` in each camera k of a normal
rig, NaN or inf where unseen) the kernel writes one float32 record
``(x, y, z, views, residual_px)`` into a caller buffer and counts the invalid
tracks by reason. The arithmetic is the closed-form maximum-likelihood
solution of :mod:`stereo_normal_ros.core.nview` written as masked sums
(``w_k`` 1 where camera k saw the track, ``q_k`` its pixels minus the
principal point, ``m_k`` the camera's layout, ``z_k`` its axial offset),
float64 throughout, in this order (every sum runs over the cameras in
order and starts from camera 0's term, 0 where it did not see the track)::

    v = Σ w_k,  p = (Σ w_k q_k) (1/v),  m̄ = (Σ w_k m_k) (1/v),  z̄ = (Σ w_k z_k) (1/v)
    g_k = m_k - m̄,   S = Σ w_k |g_k|²,   X = Σ w_k g_k·q_k
    a = X · (-(1 / S)),   rss = Σ w_k |(q_k - p) + a g_k|²
    P = (((K_c + m̄_u i) + m̄_v j) + z̄ ζ) + ((i p_u + j p_v) + d ζ) · (1 / a)
    residual_px = sqrt(float32(rss · (1 / (2v - 3)))),   depth = d (1 / a)

(``1/v`` and ``1 / (2v - 3)`` from tables by view count.)

Tracks seen by every camera (the common case) run through the same sums
with everything that depends only on which cameras saw the track (``v``,
``g_k``, ``-(1 / S)``, ``K̄``) folded into constants once per rig: the same
IEEE operations on the same values, so the same bits. A track that some
camera did not see is detected in that pass (its sums are not finite) and
solved again by the masked sums.

A track is valid when it passes, in this order (the first failed test is
its reason, :data:`INVALID_REASONS`): ``too_few_views`` (fewer than two
cameras saw it), ``outside_image`` (a keypoint of a camera that saw it lies
outside that camera's image bounds, compared in float64 on the pixels as
given, or flagged by the caller), ``behind_or_at_infinity`` (not
``0 < a``, ``1 / a`` or ``rss`` not finite), ``too_near`` / ``too_far``
(depth along the axis outside the range limits) and ``residual`` (the
float32 residual above the float32 limit: what a consumer reads is what was
tested; the square root is taken in float32). Invalid tracks have
``x, y, z`` NaN; views and residual are always written (the residual NaN
below two views; NaN canonical: 0x7fc00000).

Two implementations compute the same bytes: a numba loop (flat 1-D
indexing, no fast-math flag: 'contract' would fuse multiply-adds that the
reference rounds twice, 'arcp' turns divisions into multiplications;
``error_model='numpy'``) and a numpy reference that performs the same
operations in the same order, block by block. The numpy one runs where
numba cannot be imported (:data:`NUMBA_UNAVAILABLE` says why). numba
caches the compiled kernels on disk (``cache=True``), one per number of
cameras and input dtype; :func:`warm_up` compiles or loads them ahead of
the first track.
"""

from dataclasses import dataclass
import math
import typing
from typing import Any, Dict, Iterable, Optional, Tuple

import numpy as np
from numpy.typing import ArrayLike

from stereo_normal_ros.core.kernels.runtime import (
    backend_or_default, describe, float32_limit, jit, numba, read_only, require_numba,
    ThreadScratch, warm_up_kernels)
from stereo_normal_ros.core.nview import NormalRig, rig_principal_points


__all__ = [
    'INVALID_REASONS',
    'TRACK_RECORD_FIELDS',
    'TrackCounts',
    'TrackKernel',
    'VALID',
    'triangulate_track_records',
    'warm_up',
]

#: Fields of one output record, float32 each (the first five columns of ``out``).
TRACK_RECORD_FIELDS = ('x', 'y', 'z', 'views', 'residual_px')
#: Why a track is invalid, in the order the tests are made. A track's status
#: is the index of its first failed test, ``len(INVALID_REASONS)`` when valid.
INVALID_REASONS = ('too_few_views', 'outside_image', 'behind_or_at_infinity', 'too_near',
                   'too_far', 'residual')
#: Status of a valid track.
VALID = len(INVALID_REASONS)

# Tracks are computed in blocks of this many, so that the numpy kernel's
# temporaries and the numba kernel's statuses stay in the CPU cache.
_BLOCK_TRACKS = 8192
# The status the all-cameras pass gives a track some camera did not see.
_UNSEEN = 255
_NAN32 = np.float32(np.nan)

# The constants tuple: a header, the tables by view count, then per camera.
_I, _J, _DZ = 0, 3, 6                          # i, j, d ζ (3 each)
_D, _MAX_RESIDUAL, _MIN_DEPTH, _MAX_DEPTH = 9, 10, 11, 12
_CENTROID, _AXIS = 13, 16                      # K_c, ζ (3 each)
# Folded for the tracks every camera saw: 1 / n, -(1 / S), 1 / (2n - 3), K̄.
_INV_N, _NEG_INV_S, _INV_DOF_N, _CENTRE_ALL = 19, 20, 21, 22
_HEADER = 25
# After the header: 1 / v for v = 0..n, then 1 / (2v - 3) (NaN below 2 views).
# Per camera: principal point (2), layout m (2), axial offset z, bounds (4),
# g = m - m̄ of all cameras (2).
_PP, _M, _Z, _BOUNDS, _G = 0, 2, 4, 5, 9
_PER_CAMERA = 11


def _camera_count(constants):
    """Return n from the length of a constants tuple (a compile-time constant in numba)."""
    return (len(constants) - _HEADER - 2) // (_PER_CAMERA + 2)


def _camera(n, k):
    """Return where camera k's constants start in the tuple of an n-camera rig."""
    return _HEADER + 2 * (n + 1) + _PER_CAMERA * k


class TrackCounts(typing.NamedTuple):
    """Tracks of one call of :func:`triangulate_track_records`, by outcome."""

    too_few_views: int
    outside_image: int
    behind_or_at_infinity: int
    too_near: int
    too_far: int
    residual: int
    valid: int

    def invalid(self) -> Dict[str, int]:
        """Return ``{reason: count}`` of the invalid tracks (every reason, zeros too)."""
        return dict(zip(INVALID_REASONS, self[:len(INVALID_REASONS)]))


def _bounds(image_sizes, margin_px, n):
    """Return the (n, 4) float64 bounds ``(u_low, u_high, v_low, v_high)`` of the images."""
    bounds = np.tile([-math.inf, math.inf, -math.inf, math.inf], (n, 1))
    if image_sizes is None:
        return bounds
    sizes = np.asarray(image_sizes, dtype=np.float64)
    if sizes.shape != (n, 2) or not np.all(np.isfinite(sizes)) or np.any(sizes < 0.0):
        raise ValueError(f'image_sizes must be ({n}, 2) finite (width, height) >= 0, got '
                         f'{np.asarray(image_sizes)!r}')
    margin = float(margin_px)
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f'image_margin_px must be finite and >= 0, got {margin_px!r}')
    for k, (width, height) in enumerate(sizes.tolist()):
        if width > 0.0 and height > 0.0:
            # Pixel centres at integers: the image spans -0.5 .. size - 0.5.
            bounds[k] = (-0.5 - margin, width - 0.5 + margin, -0.5 - margin,
                         height - 0.5 + margin)
    return bounds


@dataclass(frozen=True, eq=False)
class TrackKernel:
    """
    The constants of the per-track kernel for one rig, principal points and limits.

    Build it with :meth:`from_rig` (once per rig, not per message).

    Attributes
    ----------
    rig : NormalRig
        The rig.
    principal_points : ndarray, shape (n, 2)
        Subtracted from each camera's pixels (read-only).
    max_residual_px : float
        Largest accepted residual, px (float32-rounded).
    min_depth, max_depth : float
        Accepted depth along the optical axis, unit of the centres.
    image_bounds : ndarray, shape (n, 4)
        ``(u_low, u_high, v_low, v_high)`` of each camera's image, px
        (infinite where the size is not known; read-only).
    constants : tuple of float
        The folded constants the loop reads, in its order.

    """

    rig: NormalRig
    principal_points: np.ndarray
    max_residual_px: float
    min_depth: float
    max_depth: float
    image_bounds: np.ndarray
    constants: Tuple[float, ...]

    @classmethod
    def from_rig(cls, rig: NormalRig, principal_points: Optional[ArrayLike] = None, *,
                 max_residual_px: float = math.inf, min_depth: float = 0.0,
                 max_depth: float = math.inf, image_sizes: Optional[ArrayLike] = None,
                 image_margin_px: float = 0.0) -> 'TrackKernel':
        """
        Fold a rig, its principal points and the validity limits into constants.

        Parameters
        ----------
        rig : NormalRig
            The rig constants.
        principal_points : array_like, shape (n, 2), optional
            Principal point of each camera, px (default 0).
        max_residual_px : float, optional
            Tracks whose RMS residual per degree of freedom exceeds this are
            invalid (default: no limit).
        min_depth, max_depth : float, optional
            Tracks whose point lies nearer / farther than this along the
            optical axis from the cameras' plane are invalid (unit of the
            centres; default 0 and no limit).
        image_sizes : array_like, shape (n, 2), optional
            ``(width, height)`` of each camera's image, px; 0 where unknown
            (that camera's keypoints are not checked). Default: no check.
        image_margin_px : float, optional
            How far outside its image a keypoint may lie, px. A keypoint is
            inside when ``-0.5 - margin <= u <= width - 0.5 + margin`` (pixel
            centres at integers) and the same for ``v`` with the height.

        Returns
        -------
        TrackKernel

        Raises
        ------
        ValueError
            If the principal points are not a finite (n, 2) array, a limit is
            NaN or negative, ``max_depth`` or ``max_residual_px`` is not
            positive, or the image sizes or margin are bad.

        """
        if not isinstance(rig, NormalRig):
            raise ValueError(f'rig must be a NormalRig, got {type(rig).__name__}')
        n = rig.camera_count
        # A copy: it is made read-only below.
        pp = np.array(rig_principal_points(rig, principal_points))
        limits = {'max_residual_px': max_residual_px, 'min_depth': min_depth,
                  'max_depth': max_depth}
        for name, value in limits.items():
            value = float(value)
            if not value >= 0.0:
                raise ValueError(f'{name} must be >= 0, got {limits[name]!r}')
            limits[name] = value
        for name in ('max_residual_px', 'max_depth'):
            if not limits[name] > 0.0:
                raise ValueError(f'{name} must be > 0, got {limits[name]!r}')
        bounds = _bounds(image_sizes, image_margin_px, n)
        layout = [tuple(float(x) for x in row) for row in rig.layout]
        axial = [float(z) for z in rig.axial_offsets]
        inverse_views = [math.inf] + [1.0 / v for v in range(1, n + 1)]
        inverse_dof = [math.nan, math.nan] + [1.0 / (2 * v - 3) for v in range(2, n + 1)]
        # The masked sums of a track every camera saw, in the loops' order.
        inv_n = inverse_views[n]
        sum_mu, sum_mv, sum_z = layout[0][0], layout[0][1], axial[0]
        for (mu, mv), z in zip(layout[1:], axial[1:]):
            sum_mu, sum_mv, sum_z = sum_mu + mu, sum_mv + mv, sum_z + z
        mean_mu, mean_mv, mean_z = sum_mu * inv_n, sum_mv * inv_n, sum_z * inv_n
        centred = [(mu - mean_mu, mv - mean_mv) for mu, mv in layout]
        spread = centred[0][0] * centred[0][0] + centred[0][1] * centred[0][1]
        for gu, gv in centred[1:]:
            spread = spread + (gu * gu + gv * gv)
        i_axis = [float(x) for x in rig.image_x_axis]
        j_axis = [float(x) for x in rig.image_y_axis]
        zeta = [float(x) for x in rig.optical_axis]
        centroid = [float(x) for x in rig.centroid]
        d = rig.focal_length
        centre_all = [((centroid[c] + mean_mu * i_axis[c]) + mean_mv * j_axis[c])
                      + mean_z * zeta[c] for c in range(3)]
        constants = (
            *i_axis, *j_axis, *(d * x for x in zeta), d,
            float32_limit(limits['max_residual_px']), limits['min_depth'],
            limits['max_depth'], *centroid, *zeta,
            inv_n, -(1.0 / spread), inverse_dof[n], *centre_all,
            *inverse_views, *inverse_dof)
        for k in range(n):
            constants += (float(pp[k, 0]), float(pp[k, 1]), *layout[k], axial[k],
                          *(float(b) for b in bounds[k]), *centred[k])
        assert _camera_count(constants) == n and len(constants) == _camera(n, n)
        pp.setflags(write=False)
        bounds.setflags(write=False)
        return cls(rig=rig, principal_points=pp, max_residual_px=constants[_MAX_RESIDUAL],
                   min_depth=limits['min_depth'], max_depth=limits['max_depth'],
                   image_bounds=bounds, constants=constants)


# --------------------------------------------------------------------------
# numpy reference
# --------------------------------------------------------------------------

def _records_numpy(tracks, out, status_out, outside, constants):
    """Write the records of ``tracks`` (N, n, 2) into ``out``; return the counts."""
    count = tracks.shape[0]
    block = max(1, min(_BLOCK_TRACKS, count))
    totals = np.zeros(VALID + 1, dtype=np.int64)
    with np.errstate(all='ignore'):     # inf and NaN are results here, not errors
        for start in range(0, count, block):
            stop = min(start + block, count)
            status = _numpy_block(tracks[start:stop], out[start:stop],
                                  None if outside is None else outside[start:stop], constants)
            totals += np.bincount(status, minlength=VALID + 1)
            if status_out is not None:
                status_out[start:stop] = status
    return tuple(int(t) for t in totals[:VALID])


def _running(total, term, k):
    """Return ``term`` for the first camera, else ``total + term``."""
    return term if k == 0 else total + term


def _numpy_block(tracks, records, outside, c):
    """
    Compute the records of one block by the masked sums; return the statuses (uint8).

    The numba loops' operations in their order: every numpy call below is
    one IEEE operation per element. A block every camera saw takes the
    folded constants instead of the masked sums, as the numba loop does
    (the same values, so the same bits).
    """
    n = _camera_count(c)
    pixels = np.empty((2, n, tracks.shape[0]))
    np.copyto(pixels, tracks.transpose(2, 1, 0))    # float32 -> float64 is exact
    u, w = pixels                                   # (n, k) each, contiguous rows
    cams = [_camera(n, k) for k in range(n)]
    qu = [u[k] - c[b + _PP] for k, b in enumerate(cams)]
    qv = [w[k] - c[b + _PP + 1] for k, b in enumerate(cams)]
    seen = [(np.abs(qu[k]) < np.inf) & (np.abs(qv[k]) < np.inf) for k in range(n)]
    every = all(s.all() for s in seen)

    def kept(k, value):
        return value if every else np.where(seen[k], value, 0.0)

    inside = np.ones(tracks.shape[0], dtype=bool) if outside is None else ~outside
    su = sv = None
    for k, b in enumerate(cams):
        su = _running(su, kept(k, qu[k]), k)
        sv = _running(sv, kept(k, qv[k]), k)
        low_u, high_u, low_v, high_v = c[b + _BOUNDS:b + _BOUNDS + 4]
        within = (u[k] >= low_u) & (u[k] <= high_u) & (w[k] >= low_v) & (w[k] <= high_v)
        inside &= within if every else ~seen[k] | within
    tables = np.asarray(c[_HEADER:_HEADER + 2 * (n + 1)])
    if every:
        views = n
        inv_v, neg_inv_spread, inv_dof = c[_INV_N], c[_NEG_INV_S], c[_INV_DOF_N]
        gu = [c[b + _G] for b in cams]
        gv = [c[b + _G + 1] for b in cams]
        centre = [c[_CENTRE_ALL + axis] for axis in range(3)]
    else:
        views = np.count_nonzero(seen, axis=0)
        inv_v, inv_dof = tables[views], tables[n + 1 + views]
        smu = smv = sz = None
        for k, b in enumerate(cams):
            smu = _running(smu, kept(k, c[b + _M]), k)
            smv = _running(smv, kept(k, c[b + _M + 1]), k)
            sz = _running(sz, kept(k, c[b + _Z]), k)
        mbu, mbv, zb = smu * inv_v, smv * inv_v, sz * inv_v
        gu = [c[b + _M] - mbu for b in cams]
        gv = [c[b + _M + 1] - mbv for b in cams]
        spread = None
        for k in range(n):
            spread = _running(spread, kept(k, gu[k] * gu[k] + gv[k] * gv[k]), k)
        neg_inv_spread = -(1.0 / spread)
        centre = [((c[_CENTROID + axis] + mbu * c[_I + axis]) + mbv * c[_J + axis])
                  + zb * c[_AXIS + axis] for axis in range(3)]
    pu, pv = su * inv_v, sv * inv_v
    cross = None
    for k in range(n):
        cross = _running(cross, kept(k, gu[k] * qu[k] + gv[k] * qv[k]), k)
    a = cross * neg_inv_spread
    rss = None
    for k in range(n):
        ru = (qu[k] - pu) + a * gu[k]
        rv = (qv[k] - pv) + a * gv[k]
        rss = _running(rss, kept(k, ru * ru + rv * rv), k)
    inv_a = 1.0 / a
    depth = c[_D] * inv_a
    passed = [np.asarray(views) >= 2]
    passed.append(passed[-1] & inside)
    passed.append(passed[-1] & (a > 0.0) & (inv_a < np.inf) & (rss < np.inf))
    passed.append(passed[-1] & (depth >= c[_MIN_DEPTH]))
    passed.append(passed[-1] & (depth <= c[_MAX_DEPTH]))
    residual = np.sqrt((rss * inv_dof).astype(np.float32))
    residual[np.isnan(residual)] = _NAN32
    valid = passed[-1] & (residual <= np.float32(c[_MAX_RESIDUAL]))
    passed.append(valid)
    status = np.zeros(tracks.shape[0], dtype=np.uint8)
    for test in passed:
        status += test
    for axis in range(3):
        records[:, axis] = centre[axis] + (
            (c[_I + axis] * pu + c[_J + axis] * pv) + c[_DZ + axis]) * inv_a
        records[~valid, axis] = _NAN32
    records[:, 3] = views
    records[:, 4] = residual
    return status


# --------------------------------------------------------------------------
# numba
# --------------------------------------------------------------------------

def _full_track(src, j, out, o, c):
    """
    Compute track ``src[j : j + 2n]``, as seen by every camera, into ``out[o : o + 5]``.

    Returns its status, or 255 when some camera did not see it (the record
    is then to be computed again by :func:`_masked_track`). Inlined.
    """
    n = (len(c) - _HEADER - 2) // (_PER_CAMERA + 2)      # constant: the tuple type
    first = _HEADER + 2 * (n + 1)
    su = 0.0
    sv = 0.0
    inside = True
    for k in range(n):
        b = first + _PER_CAMERA * k
        u = np.float64(src[j + 2 * k])
        w = np.float64(src[j + 2 * k + 1])
        qu = u - c[b + _PP]
        qv = w - c[b + _PP + 1]
        inside = inside & (u >= c[b + _BOUNDS]) & (u <= c[b + _BOUNDS + 1]) \
            & (w >= c[b + _BOUNDS + 2]) & (w <= c[b + _BOUNDS + 3])
        su = qu if k == 0 else su + qu
        sv = qv if k == 0 else sv + qv
    # A sum of finite values is finite or overflows (a track the masked sums
    # then take): the sums are finite when every camera saw the track.
    finite = abs(su + sv) < np.inf
    pu = su * c[_INV_N]
    pv = sv * c[_INV_N]
    cross = 0.0
    for k in range(n):
        b = first + _PER_CAMERA * k
        term = (c[b + _G] * (np.float64(src[j + 2 * k]) - c[b + _PP])
                + c[b + _G + 1] * (np.float64(src[j + 2 * k + 1]) - c[b + _PP + 1]))
        cross = term if k == 0 else cross + term
    a = cross * c[_NEG_INV_S]
    rss = 0.0
    for k in range(n):
        b = first + _PER_CAMERA * k
        ru = ((np.float64(src[j + 2 * k]) - c[b + _PP]) - pu) + a * c[b + _G]
        rv = ((np.float64(src[j + 2 * k + 1]) - c[b + _PP + 1]) - pv) + a * c[b + _G + 1]
        term = ru * ru + rv * rv
        rss = term if k == 0 else rss + term
    inv_a = 1.0 / a
    depth = c[_D] * inv_a
    t2 = inside & (a > 0.0) & (inv_a < np.inf) & (rss < np.inf)
    t3 = t2 & (depth >= c[_MIN_DEPTH])
    t4 = t3 & (depth <= c[_MAX_DEPTH])
    residual = np.sqrt(np.float32(rss * c[_INV_DOF_N]))
    residual = residual if residual == residual else np.float32(np.nan)
    valid = t4 & (residual <= np.float32(c[_MAX_RESIDUAL]))
    # An invalid track computes K̄ + (0 + 0 + d ζ) · NaN: the canonical NaN.
    # (Selecting NaN for the stored x, y, z instead costs scattered stores.)
    pu_kept = pu if valid else 0.0
    pv_kept = pv if valid else 0.0
    inv_kept = inv_a if valid else np.nan
    # Stored in the record's dtype (float32; float64 where the tests ask for it).
    for axis in range(3):
        out[o + axis] = c[_CENTRE_ALL + axis] + (
            (c[_I + axis] * pu_kept + c[_J + axis] * pv_kept) + c[_DZ + axis]) * inv_kept
    out[o + 3] = n
    out[o + 4] = residual
    # The number of tests passed, as a chain of byte blends (cheaper than a sum).
    status = np.uint8(2) if inside else np.uint8(1)
    status = np.uint8(3) if t2 else status
    status = np.uint8(4) if t3 else status
    status = np.uint8(5) if t4 else status
    status = np.uint8(6) if valid else status
    return status if finite else np.uint8(_UNSEEN)


def _masked_track(src, j, out, o, c, flagged):
    """Compute track ``src[j : j + 2n]`` by the masked sums into ``out[o : o + 5]``."""
    n = (len(c) - _HEADER - 2) // (_PER_CAMERA + 2)      # constant: the tuple type
    first = _HEADER + 2 * (n + 1)
    views = 0
    su = 0.0
    sv = 0.0
    smu = 0.0
    smv = 0.0
    sz = 0.0
    inside = not flagged
    for k in range(n):
        b = first + _PER_CAMERA * k
        u = np.float64(src[j + 2 * k])
        w = np.float64(src[j + 2 * k + 1])
        qu = u - c[b + _PP]
        qv = w - c[b + _PP + 1]
        s = (abs(qu) < np.inf) & (abs(qv) < np.inf)
        views += 1 if s else 0
        term = qu if s else 0.0
        su = term if k == 0 else su + term
        term = qv if s else 0.0
        sv = term if k == 0 else sv + term
        term = c[b + _M] if s else 0.0
        smu = term if k == 0 else smu + term
        term = c[b + _M + 1] if s else 0.0
        smv = term if k == 0 else smv + term
        term = c[b + _Z] if s else 0.0
        sz = term if k == 0 else sz + term
        within = (u >= c[b + _BOUNDS]) & (u <= c[b + _BOUNDS + 1]) \
            & (w >= c[b + _BOUNDS + 2]) & (w <= c[b + _BOUNDS + 3])
        inside = inside & ((not s) | within)
    inv_v = c[_HEADER + views]
    pu = su * inv_v
    pv = sv * inv_v
    mbu = smu * inv_v
    mbv = smv * inv_v
    zb = sz * inv_v
    spread = 0.0
    cross = 0.0
    for k in range(n):
        b = first + _PER_CAMERA * k
        qu = np.float64(src[j + 2 * k]) - c[b + _PP]
        qv = np.float64(src[j + 2 * k + 1]) - c[b + _PP + 1]
        s = (abs(qu) < np.inf) & (abs(qv) < np.inf)
        gu = c[b + _M] - mbu
        gv = c[b + _M + 1] - mbv
        term = (gu * gu + gv * gv) if s else 0.0
        spread = term if k == 0 else spread + term
        term = (gu * qu + gv * qv) if s else 0.0
        cross = term if k == 0 else cross + term
    a = cross * -(1.0 / spread)
    rss = 0.0
    for k in range(n):
        b = first + _PER_CAMERA * k
        qu = np.float64(src[j + 2 * k]) - c[b + _PP]
        qv = np.float64(src[j + 2 * k + 1]) - c[b + _PP + 1]
        s = (abs(qu) < np.inf) & (abs(qv) < np.inf)
        ru = (qu - pu) + a * (c[b + _M] - mbu)
        rv = (qv - pv) + a * (c[b + _M + 1] - mbv)
        term = (ru * ru + rv * rv) if s else 0.0
        rss = term if k == 0 else rss + term
    inv_a = 1.0 / a
    depth = c[_D] * inv_a
    t0 = views >= 2
    t1 = t0 & inside
    t2 = t1 & (a > 0.0) & (inv_a < np.inf) & (rss < np.inf)
    t3 = t2 & (depth >= c[_MIN_DEPTH])
    t4 = t3 & (depth <= c[_MAX_DEPTH])
    residual = np.sqrt(np.float32(rss * c[_HEADER + n + 1 + views]))
    residual = residual if residual == residual else np.float32(np.nan)
    valid = t4 & (residual <= np.float32(c[_MAX_RESIDUAL]))
    for axis in range(3):
        centre = ((c[_CENTROID + axis] + mbu * c[_I + axis]) + mbv * c[_J + axis]) \
            + zb * c[_AXIS + axis]
        point = centre + ((c[_I + axis] * pu + c[_J + axis] * pv) + c[_DZ + axis]) * inv_a
        out[o + axis] = point if valid else np.nan
    out[o + 3] = views
    out[o + 4] = residual
    return (np.uint8(t0) + np.uint8(t1) + np.uint8(t2) + np.uint8(t3) + np.uint8(t4)
            + np.uint8(valid))


def _full_block(src, m, out, status, c):
    """Run :func:`_full_track` over ``m`` tracks; ``status[i]`` receives track i's."""
    n = (len(c) - _HEADER - 2) // (_PER_CAMERA + 2)      # constant: the tuple type
    # Literal strides (2n in, 5 out): the loop vectorises.
    for i in range(m):
        status[i] = _full_track(src, 2 * n * i, out, 5 * i, c)


def _records_loop(src, count, out, status, outside, c):
    """
    Write ``count`` records from the flat input ``src`` into the flat ``out``.

    Track ``i`` is ``src[2n * i : 2n * i + 2n]``, its record
    ``out[5 * i : 5 * i + 5]``; ``status`` receives ``count`` statuses,
    ``outside`` is empty or holds ``count`` caller flags. Returns the six
    invalid counts. Blocks: the all-cameras pass; the masked sums for the
    tracks it could not take (some camera missed them) and for the flagged
    ones; then the statuses counted.
    """
    n = (len(c) - _HEADER - 2) // (_PER_CAMERA + 2)      # constant: the tuple type
    block = max(1, min(count, _BLOCK_TRACKS))
    flagged = outside.shape[0] != 0
    histogram = np.zeros(8, dtype=np.int64)
    for start in range(0, count, block):
        stop = min(start + block, count)
        m = stop - start
        tests = status[start:stop]
        # Slices starting at 0: the loops index from 0.
        _full_block(src[2 * n * start:2 * n * stop], m, out[5 * start:5 * stop], tests, c)
        if flagged:
            for i in range(m):
                if outside[start + i]:
                    tests[i] = _UNSEEN
        # A vectorised scan first: the scalar loop runs only when it has work.
        worst = np.uint8(0)
        for i in range(m):
            worst = max(worst, tests[i])
        for i in range(m if worst == _UNSEEN else 0):
            if tests[i] == _UNSEEN:
                tests[i] = _masked_track(src, 2 * n * (start + i), out, 5 * (start + i), c,
                                         flagged and outside[start + i])
        # Seven 9-bit counters in one int64, one vector reduction: 511 tracks a time.
        for first in range(0, m, 511):
            part = tests[first:min(first + 511, m)]
            packed = 0
            for i in range(part.shape[0]):
                packed += np.int64(1) << (9 * np.int64(part[i]))
            for t in range(VALID + 1):
                histogram[t] += (packed >> (9 * t)) & 511
    return (histogram[0], histogram[1], histogram[2], histogram[3], histogram[4],
            histogram[5])


if numba is not None:
    _full_track = jit(_full_track, inline='always')
    _masked_track = jit(_masked_track)
    _full_block = jit(_full_block)
    _records_compiled = jit(_records_loop)
else:
    _records_compiled = None


def _check(kernel, tracks, out, status_out, outside):
    if not isinstance(kernel, TrackKernel):
        raise ValueError(f'kernel must be a TrackKernel, got {type(kernel).__name__}')
    n = kernel.rig.camera_count
    tracks = np.asarray(tracks)
    if tracks.ndim != 3 or tracks.shape[1:] != (n, 2):
        raise ValueError(f'tracks must have shape (N, {n}, 2) for the {n} cameras of the '
                         f'rig, got {tracks.shape}')
    if tracks.dtype not in (np.float32, np.float64):
        tracks = tracks.astype(np.float64)
    count = tracks.shape[0]
    if not (isinstance(out, np.ndarray) and out.dtype == np.float32 and out.ndim == 2
            and out.shape[0] == count and out.shape[1] >= len(TRACK_RECORD_FIELDS)
            and out.flags.c_contiguous and out.flags.writeable):
        raise ValueError(f'out must be a writeable C-contiguous float32 array of shape '
                         f'({count}, >= 5), got {describe(out)}')
    for name, array, dtype in (('status_out', status_out, np.uint8),
                               ('outside', outside, np.bool_)):
        if array is not None and not (
                isinstance(array, np.ndarray) and array.dtype == dtype
                and array.shape == (count,) and array.flags.c_contiguous):
            raise ValueError(f'{name} must be a contiguous {np.dtype(dtype)} array of shape '
                             f'({count},), got {describe(array)}')
    if status_out is not None and not status_out.flags.writeable:
        raise ValueError('status_out must be writeable')
    return tracks


_NO_FLAGS = np.zeros(0, dtype=np.bool_)
_SCRATCH = ThreadScratch()


def triangulate_track_records(kernel: TrackKernel, tracks: np.ndarray, out: np.ndarray, *,
                              status_out: Optional[np.ndarray] = None,
                              outside: Optional[np.ndarray] = None,
                              backend: Optional[str] = None) -> TrackCounts:
    """
    Triangulate tracks into float32 records and count the invalid ones.

    Parameters
    ----------
    kernel : TrackKernel
        Rig, principal points and limits, folded.
    tracks : ndarray, shape (N, n, 2)
        Pixels of track t in camera k at ``[t, k]`` (u, v), float32 or
        float64, NaN (or inf) where the camera did not see the track. The
        numba loop reads packed tracks: other layouts are copied once.
    out : ndarray, shape (N, m), float32, C-contiguous, m >= 5
        Its first five columns receive ``(x, y, z, views, residual_px)``;
        ``x, y, z`` NaN where the track is invalid. Other columns are left
        alone (the numba loop writes five-wide records; wider rows go
        through a buffer).
    status_out : ndarray, shape (N,), uint8, optional
        Receives each track's status: the index in :data:`INVALID_REASONS`
        of the first test it failed, ``len(INVALID_REASONS)`` when valid.
    outside : ndarray, shape (N,), bool, optional
        Tracks already known to have a keypoint outside its image (checked
        by the caller, e.g. on raw pixels before rectification); they fail
        the ``outside_image`` test.
    backend : {'numba', 'numpy'}, optional
        Which implementation (default :func:`default_backend`); both write
        the same bytes.

    Returns
    -------
    TrackCounts
        Invalid tracks by reason, and the valid ones.

    Raises
    ------
    ValueError
        On a wrong shape, dtype or layout of an argument, or an unknown or
        unavailable backend.

    """
    tracks = _check(kernel, tracks, out, status_out, outside)
    backend = backend_or_default(backend)
    count = tracks.shape[0]
    if count == 0:
        return TrackCounts(0, 0, 0, 0, 0, 0, 0)
    if backend == 'numpy':
        counts = _records_numpy(tracks, out, status_out, outside, kernel.constants)
        # mypy miscounts a starred sequence before a positional argument
        return TrackCounts(*counts, count - sum(counts))  # type: ignore[call-arg]
    require_numba()
    # The loop reads packed tracks and writes packed records (literal strides).
    src = read_only(np.ascontiguousarray(tracks).reshape(-1))
    records = out if out.shape[1] == len(TRACK_RECORD_FIELDS) else _buffer(
        'records', (count, len(TRACK_RECORD_FIELDS)), np.float32)
    status = status_out if status_out is not None else _buffer('status', (count,), np.uint8)
    counts = _records_compiled(src, count, records.reshape(-1), status,
                               _NO_FLAGS if outside is None else outside, kernel.constants)
    if records is not out:
        out[:, :len(TRACK_RECORD_FIELDS)] = records
    counts = tuple(int(c) for c in counts)
    # mypy miscounts a starred sequence before a positional argument
    return TrackCounts(*counts, count - sum(counts))  # type: ignore[call-arg]


def _buffer(name, shape, dtype):
    """Return this thread's scratch array ``name`` of ``shape`` (grown, never shrunk)."""
    return _SCRATCH.array(name, shape, dtype, minimum=_BLOCK_TRACKS)


def warm_up(camera_counts: Iterable[int] = (3,),
            dtypes: Iterable[Any] = (np.float64,)) -> Dict[str, Any]:
    """
    Compile, or load from numba's cache, the kernels for rigs of these sizes.

    Parameters
    ----------
    camera_counts : iterable of int
        Numbers of cameras (each >= 2) to prepare.
    dtypes : iterable of numpy dtypes, optional
        Input dtypes to prepare (float32, float64); default float64, what
        :func:`stereo_normal_ros.ros.tracks.read_tracks` returns.

    Returns
    -------
    dict
        The report of :func:`~stereo_normal_ros.core.kernels.runtime.warm_up_kernels`
        (``backend``, ``seconds``, whether anything was compiled).

    """
    return warm_up_kernels(lambda: _warm_up_calls(camera_counts, dtypes), (_records_compiled,))


def _warm_up_calls(camera_counts: Iterable[int], dtypes: Iterable[Any]) -> None:
    """Call the numba kernel for each rig size and input dtype, with and without ``outside``."""
    for n in camera_counts:
        centres = [[0.1 * k, 0.01 * k * k, 0.0] for k in range(int(n))]
        rig = NormalRig.from_geometry(centres, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 500.0)
        kernel = TrackKernel.from_rig(rig)
        out = np.empty((2, 5), dtype=np.float32)
        for dtype in dtypes:
            tracks = np.zeros((2, int(n), 2), dtype=dtype)
            triangulate_track_records(kernel, tracks, out, backend='numba')
            triangulate_track_records(kernel, tracks, out, outside=np.zeros(2, dtype=bool),
                                      backend='numba')
