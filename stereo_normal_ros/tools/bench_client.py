# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The measuring side of bench-node and soak-node, and the systems under test.

The relay and the node run as subprocesses (:class:`SutProcess`); one
:class:`Session` holds them and the :class:`Measurer`, an rclpy node of this
process that publishes a :class:`Stream` of keypoint clouds to each and
matches the outputs by stamp.
"""

import math
import os
import pathlib
import struct
import tempfile
import time
from typing import Any

import numpy as np
from stereo_normal_ros.tools.ros_env import (
    default_config_file, log_tail, node_command, start_logged, stop_process,
    wait_for_participant)


#: History depth of both SUTs' input subscriptions and output publishers (the
#: node's default ``keypoint_qos_depth``) and of the measurer's endpoints.


INPUT_BYTES_PER_PAIR = 16
_TOPIC_PREFIX = '/bench_node'
_STAMP_ORIGIN_NS = 1_767_225_600 * 10 ** 9     # 2026-01-01T00:00:00Z
STAMP_PERIOD_NS = 100_000_000                 # the 10 Hz of a rover's stream
NS_PER_S = 10 ** 9
#: Hang guards, not estimates: the waits end as soon as what they wait for
#: happens. Start-up: a SUT subscribes, publishes and answers a first probe
#: (the node compiles its kernels first when numba's cache is empty).
START_TIMEOUT_S = 300.0
#: Default longest wait for the next output once a SUT has answered a probe.
DEFAULT_REPLY_TIMEOUT_S = 60.0
_STOP_TIMEOUT_S = 60.0
_PROBE_PERIOD_S = 0.5
_PROBE_PAIRS = 10

#: Messages in flight in the throughput phase.
DEFAULT_WINDOW = 4
WARMUP_MESSAGES = 10
_CAMERA_INFO_PERIOD_S = 0.1
# CDR: a 4-byte encapsulation header, then header.stamp (int32 sec, uint32 nanosec).
_STAMP = struct.Struct('<iI')
_STAMP_OFFSET = 4
_CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


class BenchError(RuntimeError):
    """A benchmark that could not run (a SUT did not start, answer or stop)."""


def sut_topics(kind):
    return f'{_TOPIC_PREFIX}/{kind}/keypoint_pairs', f'{_TOPIC_PREFIX}/{kind}/points'


class SutProcess:
    """A system under test: the relay or the node, in a subprocess of its own."""

    def __init__(self, kind, depth, log_dir, *, profile=False):
        self.kind = kind
        self.input_topic, self.output_topic = sut_topics(kind)
        self.log_path = pathlib.Path(log_dir) / f'{kind}.log'
        self.profile_path = pathlib.Path(log_dir) / f'{kind}.prof' if profile else None
        if kind == 'relay':
            command = ['-m', 'stereo_normal_ros.tools.bench_relay',
                       '--input', self.input_topic, '--output', self.output_topic,
                       '--depth', str(depth)]
        else:
            # cProfile writes its file at a normal interpreter exit, which
            # the executables skip (os._exit): profiled, the module runs.
            node = (['-m', 'stereo_normal_ros.ros.triangulation_node'] if profile
                    else node_command('triangulation_node'))
            command = [*node, '--ros-args',
                       '--params-file', str(default_config_file()),
                       '-p', f'keypoint_qos_depth:={depth}',
                       '-r', f'keypoint_pairs:={self.input_topic}',
                       '-r', f'points:={self.output_topic}']
        if profile:
            command = ['-m', 'cProfile', '-o', str(self.profile_path)] + command
        self.process = start_logged(command, self.log_path)
        self.pid = self.process.pid

    def check_alive(self):
        """Raise BenchError if the process has exited."""
        code = self.process.poll()
        if code is not None:
            raise BenchError(f'the {self.kind} exited with code {code}:\n{self.log_tail()}')

    def log_tail(self, lines=10):
        """Return the end of the process's log."""
        return log_tail(self.log_path, lines)

    def cpu_s(self):
        """Return the process's user + system CPU time so far, seconds."""
        with open(f'/proc/{self.pid}/stat', encoding='ascii') as stat:
            fields = stat.read().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS

    def rss_kib(self):
        """Return the process's resident set size (VmRSS), KiB."""
        with open(f'/proc/{self.pid}/status', encoding='ascii') as status:
            for line in status:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
        raise BenchError(f'no VmRSS in /proc/{self.pid}/status')

    def stop(self):
        """Stop it with SIGINT (kill after a timeout); return what went wrong, or ''."""
        problem = stop_process(self.process, _STOP_TIMEOUT_S)
        return f'the {self.kind} {problem}' if problem else ''


def stamp_ns(sequence):
    return _STAMP_ORIGIN_NS + int(sequence) * STAMP_PERIOD_NS


def read_stamp_ns(data):
    sec, nanosec = _STAMP.unpack_from(data, _STAMP_OFFSET)
    return sec * NS_PER_S + nanosec


class Stream:
    """A serialized keypoint cloud whose stamp is rewritten for every message."""

    def __init__(self, scene, pairs, seed=0):
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Header
        from stereo_normal_ros.tools.scene import simulate_frame
        from stereo_normal_ros.tools.scene_messages import keypoint_pairs_message, optical_frame

        frame = simulate_frame(scene, np.random.default_rng(seed), pairs)
        header = Header(frame_id=optical_frame(scene.triangulation_pair[0]))
        self.pairs = int(pairs)
        self.buffer = bytearray(serialize_message(keypoint_pairs_message(frame, header)))
        self.sequence = 0

    def next_message(self):
        """Return the next message's (stamp_ns, bytes)."""
        stamp = stamp_ns(self.sequence)
        self.sequence += 1
        _STAMP.pack_into(self.buffer, _STAMP_OFFSET, *divmod(stamp, NS_PER_S))
        return stamp, bytes(self.buffer)


class _Channel:
    """The measurer's publisher to one SUT and raw subscription to its output."""

    def __init__(self, node, process, depth):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.process = process
        self.publisher = node.create_publisher(PointCloud2, process.input_topic, qos)
        self.subscription = node.create_subscription(
            PointCloud2, process.output_topic, self._on_output, qos, raw=True)
        self.sent = {}          # stamp -> perf_counter at publish
        self.received = []      # (stamp, perf_counter at receive, bytes)
        self.probes = set()     # stamps of the readiness probes, never measured
        self.probe_answered = False

    def _on_output(self, data):
        stamp = read_stamp_ns(data)
        if stamp in self.probes:
            self.probe_answered = True
            return
        self.received.append((stamp, time.perf_counter(), len(data)))

    def matched(self):
        """Return whether the SUT subscribes our input and publishes our output."""
        return (self.publisher.get_subscription_count() >= 1
                and self.subscription.get_publisher_count() >= 1)

    def publish(self, stamp, data):
        """Publish one serialized message, remembering when."""
        self.sent[stamp] = time.perf_counter()
        self.publisher.publish(data)

    def reset(self):
        """Forget what was sent and received."""
        self.sent = {}
        self.received = []


class Measurer:
    """
    Our rclpy context, node and executor, with a channel to every SUT.

    ``reply_timeout_s`` is a hang guard: the longest wait for the next output
    of a SUT that has answered its readiness probe (:meth:`wait_ready`).
    """

    def __init__(self, scene, processes, depth, *,
                 reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import CameraInfo

        if not reply_timeout_s > 0.0:
            raise ValueError(f'the reply timeout must be > 0 s, got {reply_timeout_s}')
        self.scene = scene
        self.processes = processes
        self.reply_timeout_s = float(reply_timeout_s)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('bench_measurer', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.channels = {p.kind: _Channel(self.node, p, depth) for p in processes}
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.info_pubs = {name: self.node.create_publisher(
            CameraInfo, f'/{name}/camera_info', reliable) for name in scene.camera_names}
        self.rig_ready = False
        self.diagnostics: dict = {}
        self.diagnostics_stamps_ns: list[int] = []     # header stamps of the node's reports
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      reliable)

    def _on_diagnostics(self, msg):
        from stereo_normal_ros.ros.triangulation_node import NODE_NAME
        for status in msg.status:
            if status.name == NODE_NAME:
                values = {kv.key: kv.value for kv in status.values}
                self.rig_ready = self.rig_ready or values.get('rig_ready') == 'true'
                self.diagnostics = values
                self.diagnostics_stamps_ns.append(
                    msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec)

    def check_alive(self):
        """Raise BenchError if a SUT has exited."""
        for process in self.processes:
            process.check_alive()

    def spin_until(self, predicate, timeout_s, what):
        """
        Spin until `predicate()` holds; raise BenchError naming `what` on timeout.

        A SUT that exits meanwhile raises BenchError at once, with its log.
        """
        end = time.monotonic() + timeout_s
        while not predicate():
            remaining = end - time.monotonic()
            self.check_alive()
            if remaining <= 0.0:
                raise BenchError(f'timed out after {timeout_s:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    def spin_for(self, timeout_s, predicate):
        """Spin until `predicate()` holds or `timeout_s` passes; return `predicate()`."""
        end = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def wait_ready(self):
        """
        Wait until every SUT is matched, the node (if any) has its rig, and each answered.

        Matched endpoints on our side do not yet mean that the SUT has matched
        ours (discovery runs both ways) nor that it spins (the node compiles its
        kernels first): a probe is published every ``_PROBE_PERIOD_S`` until
        one comes back. Only then can a lost message be told from a slow start.
        Probe stamps lie before every :class:`Stream` stamp and their late
        answers are dropped, never measured.
        """
        self.spin_until(lambda: all(c.matched() for c in self.channels.values()),
                        START_TIMEOUT_S, 'the systems under test to subscribe and publish')
        if 'node' in self.channels:
            self._wait_rig_ready()
        probe = Stream(self.scene, _PROBE_PAIRS)
        for kind, channel in self.channels.items():
            self._wait_probe_answered(kind, channel, probe)

    def _wait_probe_answered(self, kind, channel, probe):
        last = [-math.inf]
        count = [0]

        def answered():
            if time.monotonic() - last[0] >= _PROBE_PERIOD_S:
                last[0] = time.monotonic()
                count[0] += 1
                probe.sequence = -count[0]      # before every Stream's stamps
                stamp, data = probe.next_message()
                channel.probes.add(stamp)
                channel.publisher.publish(data)
            return channel.probe_answered
        self.spin_until(answered, START_TIMEOUT_S, f'the {kind} to answer a first message')

    def _wait_rig_ready(self):
        from stereo_normal_ros.tools.scene_messages import camera_info_message
        from std_msgs.msg import Header

        last = [-math.inf]

        def ready():
            if time.monotonic() - last[0] >= _CAMERA_INFO_PERIOD_S:
                last[0] = time.monotonic()
                header = Header(stamp=self.node.get_clock().now().to_msg())
                for name, publisher in self.info_pubs.items():
                    publisher.publish(camera_info_message(self.scene, name, header))
            return self.rig_ready
        self.spin_until(ready, START_TIMEOUT_S, 'the node to report rig_ready on /diagnostics')
        # The node answers with the numpy kernels while numba compiles or loads
        # in the background: measure the compiled ones (no key: no numba).
        self.spin_until(lambda: self.diagnostics.get('kernel', 'numba') == 'numba',
                        START_TIMEOUT_S, 'the node to report kernel numba on /diagnostics')

    def wait_final_diagnostics(self, predicate):
        """
        Spin until `predicate(diagnostics)` holds or the node's counters are final.

        Final: two reports stamped after this call began (the second one's
        counters were read after it). Returns `predicate(self.diagnostics)`;
        gives up after the reply timeout (the node stopped reporting).
        """
        since = time.time_ns()

        def done():
            return predicate(self.diagnostics) or sum(
                1 for stamp in self.diagnostics_stamps_ns if stamp >= since) >= 2
        self.spin_for(self.reply_timeout_s, done)
        return predicate(self.diagnostics)

    def _wait_received(self, channel, count, timeout_s):
        end = time.monotonic() + timeout_s
        while len(channel.received) < count and time.monotonic() < end:
            channel.process.check_alive()
            self.executor.spin_once(timeout_sec=0.05)
        return len(channel.received) >= count

    def ping_pong(self, kind, stream, messages):
        """
        Send `messages` one at a time; return the latencies, seconds.

        Raises
        ------
        BenchError
            If an output does not come within the reply timeout.

        """
        channel = self.channels[kind]
        channel.reset()
        latencies = []
        for index in range(messages):
            stamp, data = stream.next_message()
            channel.publish(stamp, data)
            if not self._wait_received(channel, index + 1, self.reply_timeout_s):
                channel.process.check_alive()
                raise BenchError(f'the {kind} did not answer message {index} of '
                                 f'{stream.pairs} pairs within {self.reply_timeout_s:g} s '
                                 f'(the reply timeout), though it answered a first one')
            got, at, _ = channel.received[index]
            if got != stamp:
                raise BenchError(f'the {kind} answered stamp {got} to stamp {stamp}')
            latencies.append(at - channel.sent[stamp])
        return latencies

    def flood(self, kind, stream, messages, window, rate_hz=0.0, on_sent=None):
        """
        Send `messages` with at most `window` unanswered (or open loop at `rate_hz`).

        Parameters
        ----------
        kind : str
            Which SUT.
        stream : Stream
            Source of messages.
        messages : int
            How many.
        window : int
            Most unanswered messages (when `rate_hz` is 0).
        rate_hz : float, optional
            Open loop at this rate instead (no window).
        on_sent : callable, optional
            Called with the number of messages sent so far after each one.

        Returns
        -------
        dict
            ``elapsed_s`` (first publish to last receive), ``cpu_s`` of the
            SUT and ``measurer_cpu_s`` of this process, ``sent`` stamps in
            order, ``received`` stamps and ``bytes`` sizes in arrival order.

        """
        channel = self.channels[kind]
        channel.reset()
        sent = []
        cpu_before = channel.process.cpu_s()
        measurer_before = time.process_time()
        start = time.perf_counter()
        last_progress = time.monotonic()
        while len(sent) < messages:
            if rate_hz:
                due = start + len(sent) / rate_hz
                while (remaining := due - time.perf_counter()) > 0.0:
                    self.executor.spin_once(timeout_sec=min(remaining, 0.01))
            elif len(sent) - len(channel.received) >= window:
                before = len(channel.received)
                self.executor.spin_once(timeout_sec=0.05)
                if len(channel.received) > before:
                    last_progress = time.monotonic()
                elif time.monotonic() - last_progress > self.reply_timeout_s:
                    channel.process.check_alive()
                    break       # a message was lost: count it below
                continue
            stamp, data = stream.next_message()
            channel.publish(stamp, data)
            sent.append(stamp)
            if on_sent is not None:
                on_sent(len(sent))
        while len(channel.received) < len(sent):
            before = len(channel.received)
            self._wait_received(channel, before + 1, self.reply_timeout_s)
            if len(channel.received) == before:
                channel.process.check_alive()
                break
        cpu = channel.process.cpu_s() - cpu_before
        measurer_cpu = time.process_time() - measurer_before
        end = channel.received[-1][1] if channel.received else time.perf_counter()
        return {'elapsed_s': end - start, 'cpu_s': cpu, 'measurer_cpu_s': measurer_cpu,
                'sent': sent,
                'received': [stamp for stamp, _, _ in channel.received],
                'bytes': [size for _, _, size in channel.received]}

    def close(self):
        """Shut our context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def lost_indices(sent, received, limit=20):
    """Return the positions in `sent` of the first `limit` stamps never received."""
    unique = set(received)
    return [index for index, stamp in enumerate(sent) if stamp not in unique][:limit]


def order_report(sent, received):
    """Return (lost, duplicates, reordered) of received stamps against sent ones."""
    sent_set = set(sent)
    unique = set(received)
    lost = len(sent_set - unique)
    duplicates = len(received) - len(unique)
    reordered = sum(1 for a, b in zip(received, received[1:]) if b <= a)
    extra = len(unique - sent_set)
    return lost + extra, duplicates, reordered


class Session:
    """
    SUT subprocesses plus the measurer; always cleaned up.

    ``read_profile``: None, or a function of a cProfile file that runs the
    SUTs under cProfile; its results land in ``profiles`` (by kind) on close.
    ``reply_timeout_s``: see :class:`Measurer`.
    """

    def __init__(self, kinds, depth, *, read_profile=None,
                 reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S):
        from stereo_normal_ros.tools.scene import RoverScene
        self._log_dir = tempfile.TemporaryDirectory(prefix='bench_node_')
        self.scene = RoverScene.from_config_file(default_config_file(),
                                                 np.random.default_rng(0))
        self.processes = []
        self.measurer: Any = None     # a Measurer while the session is open
        self.profiles: dict = {}
        self._read_profile = read_profile
        try:
            # One at a time into the list: close() stops what did start.
            for kind in kinds:
                self.processes.append(SutProcess(kind, depth, self._log_dir.name,
                                                 profile=read_profile is not None))
            # The measurer's participant after the SUTs' (see wait_for_participant:
            # seconds less discovery); one that exits is found out by wait_ready.
            for process in self.processes:
                wait_for_participant(process.process, START_TIMEOUT_S)
            self.measurer = Measurer(self.scene, self.processes, depth,
                                     reply_timeout_s=reply_timeout_s)
            self.measurer.wait_ready()
        except BaseException:
            self.close()
            raise

    def close(self):
        """Stop everything; raise BenchError if a SUT misbehaved on the way out."""
        problems = []
        try:
            if self.measurer is not None:
                self.measurer.close()
                self.measurer = None
        finally:
            for process in self.processes:
                problem = process.stop()
                if problem:
                    problems.append(f'{problem}:\n{process.log_tail()}')
                elif process.profile_path is not None and process.profile_path.is_file():
                    self.profiles[process.kind] = self._read_profile(process.profile_path)
            self.processes = []
            self._log_dir.cleanup()
        if problems:
            raise BenchError('; '.join(problems))


def percentile_ms(values, q):
    return float(np.percentile(values, q)) * 1e3


def int_or_minus_one(text):
    try:
        return int(text)
    except (TypeError, ValueError):
        return -1
