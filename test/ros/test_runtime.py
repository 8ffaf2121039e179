# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""run_node's process-wide settings: the GIL changes hands within its short interval."""

import sys

from stereo_normal_ros.ros import runtime


def test_run_node_shortens_the_gil_switch_interval(capsys):
    seen = []

    def make_node():
        seen.append(sys.getswitchinterval())
        raise ValueError('stop here')
    before = sys.getswitchinterval()
    try:
        assert runtime.run_node(make_node, 'probe', args=[]) == 1
    finally:
        sys.setswitchinterval(before)
    assert seen == [runtime.GIL_SWITCH_INTERVAL_S]
    assert runtime.GIL_SWITCH_INTERVAL_S < 0.005      # shorter than Python's default
    assert 'invalid configuration: stop here' in capsys.readouterr().err


def test_hand_over_the_gil_quickly_takes_an_interval():
    before = sys.getswitchinterval()
    try:
        runtime.hand_over_the_gil_quickly(0.002)
        assert sys.getswitchinterval() == 0.002
    finally:
        sys.setswitchinterval(before)
