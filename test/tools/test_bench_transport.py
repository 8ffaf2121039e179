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
