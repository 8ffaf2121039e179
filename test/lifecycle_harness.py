# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Drive a managed node through lifecycle_msgs services, as ros2 lifecycle set does."""

import pathlib
import subprocess
import sys
import threading

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
import rclpy
from rclpy.executors import SingleThreadedExecutor

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'stereo_normal.yaml'
#: A hang guard only: every wait below ends as soon as what it waits for happens.
HANG_GUARD_S = 60.0


class LifecycleClient:
    """
    Clients of one node's lifecycle services on ``client_node``.

    ``wait_for(predicate, timeout)`` is how the caller's executor is waited
    on (the SpunNodes' one, or a spin loop of its own).
    """

    def __init__(self, client_node, node_name, wait_for):
        self._wait_for = wait_for
        self._clients = {
            'change_state': client_node.create_client(ChangeState, f'/{node_name}/change_state'),
            'get_state': client_node.create_client(GetState, f'/{node_name}/get_state'),
            'get_available_states': client_node.create_client(
                GetAvailableStates, f'/{node_name}/get_available_states'),
            'get_available_transitions': client_node.create_client(
                GetAvailableTransitions, f'/{node_name}/get_available_transitions'),
        }

    def _call(self, name, request):
        client = self._clients[name]
        assert self._wait_for(client.service_is_ready, HANG_GUARD_S), name
        future = client.call_async(request)
        assert self._wait_for(future.done, HANG_GUARD_S), name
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
    """A node's executable started with autostart false, its output collected."""

    def __init__(self, module, node_name, extra_args=()):
        self.process = subprocess.Popen(
            [sys.executable, '-m', module, '--ros-args', '--params-file', str(CONFIG),
             '-p', 'autostart:=false', *extra_args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.probe = rclpy.create_node('lifecycle_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.probe)
        self.lifecycle = LifecycleClient(self.probe, node_name, self.wait_for)

    def wait_for(self, predicate, timeout):
        """Spin the probe until ``predicate()`` (or the process ended, or ``timeout``)."""
        deadline = threading.Event()
        timer = threading.Timer(timeout, deadline.set)
        timer.start()
        try:
            while not predicate() and not deadline.is_set() and self.process.poll() is None:
                self.executor.spin_once(timeout_sec=0.05)
            return predicate()
        finally:
            timer.cancel()

    def finish(self):
        """Wait for the process to end; return (exit code, output)."""
        try:
            output = self.process.communicate(timeout=HANG_GUARD_S)[0]
        finally:
            if self.process.poll() is None:
                self.process.kill()
                self.process.communicate()
            self.executor.shutdown()
            self.probe.destroy_node()
            rclpy.try_shutdown(context=self.context)
        return self.process.returncode, output
