# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The bench-node and soak-node commands, at tiny sizes (subprocess SUTs, localhost DDS)."""

import json
import subprocess
import sys

import pytest

from stereo_normal_ros.tools import bench_client
from stereo_normal_ros.tools import bench_node
from stereo_normal_ros.tools import bench_report
from stereo_normal_ros.tools import cli
from stereo_normal_ros.tools import ros_env

BENCH_KEYS = {'pairs', 'relay_msgs_per_s', 'node_msgs_per_s', 'relay_p50_ms', 'relay_p99_ms',
              'node_p50_ms', 'node_p99_ms'}


@pytest.fixture
def commands(monkeypatch):
    # The command module is registered here, whatever COMMAND_MODULES lists.
    monkeypatch.setattr(cli, 'COMMAND_MODULES', ('stereo_normal_ros.tools.bench_node',))


def test_bench_node_json_has_both_systems_and_every_message_came_back(commands, capsys):
    assert cli.main(['bench-node', '--pairs', '100', '2000', '--messages', '20',
                     '--repeat', '2', '--window', '3', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [row['pairs'] for row in rows] == [100, 2000]
    for row in rows:
        assert BENCH_KEYS <= set(row)
        for key in BENCH_KEYS - {'pairs'}:
            assert row[key] > 0, key
        assert row['relay_p50_ms'] <= row['relay_p99_ms']
        assert row['node_p50_ms'] <= row['node_p99_ms']
        assert row['relay_received'] == row['node_received'] == 20
        assert row['relay_lost'] == row['node_lost'] == 0
        assert (row['messages'], row['repeat'], row['window']) == (20, 2, 3)
        assert row['output_bytes'] == 20 * row['pairs']
        assert row['throughput_ratio'] == pytest.approx(
            row['node_msgs_per_s'] / row['relay_msgs_per_s'])
        assert row['meets_throughput_target'] == (
            row['throughput_ratio'] >= bench_report.THROUGHPUT_TARGET)
    table = bench_node.format_table(rows)
    assert len(table.splitlines()) == 2 + len(rows) and 'lost: relay 0, node 0' in table


def test_soak_smoke_loses_nothing_and_reports_the_node_rss():
    result = bench_node.soak(messages=200, pairs=1000, rate_hz=200.0, depth=50, warmup=40,
                             sample_every=20)
    assert result['received'] == 200
    assert (result['lost'], result['duplicates'], result['reordered']) == (0, 0, 0)
    assert result['lost_indices'] == []
    # The node itself counted every message in and out (the warm-up one excluded).
    assert result['node_counts'] == {'messages_received': 200, 'messages_published': 200}
    # The rate is a figure of the run, not a verdict on this machine's speed.
    assert result['elapsed_s'] > 0.0
    assert result['msgs_per_s'] == pytest.approx(result['received'] / result['elapsed_s'])
    for key in ('rss_start_kib', 'rss_after_warmup_kib', 'rss_middle_kib', 'rss_end_kib'):
        assert 10_000 < result[key] < 10_000_000, key  # a Python node: tens of MiB
    assert [count for count, _ in result['rss_samples']] == \
        [0] + list(range(20, 201, 20)) + [200]
    assert isinstance(result['rss_flat'], bool)
    assert result['failures'] == bench_node.soak_failures(result)
    assert 'node RSS: start' in bench_node.format_soak(result)


def test_soak_command_prints_json(commands, capsys):
    assert cli.main(['soak-node', '--messages', '30', '--pairs', '100', '--rate', '0',
                     '--sut', 'relay', '--json']) == 0
    out, err = capsys.readouterr()
    result = json.loads(out)
    # The domain is said first (on stderr, stdout being JSON), and it is not the caller's;
    # then the machine, whose facts the JSON carries.
    claim = ros_env.claimed_domain()
    first = err.splitlines()[0]
    assert first.startswith(f'soak-node: {ros_env.domain_note()}; ')
    facts = result['machine_facts']
    assert set(facts) == {'cpu_model', 'cores', 'load_average', 'date'}
    assert first[len(f'soak-node: {ros_env.domain_note()}; '):].startswith(
        f'{facts["cpu_model"]}, {facts["cores"]} core')
    assert str(claim.domain_id) != claim.caller_domain
    assert result['sut'] == 'relay' and result['received'] == 30 and result['lost'] == 0
    assert result['node_counts'] == {}


def test_profile_splits_the_node_time_into_stages(commands, capsys):
    assert cli.main(['bench-node', '--profile', '--pairs', '500', '--messages', '20',
                     '--json']) == 0
    rows = {row['sut']: row for row in json.loads(capsys.readouterr().out)}
    assert set(rows) == {'relay', 'node'}
    node, relay = rows['node'], rows['relay']
    assert node['messages'] >= 20 and relay['messages'] >= 20
    for stage in ('take', 'read', 'triangulate', 'build', 'publish'):
        assert node[f'{stage}_ms'] > 0.0, stage
    # The relay neither reads nor triangulates; both take and publish.
    assert relay['triangulate_ms'] == relay['read_ms'] == 0.0
    assert relay['take_ms'] > 0.0 and relay['publish_ms'] > 0.0


def test_order_report_counts_lost_duplicated_and_reordered_stamps():
    assert bench_client.order_report([1, 2, 3, 4], [1, 2, 3, 4]) == (0, 0, 0)
    assert bench_client.order_report([1, 2, 3, 4], [1, 3, 3, 2]) == (1, 1, 2)
    assert bench_client.lost_indices([5, 6, 7, 8], [5, 8]) == [1, 2]


def test_bad_arguments_are_error_lines_not_tracebacks(commands):
    result = subprocess.run(
        [sys.executable, '-c', 'import sys; from stereo_normal_ros.tools import cli; '
         "cli.COMMAND_MODULES = ('stereo_normal_ros.tools.bench_node',); "
         "sys.exit(cli.main(['bench-node', '--window', '50', '--pairs', '10']))"],
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().startswith('error: --window must be in [1, depth 10]')
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(['bench-node', '--pairs', '0'])


def _soak_result(**changes):
    result = {'sut': 'node', 'messages': 100, 'pairs': 10, 'rate_hz': 200.0, 'depth': 10,
              'warmup': 20, 'elapsed_s': 1.0, 'msgs_per_s': 100.0, 'received': 100,
              'lost': 0, 'duplicates': 0, 'reordered': 0, 'lost_indices': [],
              'node_counts': {'messages_received': 100, 'messages_published': 100},
              'rss_start_kib': 90_000, 'rss_after_warmup_kib': 91_000,
              'rss_middle_kib': 91_000, 'rss_end_kib': 91_004, 'rss_peak_kib': 91_004,
              'rss_growth_after_warmup_kib': 4, 'rss_growth_second_half_kib': 4,
              'rss_slope_kib_per_1000_msgs': 0.1,
              'rss_slope_second_half_kib_per_1000_msgs': 0.1, 'rss_flat': True,
              'rss_samples': [(0, 90_000), (100, 91_004)]}
    result.update(changes)
    return result


@pytest.mark.parametrize('changes, code, said', [
    ({}, 0, None),
    ({'rss_flat': False, 'rss_growth_second_half_kib': 5000}, 1,
     'soak-node FAILED: node memory NOT flat: +5000 KiB over the second half'),
    ({'lost': 3, 'received': 97, 'lost_indices': [4, 5, 6]}, 1,
     'soak-node FAILED: messages 3 lost of 100'),
    ({'reordered': 2}, 1, 'messages 2 out of order of 100'),
    ({'node_counts': {'messages_received': 100, 'messages_published': 98}}, 1,
     'the node counted messages_published = 98 of 100'),
    ({'node_counts': {'messages_received': -2, 'messages_published': -2}}, 0, None),
])
def test_soak_exit_code_carries_the_verdict(commands, monkeypatch, capsys, changes, code,
                                            said):
    monkeypatch.setattr(bench_node, 'soak', lambda **options: _soak_result(**changes))
    assert cli.main(['soak-node', '--messages', '100']) == code
    out, err = capsys.readouterr()
    assert out.splitlines()[0].startswith('soak-node: ROS_DOMAIN_ID ')
    assert 'node RSS: start' in out
    if said is None:
        assert 'FAILED' not in err
    else:
        assert said in err
    assert cli.main(['soak-node', '--messages', '100', '--json']) == code
    out, err = capsys.readouterr()
    assert json.loads(out)['rss_flat'] == _soak_result(**changes)['rss_flat']
    assert err.splitlines()[0].startswith('soak-node: ROS_DOMAIN_ID ')


def test_bench_node_startup_answers_a_cold_start_within_two_seconds_and_loses_nothing(
        commands, capsys):
    # Cold: an empty numba cache, the kernels compile in the background for
    # seconds meanwhile; warm: the cache the cold run filled.
    assert cli.main(['bench-node', '--startup', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [row['run'] for row in rows] == ['cold', 'warm']
    for row in rows:
        assert row['first_answer_s'] is not None and row['first_answer_s'] < 2.0, row
        assert row['sent'] > 0 and row['lost'] == 0, row
    cold, warm = rows
    assert cold['compiled'] and not warm['compiled']
    assert cold['numba_after_s'] > warm['numba_after_s']
