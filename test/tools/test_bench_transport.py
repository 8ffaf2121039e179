# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""When bench-matcher's bare relay answers a frame: both images in, or the first."""

from stereo_normal_ros.tools import bench_transport
from stereo_normal_ros.tools.bench_transport import AnswerGate


def test_the_transport_floor_answers_a_stamp_once_both_images_are_in_in_either_order():
    gate = AnswerGate(frozenset({'left', 'right'}))
    assert [gate.image_in((1, 0), 'left'), gate.image_in((1, 0), 'right')] == [False, True]
    assert [gate.image_in((1, 5), 'right'), gate.image_in((1, 5), 'left')] == [False, True]
    # A late copy of an answered stamp, or an older stamp's image, gets no second answer.
    assert not gate.image_in((1, 5), 'left')
    assert not gate.image_in((1, 0), 'right')


def test_the_first_image_floor_answers_at_the_left_image_and_never_at_the_right():
    gate = AnswerGate(frozenset({'left'}))
    assert gate.image_in((2, 0), 'left')
    assert not gate.image_in((2, 0), 'right')
    # A right image first does not answer; its left one does, then nothing more.
    assert [gate.image_in((3, 0), 'right'), gate.image_in((3, 0), 'left')] == [False, True]
    assert not gate.image_in((3, 0), 'left')


def test_the_relay_refuses_arguments_it_does_not_know(capsys):
    assert bench_transport.main(['--first']) == 2
    assert 'usage: python -m stereo_normal_ros.tools.bench_transport' in capsys.readouterr().err


def test_at_rate_yields_each_frame_no_earlier_than_its_due_time_waiting_in_spin_once():
    import time
    timeouts = []
    rate_hz = 100.0
    start = time.perf_counter()
    yielded = []
    for frame in bench_transport.at_rate(3, rate_hz, lambda timeout: (
            timeouts.append(timeout), time.sleep(timeout / 2))):
        yielded.append((frame, time.perf_counter() - start))
    assert [frame for frame, _ in yielded] == [0, 1, 2]
    # Frame k is due k + 1 periods after the call: never earlier (a busy machine is only later).
    for frame, at in yielded:
        assert at >= (frame + 1) / rate_hz
    # It waited in spin_once, never for longer than what was left of a period.
    assert timeouts and all(0 < timeout <= 1 / rate_hz for timeout in timeouts)


def test_slowest_frames_are_numbered_in_the_order_sent_and_the_lost_ones_listed():
    # Keys in no particular order; frame numbers follow the send times.
    sent = {'c': 10.0, 'a': 10.1, 'e': 10.2, 'b': 10.3, 'd': 10.4}
    points = {'c': 10.010, 'a': 10.150, 'b': 10.320, 'd': 10.411}
    pairs = {'c': 10.008, 'a': 10.140, 'd': 10.409}
    slowest, lost = bench_transport.slowest_frames(sent, points, pairs, count=3)
    assert [frame['frame'] for frame in slowest] == [1, 3, 4]       # 50, 20, 11 ms
    assert [round(frame['ms'], 6) for frame in slowest] == [50.0, 20.0, 11.0]
    assert [round(frame['sent_s'], 6) for frame in slowest] == [0.1, 0.3, 0.4]
    assert round(slowest[0]['to_pairs_ms'], 6) == 40.0
    assert slowest[1]['to_pairs_ms'] is None                        # its pairs never came
    assert lost == [2]                                              # 'e': no points
    assert bench_transport.slowest_frames({}, {}, {}) == ([], [])
    everything, _ = bench_transport.slowest_frames(sent, points, pairs, count=10)
    assert len(everything) == 4
