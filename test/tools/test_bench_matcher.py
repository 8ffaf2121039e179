# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The bench-matcher command at a tiny size (subprocess nodes, localhost DDS)."""

import json

import pytest
from stereo_normal_ros.tools import bench_matcher, cli


@pytest.fixture
def commands(monkeypatch):
    monkeypatch.setattr(cli, 'COMMAND_MODULES', ('stereo_normal_ros.tools.bench_matcher',))


def test_bench_matcher_reports_frame_rates_and_latencies(commands, capsys):
    assert cli.main(['bench-matcher', '--sizes', 'real', '--repeat', '2', '--frames', '3',
                     '--json']) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result['machine_facts']) == {'cpu_model', 'cores', 'load_average', 'date'}
    variants = [row['variant'] for row in result['frame_rate']]
    assert variants == ['row search (default)', 'orb, 1 level', 'orb, 8 levels',
                        'row search, no subpixel']
    for row in result['frame_rate']:
        assert row['size'] == '741x500' and row['features'] == 2000
        assert list(row['stages_ms']) == list(bench_matcher.STAGES)
        assert all(value >= 0.0 for value in row['stages_ms'].values())
        assert row['stages_ms']['grey_conversion'] > 0.0 and row['stages_ms']['distances'] > 0.0
        assert row['matches'] > 300 and 0 < row['best_ms'] <= row['median_ms']
        assert row['frames_per_s'] == pytest.approx(1e3 / row['median_ms'])
        assert row['judged'] > 300 and 70.0 < row['correct_percent'] <= 100.0
    peers = {row['peer']: row for row in result['peers']}
    assert sorted(peers) == ['StereoBM', 'StereoSGBM']
    for row in peers.values():
        assert row['size'] == '741x500' and row['disparities'] == 64 and row['frames'] == 2
        assert row['points'] > 200_000 and 0 < row['best_ms'] <= row['median_ms']
        assert 85.0 < row['correct_percent'] < 100.0
        assert 0.0 < row['median_depth_error_percent'] < 1.0
    assert peers['StereoBM']['points'] == 282_594        # stereo_image_proc's defaults
    assert [row['peer'] for row in result['ratios']] == ['StereoBM', 'StereoSGBM']
    for row in result['ratios']:
        assert row['peer_over_matcher'] > 0.0
    assert [row['target_ratio'] for row in result['ratios']] == [2.5, None]
    [row] = result['latency']
    assert row['frames'] == 3 and row['pairs'] > 300 and row['encoding'] == 'rgb8'
    assert 0 < row['to_pairs_p50_ms'] <= row['p50_ms'] <= row['p99_ms'] <= row['max_ms']


def test_bench_matcher_refuses_a_missing_profile(commands, capsys, tmp_path):
    assert cli.main(['bench-matcher', '--no-latency', '--fastdds-profile',
                     str(tmp_path / 'none.xml')]) == 2
    assert 'no Fast DDS profile at' in capsys.readouterr().err
