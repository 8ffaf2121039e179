# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Ctrl-C at random instants of both nodes' first seconds, with traffic: always clean."""

import pytest

from stereo_normal_ros.tools import sigint_probe
from stereo_normal_ros.tools.ros_env import configure_ros_environment


@pytest.mark.parametrize('node', ['triangulation', 'matcher'])
def test_every_signal_after_the_first_instruction_ends_the_node_cleanly(node):
    configure_ros_environment()
    results = sigint_probe.probe(node, 12, parallel=4, seed=11)
    assert {r['variant'] for r in results} == set(sigint_probe.VARIANTS)
    unclean = [r for r in results if r['problems'] and r['first_instruction_ran'] is not False]
    assert not unclean, '\n\n'.join(
        f'{r["variant"]} at {r["instant_s"]} s: {r["problems"]}\n{r["output"]}'
        for r in unclean)
    assert sigint_probe.summary(results)['unclean'] == 0


def test_a_probe_of_an_unknown_node_is_refused():
    with pytest.raises(ValueError, match='--node must be one of'):
        sigint_probe.probe('planner', 1)
