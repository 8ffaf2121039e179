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
