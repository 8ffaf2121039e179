# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The bench-matcher command at a tiny size (subprocess nodes, localhost DDS)."""

import json

import numpy as np
import pytest
from stereo_normal_ros.tools import bench_matcher, cli
from stereo_normal_ros.tools.bench_transport import SLOWEST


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
    # One disparity range for all: stereo_image_proc's, 64 px at this size.
    [rounds] = result['rounds']
    assert rounds['size'] == '741x500' and rounds['rounds'] == 2 and rounds['disparities'] == 64
    assert len(rounds['load_average']['before']) == len(rounds['load_average']['after']) == 3
    for row in result['frame_rate']:
        assert row['size'] == '741x500' and row['features'] == 2000
        assert row['disparities'] == 64 and row['frames'] == 2
        assert [r for r, _ in row['per_round_ms']] == [1, 2]
        assert row['median_ms'] == pytest.approx(np.median([ms for _, ms in row['per_round_ms']]))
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
        assert [r for r, _ in row['per_round_ms']] == [1, 2]
        assert 85.0 < row['correct_percent'] < 100.0
        assert 0.0 < row['median_depth_error_percent'] < 1.0
    assert peers['StereoBM']['points'] == 282_594        # stereo_image_proc's defaults
    assert [row['peer'] for row in result['ratios']] == ['StereoBM', 'StereoSGBM']
    ours = result['frame_rate'][0]
    for row in result['ratios']:
        assert row['rounds'] == 2
        assert row['peer_over_matcher'] == pytest.approx(
            peers[row['peer']]['median_ms'] / ours['median_ms'])
        low, high = row['per_round_ratio_range']
        assert 0.0 < low <= row['per_round_ratio'] <= high
        # The ratio of each round's own two times.
        matcher_ms = dict(ours['per_round_ms'])
        assert row['per_round_ratio'] == pytest.approx(np.median(
            [ms / matcher_ms[index] for index, ms in peers[row['peer']]['per_round_ms']]))
    assert [row['target_ratio'] for row in result['ratios']] == [2.5, None]
    # The pipelines, with the launch files' default transports, against their compute.
    # At the camera rate, then back to back.
    compute, busy = result['compute']
    assert compute['rate_hz'] == 30.0 and busy['rate_hz'] is None
    for row in compute, busy:
        # Each pipeline's frames interleaved with as many compute frames of each: 3 and 3.
        assert row['size'] == '741x500' and row['frames'] == 6 and row['pairs'] > 300
        assert 0 < row['p50_ms'] <= row['p99_ms'] <= row['max_ms']
    assert [row['pipeline'] for row in result['latency']] == [
        'two processes', 'one process', 'transport only', 'first image only']
    for row in result['latency']:
        assert row['size'] == '741x500' and row['encoding'] == 'rgb8' and row['rate_hz'] == 30.0
        assert row['profile'].endswith('fastdds_large_images.xml')
        assert 0 < row['p50_ms'] <= row['p99_ms'] <= row['max_ms']
        # Its slowest frames, slowest first, numbered in the order sent, and those it lost.
        slowest = row['slowest_frames']
        assert len(slowest) == min(SLOWEST, row['received'])
        assert slowest[0]['ms'] == pytest.approx(row['max_ms'])
        assert [frame['ms'] for frame in slowest] == sorted(
            (frame['ms'] for frame in slowest), reverse=True)
        assert len(row['lost_frames']) == row['frames'] - row['received']
        numbers = [frame['frame'] for frame in slowest] + row['lost_frames']
        assert sorted(set(numbers)) == sorted(numbers) and set(numbers) <= set(range(3))
        for frame in slowest:
            pipeline = row['pipeline'] in ('two processes', 'one process')
            assert (frame['to_pairs_ms'] > 0) if pipeline else frame['to_pairs_ms'] is None
    for row in result['latency'][:2]:
        # A matcher slower than the camera skips sets (never behind): at
        # least one frame comes through, none twice.
        assert row['frames'] == 3 and 1 <= row['received'] <= 3 and row['pairs'] > 300
        assert 0 < row['to_pairs_p50_ms']
    # The bare relay answers every frame (it does no work to fall behind with).
    floors = result['latency'][2:]
    for floor in floors:
        assert floor['frames'] == floor['received'] == 3 and floor['to_pairs_p50_ms'] is None
        assert floor['compute_p50_ms'] == compute['p50_ms']
        assert floor['back_to_back_compute_p50_ms'] == busy['p50_ms']
    for row, latency in zip(result['pipeline_ratios'], result['latency']):
        assert row['pipeline'] == latency['pipeline']
        assert row['p50_over_compute'] == pytest.approx(
            latency['p50_ms'] / latency['compute_p50_ms'])
        assert row['p50_minus_compute_ms'] == pytest.approx(
            latency['p50_ms'] - latency['compute_p50_ms'])
        assert row['p50_over_back_to_back_compute'] == pytest.approx(
            latency['p50_ms'] / latency['back_to_back_compute_p50_ms'])
        assert 0 < latency['compute_p50_ms'] <= compute['max_ms']
        assert 0 < latency['back_to_back_compute_p50_ms'] <= busy['max_ms']
        assert row['targets_met'] == {}       # judged at 1280x720 only
    # The least ratio a pipeline can have: the back-to-back compute plus the
    # first image's transport, over the compute at the camera rate.
    floors = [row['p50_floor_over_compute'] for row in result['pipeline_ratios']]
    assert floors[:3] == [None, None, None]
    first_image_ms = result['latency'][3]['p50_ms']
    assert floors[3] == pytest.approx((first_image_ms + busy['p50_ms']) / compute['p50_ms'])
    for row, latency in zip(result['pipeline_ratios'], result['latency']):
        assert row['p50_above_floor_ms'] == (pytest.approx(
            latency['p50_ms'] - latency['back_to_back_compute_p50_ms'] - first_image_ms)
            if latency['pipeline'] in ('two processes', 'one process') else None)


def test_bench_matcher_refuses_a_missing_profile(commands, capsys, tmp_path):
    assert cli.main(['bench-matcher', '--no-latency', '--fastdds-profile',
                     str(tmp_path / 'none.xml')]) == 2
    assert 'no Fast DDS profile at' in capsys.readouterr().err
