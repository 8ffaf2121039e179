# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The executables take a Ctrl-C quietly from their first instruction on."""

import pathlib
import signal
import subprocess
import sys

from stereo_normal_ros.tools.ros_env import child_environment, default_config_file
from waiting import HANG_GUARD_S, wait_until

# A child that imports the executables' module the way the console script
# does, says so, then imports what the node imports and waits.
_CHILD = """
import sys
from stereo_normal_ros.ros import executables
heavy = sorted(m for m in ('numpy', 'numba', 'rclpy', 'cv2') if m in sys.modules)
print('imported', ' '.join(heavy) or 'nothing heavy', flush=True)
import numpy, rclpy  # what takes seconds on a busy machine
import time
print('waiting', flush=True)
time.sleep(60)
"""


def _child():
    return subprocess.Popen([sys.executable, '-c', _CHILD], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_the_executables_module_and_the_package_import_nothing_heavy():
    child = _child()
    try:
        first = child.stdout.readline().strip()
    finally:
        child.kill()
        child.communicate()
    assert first == 'imported nothing heavy'


def test_a_signal_before_the_node_exists_ends_the_process_quietly():
    for sent in (signal.SIGINT, signal.SIGTERM):
        child = _child()
        assert child.stdout.readline().startswith('imported')
        # Whether it is still importing or already waiting: one signal ends it.
        child.send_signal(sent)
        out, err = child.communicate(timeout=HANG_GUARD_S)
        assert child.returncode == 0, (sent, err)
        assert err == '', (sent, err)
        assert 'Traceback' not in out


def test_the_package_still_exports_its_public_names():
    import stereo_normal_ros

    for name in stereo_normal_ros.__all__:
        assert callable(getattr(stereo_normal_ros, name)), name
    from stereo_normal_ros.core.geometry import solution18
    assert stereo_normal_ros.solution18 is solution18


def _catches_sigint(pid):
    """Whether the process has a handler for SIGINT (its SigCgt mask in /proc)."""
    for line in pathlib.Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('SigCgt:'):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
    return False


def test_an_executable_runs_by_name_with_its_ros_arguments():
    run = subprocess.run(
        [sys.executable, '-m', 'stereo_normal_ros.ros.executables', 'triangulation_node',
         '--ros-args', '-p', "camera_names:=['left']"],
        env=child_environment(), capture_output=True, text=True, timeout=HANG_GUARD_S)
    # The node got the parameter (and refused it: one camera is not a rig).
    assert run.returncode == 1, run.stderr
    assert ('error: invalid configuration: camera_names must name two or more cameras, '
            "got ['left']") in run.stderr
    assert 'Traceback' not in run.stderr


def test_an_unknown_executable_gets_the_usage_line():
    run = subprocess.run([sys.executable, '-m', 'stereo_normal_ros.ros.executables', 'node'],
                         capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert run.returncode == 2
    assert run.stderr.startswith('usage: python -m stereo_normal_ros.ros.executables '
                                 '{triangulation_node,stereo_matcher_node,stereo_pipeline_node}')


def test_an_executable_started_with_sigint_ignored_takes_it_from_its_start():
    # As a background job of a non-interactive shell starts (a CI script,
    # nohup): SIGINT ignored, inherited through exec.
    child = subprocess.Popen(
        ['sh', '-c', 'trap "" INT; exec "$0" "$@"', sys.executable, '-m',
         'stereo_normal_ros.ros.executables', 'triangulation_node', '--ros-args',
         '--params-file', str(default_config_file())],
        env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The early handler replaces the inherited "ignore" before the heavy imports.
        wait_until(lambda: child.poll() is not None or _catches_sigint(child.pid),
                   'the executable to install its SIGINT handler')
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=HANG_GUARD_S)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert child.returncode == 0, err
    assert 'Traceback' not in err + out
