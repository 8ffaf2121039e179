# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The executables take a Ctrl-C quietly from their first instruction on."""

import signal
import subprocess
import sys

from waiting import HANG_GUARD_S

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
