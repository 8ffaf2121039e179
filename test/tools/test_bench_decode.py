# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""bench-matcher's decoding part: the node's path next to OpenCV alone, interleaved."""

import json

import numpy as np
import pytest
from stereo_normal_ros.tools import bench_decode, cli
from stereo_normal_ros.tools.machine import cpu_model


@pytest.fixture
def commands(monkeypatch):
    monkeypatch.setattr(cli, 'COMMAND_MODULES', ('stereo_normal_ros.tools.bench_matcher',))


def test_the_overhead_is_the_median_of_the_per_round_ratios():
    rng = np.random.default_rng(1)
    peer = rng.uniform(1e-3, 3e-3, 201)          # the load changes from round to round
    node = 1.05 * peer
    node[::10] *= 3.0                            # a preempted call in some rounds
    result = bench_decode.overhead(node, peer)
    assert result['overhead_percent'] == pytest.approx(5.0)
    low, high = result['overhead_iqr_percent']
    assert low == pytest.approx(5.0) and high == pytest.approx(5.0)
    low, high = result['overhead_ci95_percent']
    assert low == pytest.approx(5.0) and high == pytest.approx(5.0)
    # Spread where the ratios spread.
    result = bench_decode.overhead(peer * rng.uniform(0.9, 1.3, peer.size), peer)
    low, high = result['overhead_ci95_percent']
    iqr_low, iqr_high = result['overhead_iqr_percent']
    assert -10.0 < iqr_low < low <= result['overhead_percent'] <= high < iqr_high < 30.0


def test_the_node_and_its_peer_give_the_same_image_in_every_row():
    rows = bench_decode.decode_costs(('real',), repeat=1)
    assert [row['operation'] for row in rows] == list(bench_decode.OPERATIONS)
    for row in rows:
        assert row['size'] == '741x500' and row['rounds'] == bench_decode.ROUNDS_PER_REPEAT
        assert row['same_output'], row['operation']
        assert row['node_ms'] > 0.0 and row['opencv_ms'] > 0.0
        low, high = row['overhead_iqr_percent']
        assert low <= high
        low, high = row['overhead_ci95_percent']
        assert low <= row['overhead_percent'] <= high
        assert row['target_percent'] == bench_decode.TARGET_PERCENT == 10.0
        assert row['meets_target'] == (row['overhead_percent'] < 10.0)
        assert row['load_1min'] >= 0.0 and row['peer'].startswith('cv2.')
    peers = {row['operation']: row['peer'] for row in rows}
    assert 'IMREAD_GRAYSCALE' in peers['jpeg decode'] and 'INTER_LINEAR' in peers['rectify']


def test_only_decode_runs_the_decoding_part_alone(commands, capsys):
    with pytest.raises(SystemExit):
        cli.main(['bench-matcher', '--help'])
    assert '--only {decode}' in capsys.readouterr().out
    assert cli.main(['bench-matcher', '--only', 'decode', '--sizes', 'real', '--repeat', '1',
                     '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {'decode', 'load_average', 'load_average_at_start', 'machine_facts'}
    assert result['machine_facts']['cpu_model'] == cpu_model()
    assert [row['operation'] for row in result['decode']] == list(bench_decode.OPERATIONS)
    assert all(row['same_output'] for row in result['decode'])
    assert cli.main(['bench-matcher', '--only', 'decode', '--sizes', 'real', '--repeat', '1']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith('bench-matcher --only decode: ') and cpu_model() in lines[0]
    assert 'target < 10 %' in lines[1]
    rows = lines[3:3 + len(bench_decode.OPERATIONS)]
    for line, operation in zip(rows, bench_decode.OPERATIONS):
        assert line.split()[0] == '741x500' and operation in line
        assert line.split()[-1] in ('meets', 'MISSES')
