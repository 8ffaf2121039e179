# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The soak (``soak-node``): a long stream into the node; memory and message order.

See :mod:`stereo_normal_ros.tools.bench_node` for the command.
"""


import numpy as np
from stereo_normal_ros.tools.bench_client import (
    DEFAULT_REPLY_TIMEOUT_S, DEFAULT_WINDOW, int_or_minus_one, lost_indices, order_report,
    Session, Stream)
from stereo_normal_ros.tools.machine import machine_facts
from stereo_normal_ros.tools.ros_env import configure_ros_environment


#: RSS growth over the second half of a soak (after the warm-up) that still counts as
#: flat, KiB.
FLAT_TOLERANCE_KIB = 1024

DEFAULT_SOAK_MESSAGES = 10000
DEFAULT_SOAK_PAIRS = 10000
DEFAULT_SOAK_RATE_HZ = 200.0
DEFAULT_SOAK_DEPTH = 100
DEFAULT_SOAK_WARMUP = 1000
DEFAULT_SOAK_SAMPLE_EVERY = 100
_NODE_COUNTERS = ('messages_received', 'messages_published')


def soak(*, messages=DEFAULT_SOAK_MESSAGES, pairs=DEFAULT_SOAK_PAIRS,
         rate_hz=DEFAULT_SOAK_RATE_HZ, depth=DEFAULT_SOAK_DEPTH, warmup=DEFAULT_SOAK_WARMUP,
         sample_every=DEFAULT_SOAK_SAMPLE_EVERY, window=DEFAULT_WINDOW, sut='node', log=None,
         reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S) -> dict:
    """
    Replay a long stream into the node; sample its RSS; check loss and order.

    Parameters
    ----------
    messages : int, optional
        Messages in the stream.
    pairs : int, optional
        Pairs per message.
    rate_hz : float, optional
        Open-loop publishing rate, messages per second; 0: with at most
        `window` unanswered messages, as fast as the node answers.
    depth : int, optional
        The node's ``keypoint_qos_depth`` and the measurer's depth.
    warmup : int, optional
        Messages after which the RSS counts as warmed up (capped at a fifth
        of `messages`).
    sample_every : int, optional
        Messages between RSS samples.
    window : int, optional
        See `rate_hz`.
    sut : {'node', 'relay'}, optional
        What to soak: the node, or the bare relay as a baseline.
    log : callable, optional
        Called with a progress line now and then.
    reply_timeout_s : float, optional
        Longest wait for the next output once the SUT has answered a first
        message, s (a hang guard; the SUT's start-up is waited for apart).

    Returns
    -------
    dict
        ``machine_facts`` (:func:`~stereo_normal_ros.tools.machine.machine_facts`
        at the start), ``sut``, ``messages``, ``pairs``, ``rate_hz``, ``depth``,
        ``warmup``, ``elapsed_s``, ``msgs_per_s``, ``received``, ``lost``, ``duplicates``,
        ``reordered``, ``lost_indices`` (the first 20), ``node_counts`` (how
        much the node's diagnostics counters ``messages_received`` and
        ``messages_published`` grew over the stream, -1 when unknown:
        input-side or output-side loss; empty for the relay),
        ``rss_start_kib``, ``rss_after_warmup_kib``,
        ``rss_middle_kib`` (half-way between the warm-up and the end),
        ``rss_end_kib``, ``rss_peak_kib``, ``rss_growth_after_warmup_kib``,
        ``rss_growth_second_half_kib``, ``rss_slope_kib_per_1000_msgs`` (least
        squares after the warm-up), ``rss_slope_second_half_kib_per_1000_msgs``,
        ``rss_flat``, ``rss_samples`` (pairs of messages sent, KiB) and
        ``failures`` (what :func:`soak_failures` finds; empty: passed).
        Flat means: the second half of the run after the warm-up grows by at
        most ``FLAT_TOLERANCE_KIB`` (end minus middle, and slope times
        length); a leak grows in both halves, a one-off high-water mark (the
        allocator's or DDS's buffers after a backlog) does not recur.

    Raises
    ------
    ValueError
        On a bad argument.
    BenchError
        If the node does not start or stop.

    """
    if messages < 1 or pairs < 1 or depth < 1 or sample_every < 1:
        raise ValueError('--messages, --pairs, --depth and --sample-every must be >= 1')
    if not rate_hz >= 0.0:
        raise ValueError(f'--rate must be >= 0, got {rate_hz}')
    if not rate_hz and not 1 <= window <= depth:
        raise ValueError(f'window must be in [1, depth {depth}], got {window}')
    if not reply_timeout_s > 0.0:
        raise ValueError(f'--reply-timeout must be > 0, got {reply_timeout_s}')
    if sut not in ('node', 'relay'):
        raise ValueError(f'sut must be node or relay, got {sut!r}')
    warmup = max(0, min(int(warmup), messages // 5))
    configure_ros_environment()
    log = log or (lambda text: None)
    machine = machine_facts()
    session = Session((sut,), depth, reply_timeout_s=reply_timeout_s)
    try:
        measurer = session.measurer
        process = session.processes[0]
        stream = Stream(session.scene, pairs)
        # One message through first: the first frame's allocations are start-up.
        measurer.ping_pong(sut, stream, 1)
        before = {}
        if sut == 'node':
            # The node's counters so far (the readiness probes, the message above):
            # final once reported after that message came back.
            measurer.wait_final_diagnostics(lambda values: False)
            before = {key: int_or_minus_one(measurer.diagnostics.get(key))
                      for key in _NODE_COUNTERS}
        samples = [(0, process.rss_kib())]
        progress_every = max(sample_every, messages // 10)

        def on_sent(count):
            if count % sample_every == 0 or count == warmup:
                samples.append((count, process.rss_kib()))
            if count % progress_every == 0:
                log(f'soak: {count} of {messages} sent, {sut} RSS '
                    f'{samples[-1][1] / 1024:.1f} MiB')

        result = measurer.flood(sut, stream, messages, window, rate_hz=rate_hz,
                                on_sent=on_sent)
        end_rss = process.rss_kib()
        samples.append((messages, end_rss))
        counts = {}
        if sut == 'node':
            # The node's counters (diagnostics, 1 Hz) tell input from output loss.
            # Waited for until they add up, or are final (a lost message never
            # adds up).
            measurer.wait_final_diagnostics(lambda values: int_or_minus_one(
                values.get('messages_published')) >= before['messages_published'] + messages)
            counts = {key: _counted(measurer.diagnostics.get(key), before[key])
                      for key in _NODE_COUNTERS}
    finally:
        session.close()
    lost, duplicates, reordered = order_report(result['sent'], result['received'])
    after_warmup = next(rss for count, rss in samples if count >= warmup)
    middle_count = (warmup + messages) // 2
    middle = next(rss for count, rss in samples if count >= middle_count)
    slope = _slope_kib_per_1000(samples, warmup)
    second_half_slope = _slope_kib_per_1000(samples, middle_count)
    # A leak grows in both halves after the warm-up; a one-off high-water mark
    # (allocator or DDS buffers after a backlog) does not recur in the second.
    flat = abs(end_rss - middle) <= FLAT_TOLERANCE_KIB and \
        abs(second_half_slope) * (messages - middle_count) / 1000.0 <= FLAT_TOLERANCE_KIB
    result = {
        'machine_facts': machine,
        'sut': sut, 'messages': messages, 'pairs': pairs, 'rate_hz': rate_hz, 'depth': depth,
        'warmup': warmup, 'elapsed_s': result['elapsed_s'],
        'msgs_per_s': len(result['received']) / result['elapsed_s'],
        'received': len(result['received']), 'lost': lost, 'duplicates': duplicates,
        'reordered': reordered,
        'lost_indices': lost_indices(result['sent'], result['received']),
        'node_counts': counts, 'rss_start_kib': samples[0][1],
        'rss_after_warmup_kib': after_warmup, 'rss_end_kib': end_rss,
        'rss_peak_kib': max(rss for _, rss in samples), 'rss_middle_kib': middle,
        'rss_growth_after_warmup_kib': end_rss - after_warmup,
        'rss_growth_second_half_kib': end_rss - middle,
        'rss_slope_kib_per_1000_msgs': slope,
        'rss_slope_second_half_kib_per_1000_msgs': second_half_slope,
        'rss_flat': bool(flat), 'rss_samples': samples,
    }
    result['failures'] = soak_failures(result)
    return result


def soak_failures(result):
    """
    Return what a soak result fails on: the verdict behind the exit code of ``soak-node``.

    Parameters
    ----------
    result : dict
        As returned by :func:`soak`.

    Returns
    -------
    list of str
        Empty when every message came back once and in order, the node's own
        counters (when it reported them) agree, and the RSS stayed flat.

    """
    failures = []
    lost = [f'{result[key]} {word}' for key, word in (
        ('lost', 'lost'), ('duplicates', 'duplicated'), ('reordered', 'out of order'))
        if result[key]]
    if lost:
        failures.append(f'messages {", ".join(lost)} of {result["messages"]}')
    counts = result.get('node_counts') or {}
    for key, value in counts.items():
        if value >= 0 and value != result['messages']:
            failures.append(f'the node counted {key} = {value} of {result["messages"]}')
    if not result['rss_flat']:
        failures.append(f'{result["sut"]} memory NOT flat: '
                        f'{result["rss_growth_second_half_kib"]:+.0f} KiB over the second '
                        f'half (tolerance {FLAT_TOLERANCE_KIB} KiB)')
    return failures


def _counted(text, before):
    """Return a node counter's growth since `before`; -1 if either is unknown."""
    value = int_or_minus_one(text)
    return -1 if value < 0 or before < 0 else value - before


def _slope_kib_per_1000(samples, start):
    """Return the least-squares slope of RSS over messages from `start` on, KiB per 1000."""
    tail = [(count, rss) for count, rss in samples if count >= start]
    if len(tail) < 2 or tail[-1][0] == tail[0][0]:
        return 0.0
    return float(np.polyfit([c for c, _ in tail], [r for _, r in tail], 1)[0]) * 1000.0
