# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The text reports of bench-node and soak-node, and cProfile stage accounting."""

from stereo_normal_ros.tools.bench_client import NS_PER_S, STAMP_PERIOD_NS
from stereo_normal_ros.tools.bench_soak import FLAT_TOLERANCE_KIB


#: The node's targets against the relay: throughput >= 95 % of the relay's, p99 <= 1.2 x.
THROUGHPUT_TARGET = 0.95
P99_TARGET = 1.2


def format_table(rows):
    """
    Return the bench-node rows as a text table.

    Parameters
    ----------
    rows : list of dict
        As returned by :func:`bench`.

    Returns
    -------
    str

    """
    lines = [f'{"pairs":>7} {"relay msg/s":>11} {"node msg/s":>10} {"ratio":>6} '
             f'{"relay p50/p99 ms":>17} {"node p50/p99 ms":>16} {"p99 x":>6} '
             f'{"relay cpu ms/msg":>16} {"node cpu ms/msg":>15}']
    for row in rows:
        lines.append(
            f'{row["pairs"]:>7} {row["relay_msgs_per_s"]:>11.1f} {row["node_msgs_per_s"]:>10.1f} '
            f'{row["throughput_ratio"]:>6.2f} '
            f'{row["relay_p50_ms"]:>8.2f}/{row["relay_p99_ms"]:<8.2f} '
            f'{row["node_p50_ms"]:>7.2f}/{row["node_p99_ms"]:<8.2f} '
            f'{row["p99_ratio"]:>6.2f} {row["relay_cpu_ms_per_msg"]:>16.3f} '
            f'{row["node_cpu_ms_per_msg"]:>15.3f}')
    if rows:
        row = rows[0]
        lines.append(
            f'medians of {row["repeat"]} rounds of {row["messages"]} messages per phase; '
            f'throughput with {row["window"]} in flight, latency one at a time; depth '
            f'{row["depth"]}; targets: ratio >= {THROUGHPUT_TARGET:.2f}, p99 x <= '
            f'{P99_TARGET:.2f}; lost: relay {sum(r["relay_lost"] for r in rows)}, node '
            f'{sum(r["node_lost"] for r in rows)}')
    return '\n'.join(lines)


def format_soak(result):
    """
    Return a soak result as text.

    Parameters
    ----------
    result : dict
        As returned by :func:`soak`.

    Returns
    -------
    str

    """
    r = result
    rate = 'as fast as the node answers' if not r['rate_hz'] else f'{r["rate_hz"]:g} Hz'
    return '\n'.join([
        f'soak of the {r["sut"]}: {r["messages"]} messages of {r["pairs"]} pairs, {rate}, '
        f'depth {r["depth"]}: '
        f'{r["elapsed_s"]:.1f} s, {r["msgs_per_s"]:.1f} msg/s '
        f'({r["msgs_per_s"] * STAMP_PERIOD_NS / NS_PER_S:.1f} x real time at 10 Hz)',
        f'messages: {r["received"]} received, {r["lost"]} lost, {r["duplicates"]} duplicated, '
        f'{r["reordered"]} out of order' + (
            f' (positions lost: {r["lost_indices"]}'
            f'{" ..." if r["lost"] > len(r["lost_indices"]) else ""})' if r['lost'] else '') + (
            f'; the node counted {r["node_counts"]["messages_received"]} in, '
            f'{r["node_counts"]["messages_published"]} out' if r['node_counts'] else ''),
        f'{r["sut"]} RSS: start {r["rss_start_kib"] / 1024:.1f} MiB, after {r["warmup"]} '
        f'messages {r["rss_after_warmup_kib"] / 1024:.1f} MiB, half-way '
        f'{r["rss_middle_kib"] / 1024:.1f} MiB, end {r["rss_end_kib"] / 1024:.1f} MiB, peak '
        f'{r["rss_peak_kib"] / 1024:.1f} MiB',
        f'after the warm-up {r["rss_growth_after_warmup_kib"]:+.0f} KiB (slope '
        f'{r["rss_slope_kib_per_1000_msgs"]:+.1f} KiB per 1000 messages), second half '
        f'{r["rss_growth_second_half_kib"]:+.0f} KiB (slope '
        f'{r["rss_slope_second_half_kib_per_1000_msgs"]:+.1f} KiB per 1000 messages): '
        f'{"flat" if r["rss_flat"] else "NOT flat"} (tolerance {FLAT_TOLERANCE_KIB} KiB over '
        f'the second half)',
    ])


# Stages of a message's way through a SUT, found in its cProfile statistics by
# (file name suffix, function name) pairs; '' matches built-ins.
_PROFILE_FUNCTIONS = {
    # Python-level wrappers where there is one: Python 3.12's profiler does
    # not see calls into pybind11 functions.
    'take': (('executors.py', '_take_subscription'),),
    # The node reads the serialized cloud, then its four fields.
    'read': (('cdr.py', 'read'), ('pointcloud.py', 'read_keypoint_block')),
    # The kernel triangulates and validates in one pass: one stage.
    'triangulate': (('kernels/pairs.py', 'triangulate_records'),),
    'build': (('cdr.py', 'serialized'),),
    'publish': (('publisher.py', 'publish'),),
    'node_callback': (('pair_path.py', 'on_keypoints'),),
    'relay_callback': (('bench_relay.py', 'relay'),),
    'spin_once': (('executors.py', '_spin_once_impl'),),
    'wait': (('', 'wait'),),
}


#: Stages reported by :func:`profile`, in the order of a message's way.
PROFILE_STAGES = ('take', 'read', 'triangulate', 'build', 'publish', 'other_callback',
                  'executor')


def _profile_matches(filename, function, suffix, name):
    if suffix:
        return function == name and filename.endswith(suffix)
    # A built-in (pybind11) function: '<built-in method rclpy._rclpy_pybind11.wait>'.
    return filename == '~' and function.endswith(f'.{name}>')


def profile_stages(path):
    """Return {stage: cumulative seconds, 'calls': callbacks} from a cProfile file."""
    import pstats
    totals = dict.fromkeys(_PROFILE_FUNCTIONS, 0.0)
    calls = 0
    for (filename, _, function), (_, count, _, cumulative, _) in \
            pstats.Stats(str(path)).stats.items():
        for stage, functions in _PROFILE_FUNCTIONS.items():
            if any(_profile_matches(filename, function, suffix, name)
                   for suffix, name in functions):
                totals[stage] += cumulative
                if stage.endswith('_callback'):
                    calls += count
    callback = totals['node_callback'] + totals['relay_callback']
    inside = totals['read'] + totals['triangulate'] + totals['build'] + totals['publish']
    return {
        'take': totals['take'], 'read': totals['read'], 'triangulate': totals['triangulate'],
        'build': totals['build'], 'publish': totals['publish'],
        'other_callback': max(0.0, callback - inside),
        # The wait is only visible where the profiler sees pybind11 calls (3.11);
        # elsewhere the executor's own time cannot be told from idle waiting.
        'executor': max(0.0, totals['spin_once'] - totals['wait'] - totals['take'] - callback)
        if totals['wait'] > 0.0 else None,
        'calls': calls,
    }


def ms_text(value):
    return '-' if value is None else f'{value:.3f}'


def format_profile(rows):
    """
    Return profile rows as a text table (milliseconds per message).

    Parameters
    ----------
    rows : list of dict
        As returned by :func:`profile`.

    Returns
    -------
    str

    """
    header = f'{"pairs":>7} {"sut":<5} ' + ' '.join(f'{s:>14}' for s in PROFILE_STAGES) \
        + f' {"sum":>8}'
    lines = [header]
    for row in rows:
        values = [row[f'{stage}_ms'] for stage in PROFILE_STAGES]
        known = sum(v for v in values if v is not None)
        lines.append(f'{row["pairs"]:>7} {row["sut"]:<5} '
                     + ' '.join(f'{ms_text(v):>14}' for v in values) + f' {known:>8.3f}')
    lines.append('ms per message under cProfile (its per-call overhead inflates Python-level '
                 'stages: compare proportions)')
    return '\n'.join(lines)
