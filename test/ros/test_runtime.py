# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""run_node's process-wide settings: the GIL's short interval, the frozen start-up, the launch."""

import subprocess
import sys

from stereo_normal_ros.ros import runtime
from stereo_normal_ros.ros.launch_args import LAUNCH_PID_VARIABLE
from waiting import wait_until


def test_run_node_shortens_the_gil_switch_interval(capsys):
    seen = []

    def make_node():
        seen.append(sys.getswitchinterval())
        raise ValueError('stop here')
    before = sys.getswitchinterval()
    try:
        assert runtime.run_node(make_node, 'probe', args=[]) == 1
    finally:
        sys.setswitchinterval(before)
    assert seen == [runtime.GIL_SWITCH_INTERVAL_S]
    assert runtime.GIL_SWITCH_INTERVAL_S < 0.005      # shorter than Python's default
    assert 'invalid configuration: stop here' in capsys.readouterr().err


def test_hand_over_the_gil_quickly_takes_an_interval():
    before = sys.getswitchinterval()
    try:
        runtime.hand_over_the_gil_quickly(0.002)
        assert sys.getswitchinterval() == 0.002
    finally:
        sys.setswitchinterval(before)


class _WarmUp:
    """A node's kernel warm-up as run_node sees it: running until told otherwise."""

    def __init__(self):
        self.running = True


def test_run_node_freezes_the_start_up_and_again_after_the_kernel_warm_up():
    import gc
    import rclpy.node

    class Node(rclpy.node.Node):
        turns = 0

        def __init__(self):
            super().__init__('run_node_freeze_probe')
            self.kernel_warm_up = _WarmUp()
            self.frozen = []

        @property
        def finalized(self):
            # Read by the run loop at each turn: the warm-up ends at the
            # third, the node at the sixth.
            Node.turns += 1
            self.frozen.append(gc.get_freeze_count())
            if Node.turns == 3:
                self.kernel_warm_up.running = False
                self.late = [[] for _ in range(1000)]   # alive when the warm-up ends
            if Node.turns == 4:
                self.later = [[] for _ in range(1000)]  # created after
            return Node.turns >= 6
    made = []

    def make_node():
        made.append(Node())
        return made[0]
    gc.unfreeze()
    interval = sys.getswitchinterval()
    try:
        assert runtime.run_node(make_node, 'probe', args=[]) == 0
        frozen = made[0].frozen
        # Frozen before the first turn; the objects alive when the warm-up
        # ended frozen too, once: those created later are not.
        assert frozen[0] > 10000
        assert frozen[3] >= frozen[2] + 1000
        assert frozen[5] < frozen[3] + 1000
    finally:
        gc.unfreeze()
        sys.setswitchinterval(interval)


def test_a_frozen_start_up_is_out_of_the_collector_s_walk():
    import gc
    alive = [[[] for _ in range(10)] for _ in range(20000)]
    try:
        walked = len(gc.get_objects())
        runtime.StartUpObjects.freeze()
        # What a full collection walks: no longer the 220,000 objects alive.
        assert len(gc.get_objects()) < walked - 10 * len(alive)
        assert gc.get_freeze_count() >= 11 * len(alive)
    finally:
        gc.unfreeze()


def _stand_in():
    """Return a process standing in for ``ros2 launch`` (it waits until killed)."""
    return subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'])


def test_without_a_launch_pid_nothing_is_watched():
    for environment in ({}, {LAUNCH_PID_VARIABLE: ''}, {LAUNCH_PID_VARIABLE: 'x'},
                        {LAUNCH_PID_VARIABLE: '1'}):
        launch = runtime._Launch(environment)
        assert launch.pid is None and not launch.gone(), environment


def test_the_launch_is_gone_once_its_process_has_exited():
    stand_in = _stand_in()
    try:
        launch = runtime._Launch({LAUNCH_PID_VARIABLE: str(stand_in.pid)})
        assert launch.pid == stand_in.pid
        assert not launch.gone()
    finally:
        stand_in.kill()
        stand_in.wait()
    # It looks at most every SPIN_TIMEOUT_S; then it sees the process gone.
    wait_until(launch.gone, 'the exited launch seen as gone')
    assert launch.exited and launch.gone()
