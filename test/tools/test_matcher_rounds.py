# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The interleaved rounds of bench-matcher: SGBM's rounds and the shared disparity range."""

import pytest
from stereo_normal_ros.tools.matcher_rounds import (
    disparity_range_at, SGBM_ROUNDS, sgbm_rounds, SIZES)


@pytest.mark.parametrize('repeat', [1, 2, 9, 10, 11, 21, 30, 101])
def test_sgbm_runs_in_rounds_spread_over_the_run(repeat):
    rounds = sorted(sgbm_rounds(repeat))
    assert len(rounds) == min(repeat, SGBM_ROUNDS)
    assert rounds[0] == 1 and rounds[-1] == repeat           # the first and the last
    gaps = [b - a for a, b in zip(rounds, rounds[1:])]
    assert not gaps or max(gaps) - min(gaps) <= 1             # evenly spread


def test_every_method_searches_stereo_image_procs_range():
    # The truth reaches 59.9 px at 741 x 500, 103.5 px at 1280 x 720.
    assert disparity_range_at(SIZES['real']) == 64
    assert disparity_range_at(SIZES['720p']) == 112
