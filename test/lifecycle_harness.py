# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Drive a managed node through lifecycle_msgs services, as ros2 lifecycle set does.

A service's first answer can be lost: the client sees the server as soon as
it has discovered the server's endpoints, but the server may not have
discovered the client's response reader yet when the request arrives, and
Fast DDS then drops the response after 100 ms ("failed to send response
(timeout): client will not receive response" in the node's log). On a busy
machine that happens. So before its first real request to a service the
client makes a round trip that changes nothing (a ``get_state``, or a
``change_state`` naming no transition), sent again until one is answered;
after that answer the response path is matched and stays matched.
"""

import pathlib
import subprocess
import sys
import time

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
import rclpy
from rclpy.executors import SingleThreadedExecutor
from waiting import HANG_GUARD_S, OutputLines

__all__ = ['CONFIG', 'HANG_GUARD_S', 'LifecycleClient', 'NodeProcess']

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'stereo_normal.yaml'
# A request that changes nothing, for each service (a label that names no
# transition: the node answers success = false).
_HARMLESS = {
    'change_state': lambda: ChangeState.Request(
        transition=Transition(label='no_such_transition')),
    'get_state': GetState.Request,
    'get_available_states': GetAvailableStates.Request,
    'get_available_transitions': GetAvailableTransitions.Request,
}
# What a node started with autostart false logs once it is built (its DDS
# participant exists).
_UP_LINE = 'autostart is false: unconfigured, waiting for a lifecycle manager'
# The first harmless request is sent again after this long without an answer,
# then after twice as long, and so on: re-asking only, never a verdict.
_FIRST_RESEND_S = 1.0


class LifecycleClient:
    """
    Clients of one node's lifecycle services on ``client_node``.

    ``wait_for(predicate, timeout)`` is how the caller's executor is waited
    on (the SpunNodes' one, or a spin loop of its own); it returns whether
    ``predicate()`` became true. ``explain()``, when given, returns what to
    add to a failure message (the node process's state and output);
    ``alive()``, whether the node can still answer (its process runs).
    """

    def __init__(self, client_node, node_name, wait_for, explain=lambda: '',
                 alive=lambda: True):
        self._wait_for = wait_for
        self._explain = explain
        self._alive = alive
        self._node_name = node_name
        self._answered = set()
        self._clients = {
            'change_state': client_node.create_client(ChangeState, f'/{node_name}/change_state'),
            'get_state': client_node.create_client(GetState, f'/{node_name}/get_state'),
            'get_available_states': client_node.create_client(
                GetAvailableStates, f'/{node_name}/get_available_states'),
            'get_available_transitions': client_node.create_client(
                GetAvailableTransitions, f'/{node_name}/get_available_transitions'),
        }

    def _fail(self, what):
        extra = self._explain()
        return f'/{self._node_name}/{what}' + (f'; {extra}' if extra else '')

    def _connect(self, name):
        """Wait for the service, then for one answer to a request that changes nothing."""
        client = self._clients[name]
        assert self._wait_for(client.service_is_ready, HANG_GUARD_S), self._fail(
            f'{name}: no server within {HANG_GUARD_S:g} s (a hang guard)')
        end = time.monotonic() + HANG_GUARD_S
        resend = _FIRST_RESEND_S
        futures = []
        while True:
            futures.append(client.call_async(_HARMLESS[name]()))
            timeout = min(resend, end - time.monotonic())
            if self._wait_for(lambda: any(f.done() for f in futures), timeout):
                break
            assert self._alive(), self._fail(f'{name}: the node ended before it answered')
            assert time.monotonic() < end, self._fail(
                f'{name}: {len(futures)} requests that change nothing, none answered within '
                f'{HANG_GUARD_S:g} s (a hang guard)')
            resend *= 2.0
        for future in futures:
            if not future.done():
                client.remove_pending_request(future)
        self._answered.add(name)

    def request(self, name, request):
        """Send ``request`` to the service ``name`` ('change_state', ...); return the answer."""
        return self._call(name, request)

    def _call(self, name, request):
        if name not in self._answered:
            self._connect(name)
        future = self._clients[name].call_async(request)
        assert self._wait_for(future.done, HANG_GUARD_S), self._fail(
            f'{name}: no answer to {request}')
        return future.result()

    def change(self, label):
        """Ask for the transition ``label`` ('configure', 'shutdown', ...); return success."""
        return self._call('change_state', ChangeState.Request(
            transition=Transition(label=label))).success

    def state(self):
        """Return the node's state label."""
        return self._call('get_state', GetState.Request()).current_state.label

    def available_states(self):
        """Return the labels of the node's states."""
        return [s.label for s in self._call(
            'get_available_states', GetAvailableStates.Request()).available_states]

    def available_transitions(self):
        """Return the labels of the transitions from the current state."""
        return [t.transition.label for t in self._call(
            'get_available_transitions', GetAvailableTransitions.Request()).available_transitions]


class NodeProcess:
    """
    A node's executable started with autostart false, its output collected as it comes.

    A failed wait says whether the process still runs, its exit code and its
    output so far. :meth:`finish` (or :meth:`close`, which also kills a
    process still running) must end every instance.
    """

    def __init__(self, module, node_name, extra_args=()):
        self.process = subprocess.Popen(
            [sys.executable, '-m', module, '--ros-args', '--params-file', str(CONFIG),
             '-p', 'autostart:=false', *extra_args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.output = OutputLines(self.process)
        # The probe's participant is made once the node's exists: it then finds
        # the node with its first announcements. Made before, it learns of the
        # node only at its next periodic announcement (Fast DDS with localhost
        # discovery: up to 3 s later, on every start).
        try:
            self.output.wait_for_line(_UP_LINE)
        except AssertionError:
            self.process.kill()
            self.process.wait()
            raise
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.probe = rclpy.create_node('lifecycle_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.probe)
        self._closed = False
        self.lifecycle = LifecycleClient(self.probe, node_name, self.wait_for, self.describe,
                                         lambda: self.process.poll() is None)

    def describe(self):
        """Return the process's state and its output so far, for a failure message."""
        code = self.process.poll()
        state = 'still running' if code is None else f'exited with code {code}'
        return f'the node process {state}; its output so far:\n{self.output.text()}'

    def wait_for(self, predicate, timeout):
        """Spin the probe until ``predicate()`` (or the process ended, or ``timeout``)."""
        end = time.monotonic() + timeout
        while not predicate() and time.monotonic() < end and self.process.poll() is None:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def finish(self):
        """Wait for the process to end (the hang guard fails it); return (code, output)."""
        try:
            output = self.output.finish(HANG_GUARD_S)
        finally:
            self.close()
        return self.process.returncode, output

    def close(self):
        """Kill the process if it still runs; shut the probe down (once)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        if not self._closed:
            self._closed = True
            self.executor.shutdown()
            self.probe.destroy_node()
            rclpy.try_shutdown(context=self.context)
