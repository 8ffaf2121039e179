# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""SIGTERM ends a command as Ctrl-C does: quietly, and with the nodes it started stopped."""

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from stereo_normal_ros.tools import demo
from stereo_normal_ros.tools.ros_env import child_environment
from waiting import HANG_GUARD_S, wait_until

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _children(pid):
    try:
        text = pathlib.Path(f'/proc/{pid}/task/{pid}/children').read_text()
    except OSError:
        return []
    return [int(child) for child in text.split()]


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie has exited: only its parent's wait is missing.
    status = pathlib.Path(f'/proc/{pid}/status').read_text()
    return 'State:\tZ' not in status


@pytest.mark.parametrize('background', [False, True], ids=['foreground', 'background'])
def test_sigterm_stops_the_demo_and_its_node_quietly(tmp_path, background):
    command = [sys.executable, '-m', 'stereo_normal_ros', 'demo', '--frames', '100000',
               '--output', str(tmp_path / 'out')]
    if background:
        # As a non-interactive shell starts a background job (a CI script,
        # nohup): SIGINT ignored, inherited by the demo's node too.
        command = ['sh', '-c', 'trap "" INT; exec "$0" "$@"', *command]
    command = subprocess.Popen(command, cwd=ROOT, env=child_environment(),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # The demo's node process runs (the command is past its start-up).
        wait_until(lambda: _children(command.pid) or command.poll() is not None,
                   'the demo to start its node')
        nodes = _children(command.pid)
        assert nodes, command.communicate()[1].decode(errors='replace')
        # While the node starts: the SIGINT the demo stops it with can be
        # lost then (ignored until the node's handler is in place).
        command.send_signal(signal.SIGTERM)
        sent = time.monotonic()
        out, err = command.communicate(timeout=HANG_GUARD_S)
        took = time.monotonic() - sent
    finally:
        if command.poll() is None:
            command.kill()
            command.communicate()
    text = err.decode(errors='replace')
    assert command.returncode == 143, text
    assert 'Traceback' not in text
    # Its node was stopped before the command returned, by a signal, not by
    # the kill that follows NODE_STOP_TIMEOUT_S without an exit.
    assert not [pid for pid in nodes if _alive(pid)]
    assert took < demo.NODE_STOP_TIMEOUT_S, took
