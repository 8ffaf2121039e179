# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The exact-time synchroniser: sets by stamp, bounded queue, frames without partners."""

import pytest
from stereo_normal_ros.ros.synchronizer import ExactTimeSynchronizer


def test_a_set_comes_out_when_every_camera_has_the_stamp():
    sync = ExactTimeSynchronizer(['left', 'right', 'top'])
    assert sync.add('left', 5, 'L5') is None
    assert sync.add('right', 5, 'R5') is None
    assert sync.add('top', 5, 'T5') == {'left': 'L5', 'right': 'R5', 'top': 'T5'}
    assert sync.pending == 0 and sync.counts['sets_completed'] == 1 and sync.unmatched() == 0


def test_interleaved_stamps_pair_up_and_older_incomplete_sets_are_given_up():
    sync = ExactTimeSynchronizer(['left', 'right'])
    assert sync.add('left', 1, 'L1') is None
    assert sync.add('left', 2, 'L2') is None
    assert sync.add('right', 2, 'R2') == {'left': 'L2', 'right': 'R2'}
    # L1's partner can no longer come (right is past it): given up, counted.
    assert sync.counts['unmatched.left'] == 1 and sync.pending == 0
    # A frame again at a completed stamp is late.
    assert sync.add('right', 2, 'R2 again') is None
    assert sync.counts['late.right'] == 1 and sync.unmatched() == 2
    assert sync.add('right', 3, 'R3') is None and sync.add('left', 3, 'L3') is not None


def test_time_going_back_starts_afresh():
    sync = ExactTimeSynchronizer(['left', 'right'])
    for stamp in (100, 101):
        sync.add('left', stamp, 'L')
        assert sync.add('right', stamp, 'R') is not None
    sync.add('left', 102, 'L102')              # pending, never completed
    # The bag loops: the stamps start again from 1.
    assert sync.add('left', 1, 'L1') is None
    assert sync.counts['time_jumps'] == 1 and sync.counts['unmatched.left'] == 1
    assert sync.add('right', 1, 'R1') == {'left': 'L1', 'right': 'R1'}


def test_the_queue_is_bounded_and_stamps_are_kept_in_order():
    sync = ExactTimeSynchronizer(['left', 'right'], queue_size=2)
    sync.add('left', 10, 'a')
    sync.add('left', 20, 'b')
    sync.add('left', 30, 'c')       # three pending: the oldest (10) is given up
    assert sync.pending == 2 and sync.counts['unmatched.left'] == 1
    assert sync.add('right', 15, 'd') is None   # older than all kept: given up at once
    assert sync.counts['unmatched.right'] == 1 and sync.pending == 2
    assert sync.add('right', 20, 'e') == {'left': 'b', 'right': 'e'}
    assert sync.add('right', 30, 'f') == {'left': 'c', 'right': 'f'}
    assert sync.unmatched() == 2


def test_a_duplicate_replaces_and_is_counted_and_bad_use_is_refused():
    sync = ExactTimeSynchronizer(['left', 'right'])
    sync.add('left', (1, 0), 'x')
    sync.add('left', (1, 0), 'y')
    assert sync.add('right', (1, 0), 'z') == {'left': 'y', 'right': 'z'}
    assert sync.counts['duplicates'] == 1
    with pytest.raises(ValueError, match="unknown camera 'back'"):
        sync.add('back', 1, None)
    with pytest.raises(ValueError, match='two or more distinct cameras'):
        ExactTimeSynchronizer(['left'])
    with pytest.raises(ValueError, match='queue_size must be >= 1'):
        ExactTimeSynchronizer(['a', 'b'], queue_size=0)


def _approximate(offsets_ms, tolerance_ms=10, period_ms=33, frames=10, first='left'):
    from stereo_normal_ros.ros.synchronizer import ApproximateTimeSynchronizer
    sync = ApproximateTimeSynchronizer(['left', 'right'], 'left', tolerance_ms * 10 ** 6)
    sets = []
    for k in range(frames):
        t = k * period_ms * 10 ** 6
        order = [('left', t), ('right', t + offsets_ms * 10 ** 6)]
        for name, stamp in (order if first == 'left' else order[::-1]):
            sets += sync.add(name, stamp, (name, k))
    return sync, sets


def test_approximate_pairs_every_frame_within_the_tolerance_in_order_one_to_one():
    for offset, first in ((5, 'left'), (-5, 'right'), (9, 'left')):
        sync, sets = _approximate(offset, first=first)
        # The last frame may wait for the next one of the other camera (offset before).
        assert len(sets) >= 9, (offset, first)
        assert [s['left'][1] for s, _ in sets] == [s['right'][1] for s, _ in sets]
        assert [s['left'][1] for s, _ in sets] == list(range(len(sets)))
        assert all(d == abs(offset) * 10 ** 6 for _, d in sets)


def test_approximate_pairs_nothing_beyond_the_tolerance_and_counts_it():
    sync, sets = _approximate(15)
    assert sets == []
    assert sync.counts['unmatched.left'] >= 9 and sync.unmatched() >= 18


def test_approximate_with_a_camera_at_half_the_rate_pairs_each_of_its_frames_once():
    from stereo_normal_ros.ros.synchronizer import ApproximateTimeSynchronizer
    sync = ApproximateTimeSynchronizer(['left', 'right'], 'left', 5 * 10 ** 6)
    sets = []
    for k in range(20):
        sets += sync.add('left', k * 10 ** 7, k)
        if k % 2 == 0:
            sets += sync.add('right', k * 10 ** 7 + 2 * 10 ** 6, k)
    assert [s['left'] for s, _ in sets] == [s['right'] for s, _ in sets]
    assert [s['left'] for s, _ in sets] == list(range(0, 20, 2))[:len(sets)]
    assert len(sets) >= 9


def test_approximate_starts_afresh_when_time_goes_back():
    from stereo_normal_ros.ros.synchronizer import ApproximateTimeSynchronizer
    sync = ApproximateTimeSynchronizer(['left', 'right'], 'left', 5 * 10 ** 6)
    sync.add('left', 10 ** 9, 'a')
    assert sync.add('left', 10, 'b') == [] and sync.counts['time_jumps'] == 1
    [(frames, difference)] = sync.add('right', 12, 'c')
    assert frames == {'left': 'b', 'right': 'c'} and difference == 2


def test_approximate_restart_gives_up_what_waits_and_pairs_afresh():
    from stereo_normal_ros.ros.synchronizer import ApproximateTimeSynchronizer
    sync = ApproximateTimeSynchronizer(['left', 'right'], 'left', 5 * 10 ** 6)
    assert sync.add('left', 10 ** 9, 'waits') == []
    sync.restart()      # the clock went back (a looping bag)
    assert sync.pending == 0 and sync.counts['unmatched.left'] == 1
    sync.add('left', 10, 'a')
    [(frames, difference)] = sync.add('right', 12, 'b')
    assert frames == {'left': 'a', 'right': 'b'} and difference == 2
