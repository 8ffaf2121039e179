# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The demo end to end (the real node over localhost DDS), and its failure paths."""

import argparse
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import pytest
from stereo_normal_ros.tools import demo
from stereo_normal_ros.tools import ros_env
from stereo_normal_ros.tools.bag import bag_topics
from stereo_normal_ros.tools.bag import read_bag
from waiting import HANG_GUARD_S, NODE_ACTIVE_LINE, wait_until

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[2]
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def _environment():
    environment = dict(os.environ)
    environment['PYTHONPATH'] = os.pathsep.join(
        [str(PACKAGE_ROOT)] + [p for p in environment.get('PYTHONPATH', '').split(os.pathsep)
                               if p])
    return environment


def _run_demo(cwd, *arguments, env=None):
    # The demo's own deadline is the hang guard; the subprocess's is only a
    # second line (the demo stops its node after its deadline).
    return subprocess.run([sys.executable, '-m', 'stereo_normal_ros', 'demo', *arguments,
                           '--timeout', str(HANG_GUARD_S)],
                          cwd=cwd, env=env or _environment(), capture_output=True, text=True,
                          timeout=2 * HANG_GUARD_S)


def test_demo_runs_end_to_end_and_writes_bag_and_plot(tmp_path):
    output = tmp_path / 'out'
    result = _run_demo(tmp_path, '--output', str(output), '--frames', '3', '--pairs', '600',
                       '--seed', '4')
    text = result.stdout + result.stderr
    assert result.returncode == 0, text
    assert 'Traceback' not in text
    lines = result.stdout.splitlines()
    rows = [line.split() for line in lines if line.split()[:1] in (['1'], ['2'], ['3'])]
    assert [row[:2] for row in rows] == [['1', '600'], ['2', '600'], ['3', '600']]
    assert any(line.startswith('triangulation: 3 frames, 1800 pairs') for line in lines)
    assert any(line.startswith('outliers: ') for line in lines)
    assert any(line.startswith('node vs solution (18) on the same pixels') for line in lines)
    assert any(line.startswith('principal-point correction: 30 reference marks') for line in lines)
    top = [line.split() for line in lines if line.strip().startswith('top ')]
    assert top and top[0][1:3] == ['(+3.00,', '-2.00)']
    # The drift monitor, from ordinary tracks before any mark, then three views.
    [drift] = [line for line in lines if line.startswith('drift monitor (ordinary tracks')]
    assert 'principal point drift: top off by (+3.0' in drift or \
        'principal point drift: top off by (+2.9' in drift
    assert len(top) == 2 and abs(float(top[0][4].strip('(,')) - 3.0) < 0.2   # drift table
    assert any(line.startswith('  difference modulo the gauge: ') and line.endswith('WARN')
               for line in lines)
    assert any(line.startswith('three views vs the pair on the same features') for line in lines)
    assert lines[-1].startswith('summary: PASSED')

    bag = output / demo.BAG_NAME
    topics = bag_topics(bag)
    assert topics['/keypoint_pairs'] == ('sensor_msgs/msg/PointCloud2', 3)
    assert topics['/points'] == ('sensor_msgs/msg/PointCloud2', 3)
    assert topics['/reference_observations'] == ('sensor_msgs/msg/PointCloud2', 1)
    # Tracks of every frame, before and after the correction, and their points.
    assert topics['/keypoint_tracks'] == ('sensor_msgs/msg/PointCloud2', 6)
    assert topics['/track_points'] == ('sensor_msgs/msg/PointCloud2', 6)
    for camera in ('left', 'right', 'top'):
        msgtype, count = topics[f'/{camera}/camera_info']
        assert msgtype == 'sensor_msgs/msg/CameraInfo' and count >= 1
    records = read_bag(bag, topics=['/keypoint_pairs', '/points'])
    assert [r.topic for r in records] == ['/keypoint_pairs', '/points'] * 3

    png = output / demo.PLOT_NAME
    assert png.read_bytes()[:8] == PNG_SIGNATURE and png.stat().st_size > 10_000
    assert 'stereo_normal_triangulation' in (output / demo.LOG_NAME).read_text()


def test_demo_rejects_a_bad_frame_count(tmp_path):
    result = _run_demo(tmp_path, '--frames', '0')
    assert result.returncode == 2
    assert 'must be a positive integer' in result.stderr
    assert not (tmp_path / demo.DEFAULT_OUTPUT).exists()


@pytest.mark.parametrize('timeout', ['0', '-3', 'soon', 'inf'])
def test_demo_rejects_a_bad_timeout(tmp_path, timeout):
    result = subprocess.run([sys.executable, '-m', 'stereo_normal_ros', 'demo', '--timeout',
                             timeout], cwd=tmp_path, env=_environment(), capture_output=True,
                            text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 2
    assert f'--timeout: must be a number > 0, got {timeout!r}' in result.stderr
    assert 'Traceback' not in result.stderr
    assert not (tmp_path / demo.DEFAULT_OUTPUT).exists()


def test_demo_help_documents_the_timeout():
    result = subprocess.run([sys.executable, '-m', 'stereo_normal_ros', 'demo', '--help'],
                            env=_environment(), capture_output=True, text=True,
                            timeout=HANG_GUARD_S)
    assert result.returncode == 0
    text = ' '.join(result.stdout.split())
    assert '--timeout S' in text
    assert f'(default: {demo.DEFAULT_TIMEOUT_S:g})' in text


def _sigint_default():
    """
    Give a node's stand-in SIGINT's default action before it starts.

    The node ends on SIGINT at any instant; a stand-in started while the suite
    itself has SIGINT ignored (a background job of a shell) would inherit
    that, and the stop would wait for its kill.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _fake_node(monkeypatch, code):
    """Make the demo start `code` instead of the node; return the started processes."""
    started = []

    def start(params_path, log_path, node_name):
        with open(log_path, 'wb') as log:
            started.append(subprocess.Popen([sys.executable, '-c', code], stdout=log,
                                            stderr=subprocess.STDOUT,
                                            preexec_fn=_sigint_default))
        return started[-1]

    monkeypatch.setattr(demo, '_start_node', start)
    return started


def _args(output, timeout=HANG_GUARD_S):
    return argparse.Namespace(output=output, frames=1, pairs=100, seed=0, timeout=timeout)


def test_demo_fails_clearly_when_the_node_exits(tmp_path, monkeypatch, capsys):
    started = _fake_node(monkeypatch, 'import sys; print("cannot start"); sys.exit(3)')
    assert demo.run(_args(tmp_path / 'out')) == 1
    err = capsys.readouterr().err
    assert 'demo FAILED: the node exited with code 3' in err
    assert 'cannot start' in err
    assert started[0].poll() == 3


def test_demo_stops_a_node_that_never_gets_ready(tmp_path, monkeypatch, capsys):
    started = _fake_node(monkeypatch, 'import time\nwhile True: time.sleep(0.1)')
    # A node that never joins the graph: the demo's deadline ends the wait.
    assert demo.run(_args(tmp_path / 'out', timeout=1.5)) == 1
    captured = capsys.readouterr()
    err = captured.err
    assert 'demo FAILED: starting the node: timed out waiting for the node ' \
        '/stereo_normal_triangulation_demo_' in err
    assert 'to join the graph (' in err and 's after the start; demo --timeout 1.5)' in err
    assert 'Traceback' not in err
    assert 'summary: FAILED after ' in captured.out
    assert started[0].poll() is not None, 'the node subprocess was left running'


def test_demo_refuses_to_replace_a_folder_that_is_not_a_bag(tmp_path):
    (tmp_path / 'out' / demo.BAG_NAME).mkdir(parents=True)
    with pytest.raises(FileExistsError, match='not a rosbag2 bag'):
        demo.run(_args(tmp_path / 'out'))


def test_demo_real_runs_the_pipeline_on_the_real_pair(tmp_path):
    output = tmp_path / 'real'
    result = subprocess.run(
        [sys.executable, '-m', 'stereo_normal_ros', 'demo', '--real', '--output', str(output),
         '--timeout', str(HANG_GUARD_S)],
        cwd=tmp_path, env=_environment(), capture_output=True, text=True,
        timeout=2 * HANG_GUARD_S)
    text = result.stdout + result.stderr
    assert result.returncode == 0, text
    assert 'Traceback' not in text
    lines = result.stdout.splitlines()
    assert lines[0].startswith('demo --real: Middlebury 2014 Motorcycle (741x500')
    assert any(line.startswith('ground truth: ') for line in lines)
    # The default detector finds features in the left image only and says so.
    assert any(line.startswith('matcher: ') and 'left features, searched along the right rows'
               in line for line in lines), text
    assert any(line.startswith('depth of correct matches vs ground truth: median relative '
                               'error') for line in lines)
    assert lines[-1].startswith('summary: PASSED')
    png = output / 'real.png'
    assert png.read_bytes()[:8] == PNG_SIGNATURE and png.stat().st_size > 100_000
    assert 'stereo_keypoint_matcher' in (output / 'stereo_keypoint_matcher.log').read_text()
    assert (output / 'real_pipeline.yaml').is_file()


def _wait(predicate, executor, timeout_s=HANG_GUARD_S):
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def test_the_demo_runs_in_a_free_domain_and_leaves_a_live_node_alone(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient

    # A live node (the real one, default name) in the domain the shell exports.
    domain = os.environ['ROS_DOMAIN_ID']
    with open(tmp_path / 'live.log', 'wb') as log:
        live = subprocess.Popen(
            [sys.executable, '-m', 'stereo_normal_ros.ros.triangulation_node', '--ros-args',
             '--params-file', str(ros_env.default_config_file())],
            stdout=log, stderr=subprocess.STDOUT, env=ros_env.child_environment())
    # The probe's participant after the node's (waiting.NODE_ACTIVE_LINE says why).
    try:
        wait_until(lambda: NODE_ACTIVE_LINE in (tmp_path / 'live.log').read_text(),
                   'the live node to be active', process=live)
    except AssertionError:
        ros_env.stop_process(live, 10.0)
        raise
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node('live_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    try:
        assert _wait(lambda: 'stereo_normal_triangulation' in probe.get_node_names(), executor)

        # Forced into that domain (as if a parent tool had chosen it), the demo sees
        # nodes it did not start and fails before it publishes or calls anything.
        env = dict(_environment(), ROS_DOMAIN_ID=domain)
        env[ros_env.INHERITED_DOMAIN_VARIABLE] = domain
        forced = _run_demo(tmp_path, '--output', str(tmp_path / 'forced'), '--frames', '1',
                           '--pairs', '100', env=env)
        assert forced.returncode == 1, forced.stdout + forced.stderr
        assert f'before the first message, ROS_DOMAIN_ID {domain} holds participants this ' \
            'demo did not start (' in forced.stderr
        assert 'summary: FAILED' in forced.stdout and 'PASSED' not in forced.stdout

        # With the live node's domain exported, the demo chooses another one and passes.
        result = _run_demo(tmp_path, '--output', str(tmp_path / 'out'), '--frames', '2',
                           '--pairs', '300', env=dict(_environment(), ROS_DOMAIN_ID=domain))
        assert result.returncode == 0, result.stdout + result.stderr
        first = result.stdout.splitlines()[0]
        assert f'(a free domain of its own; the exported ROS_DOMAIN_ID {domain} is not ' \
               'used), localhost only' in first
        chosen = int(re.search(r'ROS_DOMAIN_ID (\d+) \(', first).group(1))
        assert chosen != int(domain) and chosen in ros_env.DOMAIN_IDS
        assert result.stdout.splitlines()[-1].startswith('summary: PASSED')

        # The live node was never touched: its correction is still zero.
        parameters = AsyncParameterClient(probe, 'stereo_normal_triangulation')
        assert parameters.wait_for_services(timeout_sec=HANG_GUARD_S)
        future = parameters.get_parameters(['cameras.top.principal_point_correction',
                                            'cameras.left.principal_point_correction'])
        assert _wait(future.done, executor)
        values = [list(v.double_array_value) for v in future.result().values]
        assert values == [[0.0, 0.0], [0.0, 0.0]]
        assert live.poll() is None
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
        assert ros_env.stop_process(live, 10.0) == ''


def test_a_pipeline_that_fails_half_way_up_stops_the_node_it_started(tmp_path, monkeypatch):
    from stereo_normal_ros.tools import real_pipeline

    started = []
    real_popen = subprocess.Popen

    def popen(command, **kwargs):
        if started:
            raise OSError('no second process today')
        # A stand-in for the first node that would otherwise outlive the failure.
        started.append(real_popen([sys.executable, '-c', 'import time; time.sleep(60)'],
                                  preexec_fn=_sigint_default, **kwargs))
        return started[-1]
    monkeypatch.setattr(subprocess, 'Popen', popen)
    with pytest.raises(OSError, match='no second process'):
        real_pipeline.Pipeline(tmp_path / 'unused.yaml', tmp_path, {})
    assert len(started) == 1
    assert started[0].poll() is not None, 'the first process was left running'
