# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The node's speed against a bare rclpy relay (``bench-node``), and a soak (``soak-node``).

``python -m stereo_normal_ros bench-node [--pairs N ...] [--messages M] [--json]``

One measuring process (this one) and two systems under test (SUT), each a
subprocess of its own so that neither shares the measurer's GIL: a bare
rclpy relay (subscribe a PointCloud2, publish a PointCloud2 of the size the
node publishes, 20 bytes per pair, with the input's stamp) and the real
``stereo_normal_triangulation`` node. Both spin a SingleThreadedExecutor
(the relay under ``rclpy.spin``, the node in its own ``spin_once`` loop,
``ros/runtime.py``), subscribe and publish reliable with the same depth
(the node's ``keypoint_qos_depth`` sets both of its ends); the measurer uses
the same publisher and raw subscription for both. For each size N (keypoint
clouds of N simulated pairs, 16 bytes per pair), rounds alternate between
the two SUTs (relay first in even repeats, node first in odd ones):

- throughput: M messages with at most ``--window`` in flight (no loss by
  construction, since the window is below every history depth); messages per
  second = M / (last output received - first input published), and the
  SUT's CPU time per message (``/proc/<pid>/stat``);
- latency: M messages one at a time (publish, wait for the output with that
  stamp); p50 and p99 of publish -> receive.

The figures are the medians over ``--repeat`` rounds; the rows also give
the CPU time per message of each SUT and of the measurer (which of them
limits the throughput). ``--profile`` instead runs both SUTs under cProfile
and splits their time per message into take (deserialise), read,
triangulate (and validate: one kernel), build, publish and executor.
Everything runs on localhost DDS (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
in a free domain the command chooses (never the exported ``ROS_DOMAIN_ID``)
and says in its first line; the SUT subprocesses keep it.

``python -m stereo_normal_ros bench-node --startup [--json]``

The node's start-up, cold (empty numba cache) and warm: the seconds from the
subscription's match to the first answer and the messages lost of a 20 Hz
stream (:mod:`stereo_normal_ros.tools.bench_startup`); exit code 1 when a
message was lost.

``python -m stereo_normal_ros soak-node [--messages M] [--pairs N] [--rate HZ] [--json]``

Publishes M keypoint clouds of N pairs (default 10,000 of 10,000) to the
node, open loop at ``--rate`` messages per second (default 200, 20 times the
10 Hz of a rover's stream; ``--rate 0``: as fast as the node answers, with
the throughput window), samples the node's resident memory (``VmRSS``)
every ``--sample-every`` messages, and reports the RSS at the start, after
the warm-up, half-way and at the end, the slopes, whether it stayed flat
(the second half after the warm-up grows by at most ``FLAT_TOLERANCE_KIB``),
and whether every message came back exactly once, in order (with the node's
own counters, which tell an input-side loss from an output-side one). The
exit code carries the verdict: 1 when a message was lost, duplicated or
reordered, the node's counters disagree, or the RSS is not flat (each said
on stderr), else 0.
``--sut relay`` soaks the bare relay instead, as a baseline.
"""

import json
import sys
from typing import Any

import numpy as np

from stereo_normal_ros.tools.arguments import non_negative_float, positive_float, positive_int
from stereo_normal_ros.tools.bench_client import (
    BenchError, DEFAULT_REPLY_TIMEOUT_S, DEFAULT_WINDOW, INPUT_BYTES_PER_PAIR, order_report,
    percentile_ms, Session, Stream, WARMUP_MESSAGES)
from stereo_normal_ros.tools.bench_relay import DEFAULT_DEPTH, OUTPUT_BYTES_PER_PAIR
from stereo_normal_ros.tools.bench_report import (
    format_profile, format_soak, format_table, ms_text, P99_TARGET, PROFILE_STAGES,
    profile_stages, THROUGHPUT_TARGET)
from stereo_normal_ros.tools.bench_soak import (
    DEFAULT_SOAK_DEPTH, DEFAULT_SOAK_MESSAGES, DEFAULT_SOAK_PAIRS, DEFAULT_SOAK_RATE_HZ,
    DEFAULT_SOAK_SAMPLE_EVERY, DEFAULT_SOAK_WARMUP, soak, soak_failures)
from stereo_normal_ros.tools.machine import machine_line
from stereo_normal_ros.tools.ros_env import configure_ros_environment, domain_note

DEFAULT_PAIRS = (100, 1000, 10000, 100000)
DEFAULT_MESSAGES = 200
DEFAULT_REPEAT = 3


def _check_stream(pairs, messages, window, depth, reply_timeout_s):
    """Validate the stream arguments of bench-node; return the sizes as ints."""
    pairs = [int(n) for n in pairs]
    if not reply_timeout_s > 0.0:
        raise ValueError(f'--reply-timeout must be > 0, got {reply_timeout_s}')
    if not pairs or min(pairs) < 1:
        raise ValueError(f'--pairs must be positive, got {pairs}')
    if messages < 1:
        raise ValueError(f'--messages must be >= 1, got {messages}')
    if not 1 <= window <= depth:
        raise ValueError(f'--window must be in [1, depth {depth}] so that no history '
                         f'overflows, got {window}')
    return pairs


def register(subparsers):
    """Add the ``bench-node`` and ``soak-node`` commands to a sub-parser collection."""
    parser = subparsers.add_parser(
        'bench-node', help='node throughput and latency against a bare rclpy relay',
        description='Run a bare rclpy relay and the triangulation node, each in a subprocess, '
                    'on the same stream of keypoint clouds over localhost DDS; print '
                    'messages per second and p50/p99 latency of both.')
    parser.add_argument('--pairs', type=positive_int, nargs='+', default=list(DEFAULT_PAIRS),
                        metavar='N', help='pairs per message, one row each (default: '
                        + ' '.join(str(n) for n in DEFAULT_PAIRS) + ')')
    parser.add_argument('--messages', type=positive_int, default=DEFAULT_MESSAGES,
                        metavar='M', help='messages per round and phase (default: '
                        f'{DEFAULT_MESSAGES})')
    parser.add_argument('--repeat', type=positive_int, default=DEFAULT_REPEAT,
                        help=f'rounds per SUT and size; medians reported (default: '
                        f'{DEFAULT_REPEAT})')
    parser.add_argument('--window', type=positive_int, default=DEFAULT_WINDOW,
                        help='messages in flight in the throughput phase (default: '
                        f'{DEFAULT_WINDOW})')
    parser.add_argument('--profile', action='store_true',
                        help='instead of the comparison, run both under cProfile and print '
                        'where the time goes per message (take, read, triangulate and '
                        'validate, build, publish, executor)')
    parser.add_argument('--reply-timeout', type=positive_float, default=DEFAULT_REPLY_TIMEOUT_S,
                        metavar='S', help='longest wait for the next output once a SUT has '
                        'answered a first message, a hang guard (default: '
                        f'{DEFAULT_REPLY_TIMEOUT_S:g})')
    parser.add_argument('--startup', action='store_true',
                        help='instead, start the node cold (empty numba cache) and warm with '
                        'a 20 Hz stream from its subscription on; print the time to the '
                        'first answer and the messages lost')
    parser.add_argument('--json', action='store_true', help='print the rows as JSON')
    parser.set_defaults(func=_run_bench_command)

    parser = subparsers.add_parser(
        'soak-node', help='replay a long stream into the node; memory and message order',
        description='Publish a long stream of keypoint clouds to the triangulation node '
                    '(a subprocess) faster than real time; report its resident memory '
                    'over time and whether every message came back once, in order.')
    parser.add_argument('--messages', type=positive_int, default=DEFAULT_SOAK_MESSAGES,
                        metavar='M', help=f'messages (default: {DEFAULT_SOAK_MESSAGES})')
    parser.add_argument('--pairs', type=positive_int, default=DEFAULT_SOAK_PAIRS,
                        metavar='N', help=f'pairs per message (default: {DEFAULT_SOAK_PAIRS})')
    parser.add_argument('--rate', type=non_negative_float, default=DEFAULT_SOAK_RATE_HZ,
                        metavar='HZ', help='messages per second, open loop; 0: as fast as '
                        f'the node answers (default: {DEFAULT_SOAK_RATE_HZ:g})')
    parser.add_argument('--depth', type=positive_int, default=DEFAULT_SOAK_DEPTH,
                        help='keypoint_qos_depth of the node and depth of the measurer '
                        f'(default: {DEFAULT_SOAK_DEPTH})')
    parser.add_argument('--warmup', type=int, default=DEFAULT_SOAK_WARMUP,
                        help='messages before the RSS counts as warmed up (default: '
                        f'{DEFAULT_SOAK_WARMUP}, at most a fifth of --messages)')
    parser.add_argument('--sample-every', type=positive_int,
                        default=DEFAULT_SOAK_SAMPLE_EVERY,
                        help=f'messages between RSS samples (default: '
                        f'{DEFAULT_SOAK_SAMPLE_EVERY})')
    parser.add_argument('--sut', choices=('node', 'relay'), default='node',
                        help='what to soak: the node, or the bare relay as a baseline '
                        '(default: node)')
    parser.add_argument('--reply-timeout', type=positive_float, default=DEFAULT_REPLY_TIMEOUT_S,
                        metavar='S', help='longest wait for the next output once a SUT has '
                        'answered a first message, a hang guard (default: '
                        f'{DEFAULT_REPLY_TIMEOUT_S:g})')
    parser.add_argument('--json', action='store_true', help='print the result as JSON')
    parser.set_defaults(func=_run_soak_command)


def _say_domain(command, json_output):
    """Say the domain chosen and the machine, first thing (on stderr when stdout is JSON)."""
    configure_ros_environment()
    print(f'{command}: {domain_note()}; {machine_line()}',
          file=sys.stderr if json_output else sys.stdout, flush=True)


def _run_bench_command(args):
    _say_domain('bench-node', args.json)
    if args.startup:
        return _run_startup(args)
    if args.profile:
        try:
            rows = profile(args.pairs, messages=args.messages, window=args.window,
                           reply_timeout_s=args.reply_timeout,
                           log=None if args.json else print_line)
        except BenchError as exc:
            print(f'bench-node FAILED: {exc}', file=sys.stderr, flush=True)
            return 1
        print(json.dumps(rows, indent=1) if args.json else format_profile(rows), flush=True)
        return 0
    try:
        rows = bench(args.pairs, messages=args.messages, repeat=args.repeat,
                     window=args.window, reply_timeout_s=args.reply_timeout,
                     log=None if args.json else print_line)
    except BenchError as exc:
        print(f'bench-node FAILED: {exc}', file=sys.stderr, flush=True)
        return 1
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(format_table(rows), flush=True)
    lost = sum(row['relay_lost'] + row['node_lost'] for row in rows)
    return 1 if lost else 0


def _run_startup(args):
    from stereo_normal_ros.tools.bench_startup import format_startup, startup
    try:
        rows = startup(log=None)
    except BenchError as exc:
        print(f'bench-node FAILED: {exc}', file=sys.stderr, flush=True)
        return 1
    print(json.dumps(rows, indent=1) if args.json else format_startup(rows), flush=True)
    return 1 if any(row['lost'] or row['first_answer_s'] is None for row in rows) else 0


def _run_soak_command(args):
    _say_domain('soak-node', args.json)
    try:
        result = soak(messages=args.messages, pairs=args.pairs, rate_hz=args.rate,
                      depth=args.depth, warmup=args.warmup, sample_every=args.sample_every,
                      sut=args.sut, reply_timeout_s=args.reply_timeout,
                      log=None if args.json else print_line)
    except BenchError as exc:
        print(f'soak-node FAILED: {exc}', file=sys.stderr, flush=True)
        return 1
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(format_soak(result), flush=True)
    failures = soak_failures(result)
    for failure in failures:
        print(f'soak-node FAILED: {failure}', file=sys.stderr, flush=True)
    return 1 if failures else 0


def print_line(text):
    print(text, flush=True)


def bench(pairs=DEFAULT_PAIRS, *, messages=DEFAULT_MESSAGES, repeat=DEFAULT_REPEAT,
          window=DEFAULT_WINDOW, depth=DEFAULT_DEPTH, log=None,
          reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S) -> list:
    """
    Measure the relay and the node on the same streams (see the module docstring).

    Parameters
    ----------
    pairs : sequence of int
        Pairs per message, one row each.
    messages : int, optional
        Messages per round in each phase (throughput, latency).
    repeat : int, optional
        Rounds per SUT and size; the figures are medians over rounds.
    window : int, optional
        Messages in flight in the throughput phase (at most `depth`).
    depth : int, optional
        History depth of the SUTs' input subscriptions and the measurer.
    log : callable, optional
        Called with a progress line per round.
    reply_timeout_s : float, optional
        Longest wait for the next output once a SUT has answered a first
        message, s (a hang guard; start-up is waited for apart).

    Returns
    -------
    list of dict
        One row per size: ``pairs``, ``input_bytes``, ``output_bytes``,
        ``relay_msgs_per_s``, ``node_msgs_per_s``, ``throughput_ratio``,
        ``relay_p50_ms``, ``relay_p99_ms``, ``node_p50_ms``, ``node_p99_ms``,
        ``p99_ratio``, ``relay_cpu_ms_per_msg``, ``node_cpu_ms_per_msg`` (CPU
        time of the SUT process in the throughput phase),
        ``relay_measurer_cpu_ms_per_msg``, ``node_measurer_cpu_ms_per_msg``
        (CPU time of the measuring process meanwhile),
        ``relay_received``, ``node_received`` (outputs per round, fewest),
        ``relay_lost``, ``node_lost`` (lost, duplicated or reordered, all
        rounds), ``meets_throughput_target``, ``meets_p99_target`` and the
        conditions ``messages``, ``repeat``, ``window``, ``depth``.

    Raises
    ------
    ValueError
        On a bad argument.
    BenchError
        If a SUT does not start, answer or stop.

    """
    pairs = _check_stream(pairs, messages, window, depth, reply_timeout_s)
    if repeat < 1:
        raise ValueError(f'--repeat must be >= 1, got {repeat}')
    configure_ros_environment()
    log = log or (lambda text: None)
    kinds = ('relay', 'node')
    session = Session(kinds, depth, reply_timeout_s=reply_timeout_s)
    rows = []
    try:
        measurer = session.measurer
        for size in pairs:
            stream = Stream(session.scene, size)
            figures: dict[str, dict[str, Any]] = {
                kind: {'rate': [], 'p50': [], 'p99': [], 'cpu': [], 'measurer': [],
                       'received': [], 'lost': 0} for kind in kinds}
            for kind in kinds:
                measurer.ping_pong(kind, stream, min(WARMUP_MESSAGES, messages))
            for round_index in range(repeat):
                for kind in kinds if round_index % 2 == 0 else kinds[::-1]:
                    result = measurer.flood(kind, stream, messages, window)
                    lost, duplicates, reordered = order_report(result['sent'],
                                                               result['received'])
                    wrong_size = sum(1 for size_bytes in result['bytes']
                                     if size_bytes < size * OUTPUT_BYTES_PER_PAIR)
                    latencies = measurer.ping_pong(kind, stream, messages)
                    entry = figures[kind]
                    entry['rate'].append(len(result['received']) / result['elapsed_s'])
                    entry['cpu'].append(1e3 * result['cpu_s'] / messages)
                    entry['measurer'].append(1e3 * result['measurer_cpu_s'] / messages)
                    entry['received'].append(len(result['received']))
                    entry['lost'] += lost + duplicates + reordered + wrong_size
                    entry['p50'].append(percentile_ms(latencies, 50))
                    entry['p99'].append(percentile_ms(latencies, 99))
                    log(f'{size:>7} pairs, round {round_index + 1}/{repeat}, {kind:<5}: '
                        f'{entry["rate"][-1]:8.1f} msg/s, p50 {entry["p50"][-1]:7.2f} ms, '
                        f'p99 {entry["p99"][-1]:7.2f} ms, cpu {entry["cpu"][-1]:.3f} ms/msg, '
                        f'lost {lost + duplicates + reordered + wrong_size}')
            row = {'pairs': size, 'input_bytes': size * INPUT_BYTES_PER_PAIR,
                   'output_bytes': size * OUTPUT_BYTES_PER_PAIR}
            for kind in kinds:
                entry = figures[kind]
                row[f'{kind}_msgs_per_s'] = float(np.median(entry['rate']))
                row[f'{kind}_p50_ms'] = float(np.median(entry['p50']))
                row[f'{kind}_p99_ms'] = float(np.median(entry['p99']))
                row[f'{kind}_cpu_ms_per_msg'] = float(np.median(entry['cpu']))
                row[f'{kind}_measurer_cpu_ms_per_msg'] = float(np.median(entry['measurer']))
                row[f'{kind}_received'] = int(min(entry['received']))
                row[f'{kind}_lost'] = int(entry['lost'])
            row['throughput_ratio'] = row['node_msgs_per_s'] / row['relay_msgs_per_s']
            row['p99_ratio'] = row['node_p99_ms'] / row['relay_p99_ms']
            row['meets_throughput_target'] = row['throughput_ratio'] >= THROUGHPUT_TARGET
            row['meets_p99_target'] = row['p99_ratio'] <= P99_TARGET
            row.update(messages=messages, repeat=repeat, window=window, depth=depth)
            rows.append(row)
    finally:
        session.close()
    return rows


def profile(pairs=DEFAULT_PAIRS, *, messages=DEFAULT_MESSAGES, window=DEFAULT_WINDOW,
            depth=DEFAULT_DEPTH, log=None,
            reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S) -> list:
    """
    Profile both SUTs under cProfile on the throughput phase: where the time goes.

    A fresh pair of SUT processes per size runs under ``python -m cProfile``;
    after `messages` messages (plus a short warm-up) the statistics are split
    into the stages of :data:`PROFILE_STAGES`: ``take`` (rclpy takes and
    deserialises the message), ``read`` (PointCloud2 -> arrays),
    ``triangulate`` (the kernel: triangulation and validation), ``build``
    (arrays -> PointCloud2), ``publish`` (serialise and hand to DDS),
    ``other_callback`` (the rest of
    the subscription callback; the whole relay callback but its publish)
    and ``executor`` (rclpy's spin_once minus the wait, the take and the
    callback). cProfile's per-call overhead inflates Python-level stages, so
    read the proportions, not the absolute times.

    Parameters
    ----------
    pairs : sequence of int
        Pairs per message.
    messages : int, optional
        Messages per size and SUT.
    window : int, optional
        Messages in flight.
    depth : int, optional
        History depth of the SUTs' inputs and the measurer.
    log : callable, optional
        Called with a progress line per size.
    reply_timeout_s : float, optional
        As for :func:`bench`.

    Returns
    -------
    list of dict
        One row per size and SUT: ``pairs``, ``sut``, ``messages``, and
        ``<stage>_ms`` per message for every stage.

    Raises
    ------
    ValueError
        On a bad argument.
    BenchError
        If a SUT does not start, answer or stop.

    """
    pairs = _check_stream(pairs, messages, window, depth, reply_timeout_s)
    configure_ros_environment()
    log = log or (lambda text: None)
    kinds = ('relay', 'node')
    rows = []
    for size in pairs:
        session = Session(kinds, depth, read_profile=profile_stages,
                          reply_timeout_s=reply_timeout_s)
        try:
            stream = Stream(session.scene, size)
            for kind in kinds:
                session.measurer.ping_pong(kind, stream, min(WARMUP_MESSAGES, messages))
                session.measurer.flood(kind, stream, messages, window)
        finally:
            session.close()
        for kind in kinds:
            stages = session.profiles.get(kind)
            if not stages or not stages['calls']:
                raise BenchError(f'no profile of the {kind} for {size} pairs')
            row = {'pairs': size, 'sut': kind, 'messages': stages['calls']}
            row.update({f'{stage}_ms': None if stages[stage] is None else
                        1e3 * stages[stage] / stages['calls'] for stage in PROFILE_STAGES})
            rows.append(row)
            log(f'{size:>7} pairs, {kind:<5}: ' + ', '.join(
                f'{stage} {ms_text(row[stage + "_ms"])}' for stage in PROFILE_STAGES) + ' ms')
    return rows
