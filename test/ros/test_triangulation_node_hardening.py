# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The node against hostile input, long jobs, signals and the standard parameter tools."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from ros_harness import (
    camera_info, CONFIG, Harness, keypoint_cloud, LEFT, pixels, RIGHT, scene, TOP)
from std_msgs.msg import Header
from stereo_normal_ros.ros.camera_model import camera_model_from_info
from stereo_normal_ros.ros.launch_args import LAUNCH_PID_VARIABLE
from stereo_normal_ros.ros.parameter_file import load_node_parameters
from stereo_normal_ros.ros.pointcloud import make_point_cloud
from stereo_normal_ros.ros.reference_marks import screen_marks, SYNC_OBSERVATIONS_FILE_BYTES
from stereo_normal_ros.ros.runtime import route_warnings_to
from stereo_normal_ros.ros.triangulation_config import (
    build_pair, config_from_parameters, NODE_NAME)
from waiting import HANG_GUARD_S
import yaml

POSITIONS = {'left': LEFT, 'right': RIGHT, 'top': TOP}
FILE = 'reference_observations_file'


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def marks_pixels(count, seed=0, offset_top=(0.0, 0.0)):
    """Return (count, 3, 2) pixels of marks 3-10 m ahead in left, right, top."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(3.0, 10.0, count)
    marks = np.stack([depth, rng.uniform(-0.6, 0.6, count) * (depth - 0.3),
                      rng.uniform(0.3, 1.3, count)], axis=1)
    return np.stack([pixels(marks, LEFT), pixels(marks, RIGHT),
                     pixels(marks, TOP) + offset_top], axis=1)


def observation_cloud(marks):
    columns = marks.reshape(marks.shape[0], -1)
    return make_point_cloud(Header(), columns, ('u_left', 'v_left', 'u_right', 'v_right',
                                                'u_top', 'v_top'), dtype=np.float64)


def write_observations(path, marks):
    """Write marks (M, 3, 2) px as an observation file (offsets from 640, 360)."""
    names = ('left', 'right', 'top')
    document = {
        'units': 'px', 'model': 'digital',
        'cameras': {n: {'principal_point': [640.0, 360.0]} for n in names},
        'marks': [{'id': m, 'observations': {
            n: [float(marks[m, c, 0] - 640.0), float(marks[m, c, 1] - 360.0)]
            for c, n in enumerate(names) if np.isfinite(marks[m, c]).all()}}
            for m in range(marks.shape[0])]}
    path.write_text(yaml.safe_dump(document, default_flow_style=None))
    return str(path)


def set_one(node, name, value):
    return node.set_parameters([Parameter(name, value=value)])[0]


def call_set_parameters(harness, parameters, timeout=HANG_GUARD_S):
    """Call ~/set_parameters the way ros2 param set / load do; return the results."""
    client = harness.client.create_client(SetParameters, f'/{NODE_NAME}/set_parameters')
    assert client.wait_for_service(timeout_sec=timeout)
    request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in parameters])
    future = client.call_async(request)
    assert harness.wait_for(future.done, timeout)
    harness.client.destroy_client(client)
    return future.result().results


def triangulates_exactly(harness, seed=5):
    truth = scene(50, seed)
    [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
    points = np.frombuffer(out.data, dtype=np.float32).reshape(-1, 5)
    return out.width == 50 and np.allclose(points[:, :3], truth, rtol=2e-5, atol=2e-4)


# --------------------------------------------------------------------------
# Observation files
# --------------------------------------------------------------------------

def test_a_corrupt_observation_file_is_refused_and_the_node_lives(harness, tmp_path):
    assert harness.send_camera_info()
    good = write_observations(tmp_path / 'good.yaml', marks_pixels(20))
    assert set_one(harness.node, FILE, good).successful
    assert harness.node.marks.stored().shape[0] == 20
    nested = tmp_path / 'nested.yaml'
    nested.write_text('[' * 1000 + ']' * 1000)
    huge = tmp_path / 'huge_int.yaml'
    huge.write_text('cameras: {left: {principal_point: [1' + '0' * 400 + ', 0]}}\nmarks: []\n')
    for path, why in ((nested, str(nested)), (huge, str(huge)),
                      (tmp_path / 'missing.yaml', 'cannot be read'),
                      (tmp_path, 'is not a regular file')):
        result = set_one(harness.node, FILE, str(path))
        assert not result.successful and why in result.reason, result.reason
        assert '\n' not in result.reason
        assert harness.node.get_parameter(FILE).value == good        # the old value kept
    assert harness.node.marks.stored().shape[0] == 20
    assert triangulates_exactly(harness)


def test_setting_a_file_then_none_then_it_again_loads_its_marks_once(harness, tmp_path):
    path = write_observations(tmp_path / 'marks.yaml', marks_pixels(12))
    for value, stored in ((path, 12), ('', 0), (path, 12), (path, 12)):
        assert set_one(harness.node, FILE, value).successful
        assert harness.node.marks.stored().shape[0] == stored


def test_a_bad_file_in_the_params_file_is_reported_and_the_node_starts(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('[' * 1000 + ']' * 1000)
    h = Harness({FILE: str(bad)})
    try:
        assert h.node.get_parameter(FILE).value == ''
        assert h.node.counts()['observation_files_rejected'] == 1
        assert h.send_camera_info() and triangulates_exactly(h)
    finally:
        h.close()


def test_a_large_file_loads_in_a_worker_and_a_bad_one_is_set_back(harness, tmp_path):
    big = write_observations(tmp_path / 'big.yaml', marks_pixels(3000, seed=1))
    assert os.path.getsize(big) > SYNC_OBSERVATIONS_FILE_BYTES
    assert set_one(harness.node, FILE, big).successful
    assert harness.wait_for(lambda: harness.node.marks.stored().shape[0] == 3000)
    broken = tmp_path / 'broken.yaml'
    broken.write_text(open(big).read().replace('marks:', 'markz:', 1))
    assert set_one(harness.node, FILE, str(broken)).successful     # checked in the worker
    assert harness.wait_for(lambda: harness.node.get_parameter(FILE).value == big)
    assert harness.node.counts()['observation_files_rejected'] == 1
    assert harness.node.marks.stored().shape[0] == 3000


# --------------------------------------------------------------------------
# Marks
# --------------------------------------------------------------------------

def test_bad_marks_are_dropped_on_arrival_and_counted():
    marks = marks_pixels(6)
    marks[0, 1, 0] = np.inf                 # infinite
    marks[1, 2, 1] = np.nan                 # u without v
    marks[2, 1:] = np.nan                   # seen by one camera
    marks[3] = np.nan                       # seen by none
    kept, dropped = screen_marks(marks)
    np.testing.assert_array_equal(kept, marks[4:])
    assert dropped == {'non_finite': 2, 'fewer_than_three_cameras': 2}


def test_one_bad_mark_does_not_block_the_correction(harness):
    assert harness.send_camera_info()
    marks = marks_pixels(30, seed=3, offset_top=(3.0, -2.0))
    marks[0, 0, 0] = np.inf
    harness.wait_for_subscribers(harness.observations_pub)
    harness.observations_pub.publish(observation_cloud(marks))
    # Counted first, stored after (the node's thread): both waited for.
    assert harness.wait_for(lambda: harness.node.counts().get('marks_dropped.non_finite')
                            and harness.node.marks.stored().shape[0] == 29)
    assert harness.node.marks.stored().shape[0] == 29
    response = harness.call('correct_principal_points')
    assert response.success, response.message
    report = json.loads(response.message.split('\n', 1)[1])
    assert report['marks'] == 29
    np.testing.assert_allclose(report['corrections']['top'], (3.0, -2.0), atol=1e-2)


# --------------------------------------------------------------------------
# The correction: off the triangulation path, atomic, a small answer
# --------------------------------------------------------------------------

def test_frames_keep_flowing_with_none_lost_while_a_long_correction_runs(tmp_path):
    report_file = tmp_path / 'report.json'
    # Depth 100 (1 s at 100 Hz) absorbs what a loaded test machine adds; the
    # correction in the node's own process stalled it for 2.4 s.
    h = Harness({'correction_report_file': str(report_file), 'keypoint_qos_depth': 100})
    try:
        assert h.send_camera_info()
        marks = marks_pixels(100_000, seed=4, offset_top=(3.0, -2.0))
        marks += np.random.default_rng(4).normal(0.0, 0.05, marks.shape)
        h.wait_for_subscribers(h.observations_pub)
        h.observations_pub.publish(observation_cloud(marks))
        assert h.wait_for(lambda: h.node.marks.stored().shape[0] == 100_000)
        events = []
        h.client.create_subscription(ParameterEvent, '/parameter_events',
                                     lambda e: events.append(e), 100)
        truth = scene(200)
        msg = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT))
        h.wait_for_subscribers(h.pairs_pub)
        result, stop = {}, threading.Event()

        def correct():
            result['response'] = h.call('correct_principal_points')
            result['answered_at'] = len(h.received)
            stop.set()
        caller = threading.Thread(target=correct)
        sent = 0
        caller.start()
        while not stop.is_set() and sent < 3000:
            # At most 100 Hz, and at most half the depth unanswered: a node slowed
            # down by a loaded machine is waited for, never overflowed.
            h.wait_for(lambda: sent - len(h.received) < 50 or stop.is_set())
            h.pairs_pub.publish(msg)
            sent += 1
            time.sleep(0.01)
        caller.join()
        assert h.wait_for(lambda: len(h.received) >= sent)
        assert len(h.received) == sent                      # none lost
        assert result['answered_at'] >= 20                  # they flowed while it ran
        response = result['response']
        assert response.success, response.message
        assert len(response.message) < 2000                 # a summary, not the report
        report = json.loads(response.message.split('\n', 1)[1])
        np.testing.assert_allclose(report['corrections']['top'], (3.0, -2.0), atol=0.02)
        full = json.loads(report_file.read_text())
        assert full['marks'] == 100_000 and 'singular_values' in json.dumps(full)
        assert h.wait_for(lambda: any(
            any(p.name == 'cameras.top.principal_point_correction' for p in e.changed_parameters)
            for e in events))
        changes = [e for e in events if any(
            p.name.endswith('principal_point_correction') for p in e.changed_parameters)]
        assert len(changes) == 1 and len(changes[0].changed_parameters) == 3   # one update
    finally:
        h.close()


def test_the_correction_reports_totals_and_increments(harness):
    assert harness.send_camera_info()
    assert set_one(harness.node, 'cameras.top.principal_point_correction', [1.0, 1.0])
    marks = marks_pixels(30, seed=3, offset_top=(3.0, -2.0))
    harness.wait_for_subscribers(harness.observations_pub)
    harness.observations_pub.publish(observation_cloud(marks))
    assert harness.wait_for(lambda: harness.node.marks.stored().shape[0] == 30)
    response = harness.call('correct_principal_points')
    summary, report = response.message.split('\n', 1)
    report = json.loads(report)
    assert 'corrections are totals' in summary
    np.testing.assert_allclose(report['corrections']['top'], (3.0, -2.0), atol=1e-2)
    np.testing.assert_allclose(report['increments']['top'], (2.0, -3.0), atol=1e-2)
    np.testing.assert_allclose(
        harness.node.get_parameter('cameras.top.principal_point_correction').value,
        (3.0, -2.0), atol=1e-2)


# --------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------

def test_bad_camera_info_does_not_veto_unrelated_parameters(harness):
    assert harness.send_camera_info()
    assert harness.send_camera_info({'right': camera_info(0.12, focal=720.0)})
    assert harness.wait_for(lambda: harness.node.pairs.pair is None)
    for name, value in (('max_range_m', 50.0), ('drop_invalid', True),
                        ('base_frame', 'rover')):
        result = set_one(harness.node, name, value)
        assert result.successful, result.reason
    level, message = harness.node.status()
    assert 'focal lengths differ' in message


def test_moving_every_camera_in_one_request_works_like_ros2_param_load(harness):
    assert harness.send_camera_info()
    moved = [Parameter(f'cameras.{n}.position', value=list(p + [0.1, 0.0, 0.0]))
             for n, p in POSITIONS.items()]
    # One by one, the first move alone breaks the normal condition: rejected.
    assert not set_one(harness.node, 'cameras.left.position', list(LEFT + [0.1, 0, 0])).successful
    results = call_set_parameters(harness, moved)
    assert [r.successful for r in results] == [True, True, True], results
    assert harness.node.config.positions['left'][0] == pytest.approx(0.4)
    # A request with a bad value falls back to one by one: the good one is set.
    results = call_set_parameters(harness, [Parameter('max_range_m', value=60.0),
                                            Parameter('min_range_m', value=-1.0)])
    assert [r.successful for r in results] == [True, False]
    assert harness.node.get_parameter('max_range_m').value == 60.0


def test_integers_for_floats_and_empty_lists_are_accepted(harness):
    results = call_set_parameters(harness, [Parameter('max_range_m', value=50)])
    assert results[0].successful, results[0].reason
    assert harness.node.get_parameter('max_range_m').value == 50.0
    empty = Parameter('cameras.left.principal_point_override', Parameter.Type.BOOL_ARRAY, [])
    results = call_set_parameters(harness, [empty])       # what `ros2 param set ... []` sends
    assert results[0].successful, results[0].reason
    assert harness.node.config.principal_point_overrides['left'] is None


def test_a_type_mistake_in_the_params_file_is_one_line(tmp_path):
    h = Harness({'max_range_m': 100})             # an integer where a float is meant
    try:
        assert h.node.get_parameter('max_range_m').value == 100.0
    finally:
        h.close()
    params = yaml.safe_load(CONFIG.read_text())
    params[NODE_NAME]['ros__parameters']['drop_invalid'] = 'flase'
    path = tmp_path / 'typo.yaml'
    path.write_text(yaml.safe_dump(params))
    result = subprocess.run(
        [sys.executable, '-m', 'stereo_normal_ros.ros.triangulation_node', '--ros-args',
         '--params-file', str(path)], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 1
    assert 'Traceback' not in result.stderr
    assert "parameter drop_invalid must be true or false, got 'flase'" in result.stderr


# --------------------------------------------------------------------------
# Pairs, camera info, diagnostics
# --------------------------------------------------------------------------

def test_pixels_far_outside_the_image_are_invalid(harness):
    assert harness.send_camera_info()
    truth = scene(4)
    uv_left, uv_right = pixels(truth, LEFT), pixels(truth, RIGHT)
    uv_left[0] = (-1e7, 360.0)
    uv_right[0] = (-1e7 - 10.0, 360.0)
    uv_right[1, 1] = 5000.0
    [out] = harness.send_pairs(keypoint_cloud(uv_left, uv_right, dtype=np.float64))
    points = np.frombuffer(out.data, dtype=np.float32).reshape(-1, 5)
    assert np.isnan(points[:2, :3]).all() and np.isfinite(points[2:, :3]).all()
    assert harness.node.counts()['invalid_pairs.outside_image'] == 2


def test_rejected_camera_info_after_a_good_one_is_a_warning(harness):
    from diagnostic_msgs.msg import DiagnosticStatus
    assert harness.send_camera_info()
    assert harness.node.status()[0] == DiagnosticStatus.OK
    bad = camera_info(0.12)
    bad.p[0] = -1.0
    harness.info_pubs['right'].publish(bad)
    assert harness.wait_for(lambda: 'right' in harness.node.pairs.rejected_info)
    level, message = harness.node.status()
    assert level == DiagnosticStatus.WARN
    assert 'right/camera_info rejected' in message and 'using its last good one' in message
    assert '1 camera-info messages rejected' in message or 'camera-info messages rejected' \
        in message
    assert 'keypoint/observation messages dropped' not in message


def test_camera_info_rejected_before_any_good_one_says_so():
    h = Harness()
    try:
        bad = camera_info()
        bad.p[0] = -1.0
        h.wait_for_subscribers(h.info_pubs['left'])
        h.info_pubs['left'].publish(bad)
        assert h.wait_for(lambda: 'left' in h.node.pairs.rejected_info)
        assert 'left/camera_info rejected' in h.node.status()[1]
        assert 'none accepted yet' in h.node.status()[1]
    finally:
        h.close()


def test_drop_warnings_are_throttled_per_reason(harness, monkeypatch):
    logged = []

    class Logger:
        def warn(self, text):
            logged.append(text)
        error = warn

        def info(self, text):
            pass                # the kernels' warm-up may report meanwhile
    monkeypatch.setattr(harness.node.reporter, 'logger', Logger())
    harness.node.reporter.drop('missing_field', 'a')
    harness.node.reporter.drop('missing_field', 'b')
    harness.node.reporter.drop('wrong_datatype', 'c')
    assert [t.split(': ')[-1] for t in logged] == ['a', 'c']


def test_a_vertical_pair_with_ty_in_camera_info_gets_no_baseline_warning():
    params = load_node_parameters(CONFIG, NODE_NAME)
    values = {k: v for k, v in params.items() if k != 'cameras'}
    for name, entry in params['cameras'].items():
        values[f'cameras.{name}.position'] = entry['position']
    values['triangulation_pair'] = ['left', 'top']
    values['cameras.right.position'] = [0.30, -0.06, 0.80]
    config = config_from_parameters(values)
    upper = camera_info()
    upper.p[3] = -700.0 * 0.06        # Tx, Ty of the top camera: 6 cm across, 12 cm up,
    upper.p[7] = -700.0 * -0.12       # |(Tx, Ty)| = 0.134 m like the centres
    left = camera_model_from_info(camera_info())
    pair = build_pair(config, left, camera_model_from_info(upper))
    assert pair.warnings == ()
    wrong = camera_info()
    wrong.p[7] = -700.0 * 0.3
    pair = build_pair(config, left, camera_model_from_info(wrong))
    assert len(pair.warnings) == 1 and '0.3000 m' in pair.warnings[0]


def test_numpy_warnings_go_to_the_ros_logger():
    import warnings
    logged = []

    class Logger:
        def warn(self, text, **kwargs):
            logged.append(text)
    saved = warnings.showwarning
    try:
        route_warnings_to(Logger())
        with warnings.catch_warnings():
            warnings.simplefilter('always')
            np.log(np.zeros(1))
        assert logged and 'RuntimeWarning' in logged[0]
    finally:
        warnings.showwarning = saved


# --------------------------------------------------------------------------
# Signals
# --------------------------------------------------------------------------

def _start_node(extra=(), module='stereo_normal_ros.ros.triangulation_node', up=b'triangulating',
                env=None):
    """Start a node in a process group of its own; return it once it is up."""
    process = subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args', '--params-file',
         str(CONFIG), *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        start_new_session=True, env=env)
    lines = []
    for line in process.stdout:
        lines.append(line)
        if up in line:
            break
    assert process.poll() is None, b''.join(lines).decode()
    process.started_output = b''.join(lines)
    return process


@pytest.mark.parametrize('gap_s', [0.0, 0.02, 0.2])
def test_two_sigints_to_the_process_group_exit_cleanly(gap_s):
    # A terminal's Ctrl-C under ros2 launch: one SIGINT from the terminal, one from launch.
    process = _start_node()
    time.sleep(0.5)
    os.killpg(process.pid, signal.SIGINT)
    time.sleep(gap_s)
    os.killpg(process.pid, signal.SIGINT)
    out, _ = process.communicate(timeout=HANG_GUARD_S)
    text = out.decode('utf-8', 'replace')
    assert process.returncode == 0, text
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text


def test_the_matcher_node_also_exits_cleanly_on_two_sigints():
    process = _start_node(module='stereo_normal_ros.ros.matcher_node', up=b'matching')
    time.sleep(0.5)
    os.killpg(process.pid, signal.SIGINT)
    time.sleep(0.02)
    os.killpg(process.pid, signal.SIGINT)
    out, _ = process.communicate(timeout=HANG_GUARD_S)
    text = out.decode('utf-8', 'replace')
    assert process.returncode == 0, text
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text


#: How soon a node ends once its launch has exited. Its run loop looks every 0.1 s and the
#: node shuts down well within a second (0.64 s the slowest of the sigint-probe's runs
#: under load); without the watch it never ends.
LAUNCH_EXIT_LIMIT_S = 10.0


@pytest.mark.parametrize('module, up', [
    ('stereo_normal_ros.ros.triangulation_node', b'triangulating'),
    ('stereo_normal_ros.ros.matcher_node', b'matching')])
def test_a_node_ends_when_the_launch_that_started_it_has_exited(module, up):
    # A Ctrl-C during ros2 launch's start-up can end launch and leave behind a node it
    # had just spawned; the launch files give each node the launch's pid.
    stand_in = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'])
    process = None
    try:
        process = _start_node(module=module, up=up, env=dict(
            os.environ, **{LAUNCH_PID_VARIABLE: str(stand_in.pid)}))
        stand_in.kill()
        stand_in.wait()
        try:
            out, _ = process.communicate(timeout=LAUNCH_EXIT_LIMIT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f'still running {LAUNCH_EXIT_LIMIT_S:g} s after its launch exited')
    finally:
        for each in (stand_in, process):
            if each is not None and each.poll() is None:
                each.kill()
                each.communicate()
    text = (process.started_output + out).decode('utf-8', 'replace')
    assert process.returncode == 0, text
    assert f'the ros2 launch process (pid {stand_in.pid}) has exited: shutting down' in text
    assert 'shutting down; counts' in text
    assert 'Traceback' not in text, text


def test_sigterm_exits_cleanly():
    process = _start_node()
    time.sleep(0.5)
    process.terminate()
    out, _ = process.communicate(timeout=HANG_GUARD_S)
    assert process.returncode == 0, out.decode()
    assert b'Traceback' not in out


def test_ctrl_c_during_a_correction_is_quiet(tmp_path):
    path = write_observations(tmp_path / 'marks.yaml', marks_pixels(30))
    centre = [f'cameras.{n}.principal_point_override:=[640.0, 360.0]' for n in POSITIONS]
    # Node-qualified: the parameter file's node section would override a plain -p.
    process = _start_node(['-p', f'{NODE_NAME}:{FILE}:={path}']
                          + [a for c in centre for a in ('-p', c)])
    h = None
    try:
        import rclpy
        from std_srvs.srv import Trigger
        context = rclpy.Context()
        rclpy.init(context=context)
        h = rclpy.create_node('ctrl_c_client', context=context)
        from diagnostic_msgs.msg import DiagnosticArray
        stored = []
        h.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda msg: stored.extend(int(kv.value) for st in msg.status for kv in st.values
                                      if kv.key == 'observations_stored'), 10)
        client = h.create_client(Trigger, f'/{NODE_NAME}/correct_principal_points')
        assert client.wait_for_service(timeout_sec=HANG_GUARD_S)
        # Ready when the file's marks are in the store (it loads in a worker).
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(h)
        deadline = time.monotonic() + HANG_GUARD_S
        while not (stored and stored[-1] > 0) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        executor.remove_node(h)
        assert stored and stored[-1] > 0, stored
        client.call_async(Trigger.Request())
        time.sleep(0.1)         # the worker is starting
        os.killpg(process.pid, signal.SIGINT)
        os.killpg(process.pid, signal.SIGINT)
        out, _ = process.communicate(timeout=HANG_GUARD_S)
        text = out.decode('utf-8', 'replace')
        assert process.returncode == 0, text
        assert 'correction failed' not in text and 'Traceback' not in text, text
    finally:
        if process.poll() is None:
            process.kill()
        if h is not None:
            h.destroy_node()
            rclpy.try_shutdown(context=context)


def test_a_best_effort_keypoint_publisher_is_reported_on_diagnostics(harness):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2
    assert harness.send_camera_info()
    assert harness.node.status()[0] == DiagnosticStatus.OK
    publisher = harness.client.create_publisher(PointCloud2, 'keypoint_pairs',
                                                qos_profile_sensor_data)
    assert harness.wait_for(lambda: harness.node.unmatched_writers())
    level, message = harness.node.status()
    assert level == DiagnosticStatus.WARN
    assert '/keypoint_pairs: test_client publish(es) best effort' in message
    harness.client.destroy_publisher(publisher)
    assert harness.wait_for(lambda: not harness.node.unmatched_writers())
