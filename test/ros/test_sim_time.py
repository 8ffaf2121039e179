# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Both nodes on simulated time: a /clock at 10x real time, and one that jumps back."""

import threading

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_harness import HANG_GUARD_S
import numpy as np
from pipeline_harness import header, Pipeline, rig_parameters
from ros_harness import Harness, keypoint_cloud, LEFT, pixels, RIGHT, scene
from rosgraph_msgs.msg import Clock

from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.triangulation_node import NODE_NAME

#: Simulated seconds per tick, and real seconds per tick: 10x real time.
TICK_SIM_S, TICK_REAL_S = 0.1, 0.01


class ClockPublisher:
    """Publish /clock from a thread: ``start_s`` on, TICK_SIM_S per TICK_REAL_S."""

    def __init__(self, node, start_s=100.0):
        self._pub = node.create_publisher(Clock, '/clock', 10)
        self.now_ns = int(start_s * 1e9)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(TICK_REAL_S):
            with self._lock:
                self.now_ns += int(TICK_SIM_S * 1e9)
                sec, nanosec = divmod(self.now_ns, 10 ** 9)
                self._pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))

    def jump_back(self, seconds):
        """Set the clock ``seconds`` back (a bag that starts again)."""
        with self._lock:
            self.now_ns -= int(seconds * 1e9)

    def stop(self):
        """Stop publishing."""
        self._stop.set()
        self._thread.join(timeout=5.0)


def _stamps(arrived, name):
    return [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            for m in list(arrived) if any(s.name == name for s in m.status)]


def test_diagnostics_follow_a_clock_at_ten_times_real_time_and_outputs_keep_input_stamps(
        capfd):
    harness = Harness({'use_sim_time': True, 'diagnostics_period_s': 1.0})
    arrived = []
    harness.client.create_subscription(DiagnosticArray, '/diagnostics', arrived.append, 10)
    clock = None
    try:
        clock = ClockPublisher(harness.client)
        assert harness.wait_for(lambda: len(_stamps(arrived, NODE_NAME)) >= 6, HANG_GUARD_S)
        stamps = _stamps(arrived, NODE_NAME)
        # One diagnostics period (1 s) of the simulated clock between messages:
        # on the wall clock it would be about 10 s of it.
        periods = [b - a for a, b in zip(stamps[1:], stamps[2:])]
        assert all(abs(p - 1.0) <= TICK_SIM_S + 1e-6 for p in periods), periods
        assert stamps[0] >= 100.0
        assert harness.send_camera_info()
        truth = scene(5)
        [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT),
                                                  stamp_ns=42))
        assert out.header.stamp.sec == 0 and out.header.stamp.nanosec == 42
    finally:
        if clock is not None:
            clock.stop()
        harness.close()


def test_the_node_says_it_waits_for_the_first_clock_message(capfd):
    harness = Harness({'use_sim_time': True})
    clock = None
    try:
        assert harness.node.state == 'active'
        assert 'use_sim_time is true: waiting for the first /clock message' in \
            capfd.readouterr().err
        clock = ClockPublisher(harness.client)
        seen = []
        assert harness.wait_for(lambda: seen.append(capfd.readouterr().err) or
                                'first /clock message: simulated time' in ''.join(seen),
                                HANG_GUARD_S)
    finally:
        if clock is not None:
            clock.stop()
        harness.close()


def test_a_clock_that_jumps_back_is_counted_logged_once_and_empties_the_drift_window(capfd):
    harness = Harness({'use_sim_time': True})
    clock = ClockPublisher(harness.client)
    try:
        assert harness.wait_for(lambda: harness.node.now_s() > 100.0, HANG_GUARD_S)
        tracks = harness.node.tracks
        cleared = []
        clear = tracks.clear
        tracks.clear = lambda: cleared.append(clear()) or cleared[-1]
        clock.jump_back(50.0)
        assert harness.wait_for(
            lambda: harness.node.counts().get('clock_jumps_back') == 1, HANG_GUARD_S)
        # Time runs on from the earlier point: no second jump.
        start = harness.node.now_s()
        assert harness.wait_for(lambda: harness.node.now_s() > start + 2.0, HANG_GUARD_S)
        assert harness.node.counts()['clock_jumps_back'] == 1
        assert cleared == [0]       # the drift window was emptied, once
        assert capfd.readouterr().err.count('the clock jumped back by') == 1
    finally:
        clock.stop()
        harness.close()


def test_a_clock_that_jumps_back_restarts_the_matcher_synchroniser():
    pipeline = Pipeline(rig_parameters(0.12, extra={'use_sim_time': True}))
    clock = ClockPublisher(pipeline.client)
    try:
        matcher = pipeline.matcher
        assert pipeline.wait_for(lambda: matcher.now_s() > 100.0, HANG_GUARD_S)
        image = array_to_image(np.zeros((48, 64), dtype=np.uint8), 'mono8',
                               header(5, 'left_optical'))
        pipeline.wait_for_subscribers(pipeline.image_pubs['left'])
        pipeline.image_pubs['left'].publish(image)
        # The left frame waits for its partner ...
        assert pipeline.wait_for(lambda: matcher.counts().get('images_received') == 1,
                                 HANG_GUARD_S)
        assert matcher.counts().get('sync.unmatched.left', 0) == 0
        clock.jump_back(50.0)
        # ... until the clock goes back: then it is given up, without its partner.
        assert pipeline.wait_for(lambda: matcher.counts().get('clock_jumps_back') == 1,
                                 HANG_GUARD_S)
        assert matcher.counts()['sync.unmatched.left'] == 1
    finally:
        clock.stop()
        pipeline.close()
