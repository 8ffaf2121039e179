# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The bench-core command: its floor, its roofline and the machine it names."""

import datetime
import json
import re
import subprocess
import sys

import pytest

from stereo_normal_ros.tools import bench_core, bench_roofline, cli
from stereo_normal_ros.tools.machine import cpu_model, machine_facts, machine_line

_COPY_KEYS = [row.key for row in bench_core.ROWS if row.copy]
_MACHINE_LINE = re.compile(
    r'^(?P<model>.+), (?P<cores>\d+) cores?, load average (?P<load>[\d.]+ [\d.]+ [\d.]+), '
    r'(?P<date>\S+)$')
_ROOFLINE_LINE = re.compile(
    r'^  roofline: kernel cold 1 thread (?P<cold_1>[\d.]+) M, 2 threads (?P<cold_2>[\d.]+) M; '
    r'warm \((?P<mib>[\d.]+) MiB, cache-resident\) 1 thread (?P<warm_1>[\d.]+) M '
    r'\(per CPU-second (?P<warm_1_cpu>[\d.]+) M\), 2 threads (?P<warm_2>[\d.]+) M; '
    r'floor (?P<floor>[\d.]+) M -> '
    r'(?P<bound>memory|arithmetic)-bound \(.+\)$')


@pytest.fixture(scope='module')
def small_run():
    """One small run of bench-core (1 MiB flushed before every call): figures, report."""
    figures = bench_core.run(1500, repeat=2, flush_bytes=2 ** 20, opencv_points=300)
    return figures, bench_core.format_report(figures)


def _line(text, start):
    lines = [line for line in text.splitlines() if line.startswith(start)]
    assert len(lines) == 1, (start, text)
    return lines[0]


def test_the_floor_is_the_fastest_copy_row_and_the_share_is_taken_against_it(small_run):
    figures, text = small_run
    assert set(_COPY_KEYS) == {'floor_numpy', 'floor_one_thread', 'floor_two_threads',
                               'floor_records_one_thread', 'floor_records_two_threads'}
    copies = {key: figures[f'{key}_points_per_s'] for key in _COPY_KEYS}
    assert figures['memory_floor_points_per_s'] == max(copies.values())
    assert copies[figures['memory_floor']] == max(copies.values())
    for key in ('signed', 'signed_numpy', 'solution18'):
        assert figures[f'{key}_fraction_of_floor'] == pytest.approx(
            figures[f'{key}_points_per_s'] / max(copies.values()))
    # Every per-thread row stays in the table; the floor's is marked and named.
    for row in bench_core.ROWS:
        assert row.label in text, row.label
    floor_row = _line(text, f'  {figures["memory_floor_label"]}')
    assert floor_row.endswith('<- floor') and text.count('<- floor') == 1
    last = _line(text, '  floor = the fastest copy')
    assert f'({figures["memory_floor"]})' in last
    share = float(re.search(r"signed \(the node's\): ([\d.]+) % of it", last).group(1))
    assert share == pytest.approx(100 * figures['signed_fraction_of_floor'], abs=0.051)


def test_honest_floor_takes_the_maximum_whichever_row_it_is():
    rates = {'floor_numpy': 359.3e6, 'floor_one_thread': 200e6, 'floor_two_threads': 288e6,
             'floor_records_one_thread': 150e6, 'floor_records_two_threads': 250e6,
             'signed': 999e6}
    assert bench_core.honest_floor(rates) == ('floor_numpy', 359.3e6)
    rates['floor_records_two_threads'] = 400e6
    assert bench_core.honest_floor(rates) == ('floor_records_two_threads', 400e6)
    with pytest.raises(ValueError, match='no copy row'):
        bench_core.honest_floor({'signed': 1.0})


def test_the_roofline_line_parses_and_says_what_bounds_the_kernel(small_run):
    figures, text = small_run
    match = _ROOFLINE_LINE.match(_line(text, '  roofline: '))
    assert match, text
    for group, key in (('cold_1', 'signed_numba_one_thread'),
                       ('cold_2', 'signed_numba_two_threads'),
                       ('warm_1', 'warm_one_thread'), ('warm_1_cpu', 'warm_one_thread_cpu'),
                       ('warm_2', 'warm_two_threads'),
                       ('floor', 'memory_floor')):
        assert float(match[group]) == pytest.approx(
            figures[f'{key}_points_per_s'] / 1e6, abs=0.051), group
    extra = figures['cold_cpu_ns_per_pair'] / figures['warm_cpu_ns_per_pair'] - 1.0
    expected = 'memory' if extra > bench_roofline.STALL_TOLERANCE else 'arithmetic'
    assert match['bound'] == figures['roofline_bound'] == expected
    assert figures['warm_cpu_ns_per_pair'] == pytest.approx(
        1e9 / figures['warm_one_thread_cpu_points_per_s'])
    assert f'cold {figures["cold_cpu_ns_per_pair"]:.2f} ns' in match[0]
    assert figures['warm_pairs'] == 1500
    assert figures['warm_bytes'] == 1500 * bench_roofline.BYTES_PER_PAIR


def test_the_variants_are_timed_and_their_costs_reported(small_run):
    figures, text = small_run
    for variant in bench_roofline.VARIANTS:
        assert figures[f'variant_{variant.key}_points_per_s'] > 0, variant.key
    costs = figures['operation_cost_ns']
    assert set(costs) == {variant.key for variant in bench_roofline.VARIANTS[1:]}
    assert list(costs.values()) == sorted(costs.values(), reverse=True)
    complete = figures['variant_complete_points_per_s']
    for key, ns in costs.items():
        assert ns == pytest.approx(
            1e9 / complete - 1e9 / figures[f'variant_{key}_points_per_s'])
    line = _line(text, '  cost per pair, 1 thread warm')
    for variant in bench_roofline.VARIANTS[1:]:
        assert variant.operation in line


def test_memory_bound_is_cpu_time_lost_to_cold_data():
    figures = {'warm_one_thread_points_per_s': 80e6, 'warm_two_threads_points_per_s': 150e6,
               'memory_floor_points_per_s': 359e6, 'cold_cpu_ns_per_pair': 6.5,
               'warm_cpu_ns_per_pair': 6.2}
    bound, reason = bench_roofline.verdict(figures)
    assert bound == 'arithmetic'
    assert reason == ('CPU time per pair cold 6.50 ns, warm 6.20 ns: cold data adds 5 %; '
                      'best warm rate 150.0 M < floor 359.0 M pairs/s')
    figures['cold_cpu_ns_per_pair'] = 16.0
    assert bench_roofline.verdict(figures)[0] == 'memory'
    assert bench_roofline.warm_pairs(10_000_000, 32 * 2 ** 20) == 233008
    assert bench_roofline.warm_pairs(1000, 32 * 2 ** 20) == 1000


def test_the_first_line_names_the_machine_and_the_json_carries_it(small_run):
    figures, text = small_run
    first = text.splitlines()[0]
    assert first.startswith('bench-core: ')
    match = _MACHINE_LINE.match(first[len('bench-core: '):])
    assert match, first
    facts = figures['machine_facts']
    assert match['model'] == facts['cpu_model'] == cpu_model()
    assert int(match['cores']) == facts['cores'] >= 1
    assert [float(v) for v in match['load'].split()] == pytest.approx(facts['load_average'])
    assert datetime.datetime.fromisoformat(match['date']) == \
        datetime.datetime.fromisoformat(facts['date'])
    assert json.loads(json.dumps(figures))['machine_facts'] == facts


def test_machine_facts_and_line():
    assert cpu_model('processor\t: 0\nmodel name\t: Some CPU @ 2.0GHz\nflags\t: fpu\n') == \
        'Some CPU @ 2.0GHz'
    assert cpu_model('processor\t: 0\nModel\t\t: Raspberry Pi 5\n') == 'Raspberry Pi 5'
    assert cpu_model('') != ''
    facts = {'cpu_model': 'X', 'cores': 1, 'load_average': [0.5, 1.25, 2.0],
             'date': '2026-01-02T03:04:05+00:00'}
    assert machine_line(facts) == 'X, 1 core, load average 0.50 1.25 2.00, ' \
                                  '2026-01-02T03:04:05+00:00'
    assert machine_line({**facts, 'cores': 2, 'load_average': None}) == \
        'X, 2 cores, load average n/a, 2026-01-02T03:04:05+00:00'
    assert set(machine_facts()) == {'cpu_model', 'cores', 'load_average', 'date'}
    assert _MACHINE_LINE.match(machine_line())


def test_bench_core_json_has_the_figures_and_all_methods_agree(capsys, monkeypatch):
    monkeypatch.setattr(cli, 'COMMAND_MODULES', ('stereo_normal_ros.tools.bench_core',))
    assert cli.main(['bench-core', '--points', '2000', '--repeat', '2', '--flush-mib', '1',
                     '--json']) == 0
    figures = json.loads(capsys.readouterr().out)
    for key in ('points', 'solution18_points_per_s', 'opencv_points_per_s',
                'memory_floor_points_per_s', 'signed_points_per_s',
                'signed_numba_one_thread_points_per_s', 'signed_numba_two_threads_points_per_s',
                'signed_numpy_points_per_s', 'floor_numpy_points_per_s',
                'floor_one_thread_points_per_s', 'floor_two_threads_points_per_s'):
        assert figures[key] > 0, key
    assert figures['points'] == 2000 and figures['cold_cache']
    assert figures['memory_floor_points_per_s'] == max(
        figures[f'{key}_points_per_s'] for key in _COPY_KEYS)
    assert figures['signed_fraction_of_floor'] == pytest.approx(
        figures['signed_points_per_s'] / figures['memory_floor_points_per_s'])
    assert figures['kernel']['backend'] == 'numba'
    # float32 inputs limit every method equally; on the correct matches all
    # agree with the truth (the 3 % wrong matches are rejected by the kernel).
    assert set(figures['max_error_m']) == {
        'signed', 'signed_numba_one_thread', 'signed_numba_two_threads',
        'signed_numba_prange', 'signed_numpy', 'solution18', 'opencv'}
    assert max(figures['max_error_m'].values()) < 1e-2


def test_bench_core_table_has_a_row_per_method_and_sizes(capsys, monkeypatch):
    monkeypatch.setattr(cli, 'COMMAND_MODULES', ('stereo_normal_ros.tools.bench_core',))
    assert cli.main(['bench-core', '--points', '500', '700', '--repeat', '1',
                     '--flush-mib', '0']) == 0
    text = capsys.readouterr().out
    assert text.count('bench-core: ') == 2 and 'warm cache' in text
    assert '500 float32 pairs' in text and '700 float32 pairs' in text
    for label in ('memory floor: numba copy loop, 2 threads', "the node's kernel (1 thread)",
                  'numpy reference', 'cv2.triangulatePoints'):
        assert label in text, label
    assert cli.main(['bench-core', '--points', '500', '700', '--repeat', '1',
                     '--flush-mib', '0', '--json']) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures['points'] == 500 and [run['points'] for run in figures['runs']] == [500, 700]


def test_bad_bench_argument_is_an_error_line_not_a_traceback():
    result = subprocess.run([sys.executable, '-m', 'stereo_normal_ros', 'bench-core',
                             '--points', '0'], capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip() == 'error: --points must be at least 1, got 0'
