# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The node's compiled kernels: one pass per message, numba or a bit-identical numpy reference.

:mod:`~stereo_normal_ros.core.kernels.pairs` triangulates matched pairs by
the signed solution (18), :mod:`~stereo_normal_ros.core.kernels.tracks`
feature tracks of an n-camera rig; :mod:`~stereo_normal_ros.core.kernels.runtime`
holds what both share (numba or numpy, compilation, threads, warm-up). The
names both kernels define (``INVALID_REASONS``, ``warm_up``) are reached
through their module, ``pairs.warm_up()`` or ``tracks.warm_up()``.
"""

from stereo_normal_ros.core.kernels import pairs, tracks
from stereo_normal_ros.core.kernels.pairs import (
    pair_array, PARALLEL_MIN_PAIRS, RECORD_FIELDS, RecordCounts, SignedPairKernel,
    triangulate_records, triangulate_records_prange)
from stereo_normal_ros.core.kernels.runtime import (
    BACKENDS, default_backend, numba, NUMBA_UNAVAILABLE, run_in_two_threads)
from stereo_normal_ros.core.kernels.tracks import (
    TRACK_RECORD_FIELDS, TrackCounts, TrackKernel, triangulate_track_records)

__all__ = [
    'BACKENDS',
    'NUMBA_UNAVAILABLE',
    'PARALLEL_MIN_PAIRS',
    'RECORD_FIELDS',
    'RecordCounts',
    'SignedPairKernel',
    'TRACK_RECORD_FIELDS',
    'TrackCounts',
    'TrackKernel',
    'default_backend',
    'numba',
    'pair_array',
    'pairs',
    'run_in_two_threads',
    'tracks',
    'triangulate_records',
    'triangulate_records_prange',
    'triangulate_track_records',
]
