# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The demo: ``python -m stereo_normal_ros demo [--output DIR] [--frames N] ...``.

Runs the triangulation node on the shipped default rig (a subprocess, real
rclpy over localhost DDS) against a synthetic rover scene
(:mod:`stereo_normal_ros.tools.scene`): publishes camera info for every camera,
waits until the node reports ``rig_ready``, publishes frames of noisy
keypoint pairs with a few wrong matches, and checks each frame's ``points``
against the truth. Then it publishes reference marks seen by all three
cameras (the top camera's true principal point being off from its camera
info) and calls the node's ``correct_principal_points`` service once.
With every frame it also publishes the same features tracked over all three
cameras (:mod:`stereo_normal_ros.tools.demo_tracks`): the node's drift
monitor has to find the top camera's offset from them before any mark is
used, and after the correction three views are compared with the pair.

It writes into the output folder a rosbag2 bag (mcap) of every input and
output as recorded over DDS, a PNG plot (top and side view, truth and
result) and the node's log, prints a summary and exits 0 when every check
passes, 1 when one fails (saying which) or the node misbehaves. The node
subprocess is always stopped (SIGINT, then killed after a timeout).

Every rclpy process it starts stays on this machine, in a graph of its own:
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a free ``ROS_DOMAIN_ID``
chosen by :func:`~stereo_normal_ros.tools.ros_env.configure_ros_environment`
(never the one the shell exported) are set before rclpy is imported, and
said in the first line. The node runs under a name of this run's own
(``stereo_normal_triangulation_demo_<pid>_<random>``, with the shipped
parameters written for that name into the output folder); the demo fails,
before it publishes a frame and again before it calls the correction
service, if the graph holds any node it did not start, and it only calls
the service of its own node.
"""

import json
import math
import os
import pathlib
import secrets
import shutil
import sys
import time

import numpy as np

from stereo_normal_ros.ros.parameter_file import node_parameters
from stereo_normal_ros.tools.arguments import positive_int
from stereo_normal_ros.tools.demo_tracks import TrackSteps
from stereo_normal_ros.tools.dependencies import require
from stereo_normal_ros.tools.ros_env import (
    configure_ros_environment, default_config_file, domain_note, foreign_participant_ports,
    log_tail, shut_down_client, start_logged, stop_process)
import yaml

DEFAULT_OUTPUT = 'demo_output'
BAG_NAME = 'demo_bag'
PLOT_NAME = 'demo.png'
LOG_NAME = 'node.log'
PARAMS_NAME = 'node_params.yaml'
NODE_NAME = 'stereo_normal_triangulation'

#: The demo ends by itself within this many seconds, pass or fail.
TIME_BUDGET_S = 55.0
_NODE_START_TIMEOUT_S = 20.0
_FRAME_TIMEOUT_S = 5.0
_SERVICE_TIMEOUT_S = 15.0
_NODE_STOP_TIMEOUT_S = 5.0
_CAMERA_INFO_PERIOD_S = 0.1
_N_MARKS = 30
_MARK_NOISE_PX = 0.03

# Checks: the median 3-D error of the valid correct matches may exceed the
# noise model's prediction by this factor (plus a millimetre); the node must
# agree with solution (18) evaluated here on the same float32 pixels to this
# distance; at least this fraction of wrong matches must be rejected and at
# most this fraction of correct ones; the correction must recover the
# injected offsets, modulo the gauge, to this many pixels.
_ERROR_FACTOR = 1.5
_ERROR_SLACK_M = 0.001
_AGREEMENT_M = 0.01
_MIN_WRONG_REJECTED = 0.5
_MAX_CORRECT_REJECTED = 0.1
_CORRECTION_TOLERANCE_PX = 0.5


class DemoError(Exception):
    """An expected failure of the demo (the node did not come up, a call failed)."""


def register(subparsers):
    """Add the ``demo`` command to a sub-parser collection."""
    parser = subparsers.add_parser(
        'demo', help='run the node on a synthetic rover scene and check it',
        description='Start the triangulation node on the default rig, feed it a synthetic '
                    'rover scene over localhost DDS, check points and the principal-point '
                    'correction against the truth, and write a bag and a plot.')
    parser.add_argument('--output', type=pathlib.Path, default=pathlib.Path(DEFAULT_OUTPUT),
                        help=f'output folder (default: ./{DEFAULT_OUTPUT})')
    parser.add_argument('--frames', type=positive_int, default=10,
                        help='frames of keypoint pairs (default: 10)')
    parser.add_argument('--pairs', type=positive_int, default=2000,
                        help='keypoint pairs per frame (default: 2000)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    parser.add_argument('--real', action='store_true',
                        help='instead: the matcher and the triangulation node on a real '
                             'stereo pair with ground truth (Middlebury 2014 Motorcycle)')
    parser.set_defaults(func=_run_chosen)


def _run_chosen(args):
    if args.real:
        from stereo_normal_ros.tools.demo_real import run as run_real
        return run_real(args)
    return run(args)


def _prepare_output(output):
    """Create the output folder; remove a previous demo bag in it."""
    output.mkdir(parents=True, exist_ok=True)
    bag = output / BAG_NAME
    if bag.exists():
        if not (bag / 'metadata.yaml').is_file():
            raise FileExistsError(f'{bag} exists and is not a rosbag2 bag; choose another '
                                  '--output or remove it')
        shutil.rmtree(bag)
    return bag


def run(args):
    """Run the demo with parsed arguments; return the exit code."""
    start = time.monotonic()
    require('rosbags', 'matplotlib', what='the demo')
    configure_ros_environment()
    config = default_config_file()
    output = args.output
    bag_path = _prepare_output(output)
    print(f'demo: {args.frames} frames of {args.pairs} pairs, seed {args.seed}, '
          f'{domain_note()}', flush=True)
    # A name of this run's own: the service the demo calls can only be its node's.
    node_name = f'{NODE_NAME}_demo_{os.getpid()}_{secrets.token_hex(3)}'
    params_path = _write_node_parameters(config, node_name, output / PARAMS_NAME)
    print(f'demo: node parameters {config}, as node /{node_name} ({params_path})',
          flush=True)
    # rclpy and everything that imports it come after the environment is set.
    from stereo_normal_ros.tools.scene import RoverScene
    scene = RoverScene.from_config_file(config, np.random.default_rng(args.seed))
    log_path = output / LOG_NAME
    node_process = _start_node(params_path, log_path, node_name)
    session = None
    try:
        session = _Session(scene, args, bag_path, node_process, log_path, start=start,
                           node_name=node_name)
        failures = session.run()
    except DemoError as exc:
        print(f'demo FAILED: {exc}', file=sys.stderr, flush=True)
        print(f'summary: FAILED after {time.monotonic() - start:.1f} s: {_first_line(exc)}',
              flush=True)
        return 1
    finally:
        try:
            if session is not None:
                session.close()
        finally:
            stopped = stop_process(node_process, _NODE_STOP_TIMEOUT_S)
    if stopped:
        failures.append(f'the node {stopped} (see {log_path})')
    _plot(session, output / PLOT_NAME)
    print(f'demo: wrote {bag_path}, {output / PLOT_NAME} and {log_path}', flush=True)
    elapsed = time.monotonic() - start
    if failures:
        for failure in failures:
            print(f'demo FAILED: {failure}', file=sys.stderr, flush=True)
        print(f'summary: FAILED {len(failures)} check(s) in {elapsed:.1f} s: '
              f'{_first_line(failures[0])}', flush=True)
        return 1
    print(f'summary: PASSED in {elapsed:.1f} s: {session.summary_text()}', flush=True)
    return 0


def _first_line(text):
    return str(text).splitlines()[0] if str(text) else ''


# --------------------------------------------------------------------------
# The node subprocess
# --------------------------------------------------------------------------

def _node_section(config):
    """Return the node's ``ros__parameters`` of a parameter file (``/**`` merged in)."""
    with open(config, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    return node_parameters(document, NODE_NAME, source=str(config))


def _write_node_parameters(config, node_name, path):
    """Write `config`'s node parameters for a node called `node_name`; return `path`."""
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(f'# {config}, for the node of one demo run\n')
        yaml.safe_dump({node_name: {'ros__parameters': _node_section(config)}}, stream,
                       sort_keys=False, default_flow_style=None)
    return path


def _start_node(params_path, log_path, node_name):
    """Start the node as `node_name` on `params_path`, its output going to `log_path`."""
    return start_logged(['-m', 'stereo_normal_ros.ros.triangulation_node', '--ros-args',
                         '-r', f'__node:={node_name}', '--params-file', str(params_path)],
                        log_path)


# --------------------------------------------------------------------------
# Reading the node's points
# --------------------------------------------------------------------------

_POINT_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')


def read_points(msg, names=_POINT_FIELDS):
    """Return the float64 columns ``names`` (x, y, z, disparity, epipolar_error) of a cloud."""
    from stereo_normal_ros.ros.conversions import CloudFormatError, read_float_fields
    try:
        return read_float_fields(msg, names)
    except CloudFormatError as exc:
        raise DemoError(f'cannot read the points: {exc}') from None


# --------------------------------------------------------------------------
# The session: our rclpy node talking to the triangulation node
# --------------------------------------------------------------------------

class _Session:
    """Everything the demo does over rclpy, and what it measured."""

    def __init__(self, scene, args, bag_path, node_process, log_path, *, start, node_name):
        self.scene = scene
        self.node_name = node_name
        self.client_name = f'stereo_normal_demo_{os.getpid()}_{secrets.token_hex(3)}'
        self.args = args
        self.bag_path = bag_path
        self.process = node_process
        self.log_path = log_path
        self.start = start
        self.deadline = start + TIME_BUDGET_S
        self.rng = np.random.default_rng(args.seed + 1)
        self.context = self.node = self.executor = self.recorder = None
        self.frames = []
        self.results = []
        self.triangulation = None
        self.correction = None
        self.tracks = TrackSteps(self)
        self.diagnostics_count = 0
        self.diagnostics_status = None

    def summary_text(self):
        """Return the one-line summary of a completed run."""
        t = self.triangulation
        return (f'{t["frames"]} frames of {t["pairs"] // t["frames"]} pairs, '
                f'{t["valid"]:.1f} % valid, median error {t["median"]:.3f} m (noise model '
                f'{t["predicted"]:.3f} m), {t["wrong_rejected"]:.0f} % of wrong matches '
                f'rejected; principal-point corrections within {self.correction["error"]:.2f} '
                f'px of the injected offsets modulo the gauge' + self.tracks.summary_text())

    def _open(self):
        """Start our rclpy context, node, publishers, subscriptions and the recorder."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import CameraInfo, PointCloud2
        from std_srvs.srv import Trigger
        from stereo_normal_ros.tools.bag import BagRecorder

        scene = self.scene
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(self.client_name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.info_topics = {name: f'/{name}/camera_info' for name in scene.camera_names}
        self.info_pubs = {name: self.node.create_publisher(CameraInfo, topic, reliable)
                          for name, topic in self.info_topics.items()}
        self.pairs_pub = self.node.create_publisher(PointCloud2, '/keypoint_pairs', reliable)
        self.marks_pub = self.node.create_publisher(
            PointCloud2, '/reference_observations', reliable)
        self.points = {}
        self.points_sub = self.node.create_subscription(
            PointCloud2, '/points', self._on_points, QoSProfile(
                depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.diagnostics = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      reliable)
        self.correct_service = f'/{self.node_name}/correct_principal_points'
        self.correct_client = self.node.create_client(Trigger, self.correct_service)
        topics = {topic: CameraInfo for topic in self.info_topics.values()}
        topics.update({'/keypoint_pairs': PointCloud2, '/reference_observations': PointCloud2,
                       '/points': PointCloud2})
        topics.update(self.tracks.create(reliable))
        self.recorder = BagRecorder(self.node, self.bag_path, topics)

    # -- plumbing ----------------------------------------------------------

    def _on_points(self, msg):
        self.points[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg

    def _on_diagnostics(self, msg):
        for status in msg.status:
            # The node names its status after itself (its default or our run's name).
            if status.name.split(':')[-1].strip() in (NODE_NAME, self.node_name):
                self.diagnostics = {value.key: value.value for value in status.values}
                self.diagnostics_status = status
                self.diagnostics_count += 1

    def _publish_camera_info(self):
        from stereo_normal_ros.tools.scene import camera_info_message
        header = self._header()
        for name, publisher in self.info_pubs.items():
            publisher.publish(camera_info_message(self.scene, name, header))

    def _header(self):
        from std_msgs.msg import Header
        return Header(stamp=self.node.get_clock().now().to_msg(), frame_id='')

    def _check_node_alive(self):
        code = self.process.poll()
        if code is not None:
            raise DemoError(f'the node exited with code {code}; its log '
                            f'({self.log_path}) ends with:\n{log_tail(self.log_path, 15)}')

    def _spin_until(self, predicate, timeout_s, what):
        """Spin until `predicate()` holds; raise DemoError naming `what` on timeout."""
        end = min(time.monotonic() + timeout_s, self.deadline)
        while not predicate():
            self._check_node_alive()
            remaining = end - time.monotonic()
            if remaining <= 0.0:
                raise DemoError(f'timed out waiting for {what}; the node log '
                                f'({self.log_path}) ends with:\n{log_tail(self.log_path, 15)}')
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    def _spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))

    def close(self):
        """Finish the bag and shut our rclpy context down (whatever was opened)."""
        try:
            if self.recorder is not None:
                self.recorder.close()
        finally:
            shut_down_client(self.executor, self.node, self.context)

    # -- the demo ----------------------------------------------------------

    def run(self):
        """Run every step; return the list of failed checks (empty: all passed)."""
        self._open()
        self._wait_for_node()
        failures = []
        failures += self._triangulate_frames()
        failures += self.tracks.drift_monitor()
        failures += self._correct_principal_points()
        failures += self.tracks.three_views(self.results)
        self._spin_for(0.2)     # let the recorder take the last messages
        return failures

    def _graph_nodes(self):
        return {f'{namespace.rstrip("/")}/{name}'
                for name, namespace in self.node.get_node_names_and_namespaces()}

    def _check_graph(self, when):
        """Raise DemoError if the domain holds a participant or node this demo did not start."""
        domain = os.environ.get('ROS_DOMAIN_ID')
        # Other processes' DDS sockets on this machine are known at once; the graph
        # knows their nodes only after discovery (and knows other machines' too).
        ports = foreign_participant_ports(domain)
        foreign = sorted(self._graph_nodes() - {f'/{self.client_name}', f'/{self.node_name}'})
        if foreign or ports:
            nodes = f'nodes {", ".join(foreign)}' if foreign else 'no node of its graph yet'
            raise DemoError(f'{when}, ROS_DOMAIN_ID {domain} holds participants this demo did '
                            f'not start ({nodes}; other processes on DDS ports '
                            f'{", ".join(map(str, ports)) or "none"}); it talks to no node but '
                            'its own')

    def _wait_for_node(self):
        self._spin_until(lambda: f'/{self.node_name}' in self._graph_nodes(),
                         _NODE_START_TIMEOUT_S, f'the node /{self.node_name} to join the graph')
        self._check_graph('before the first message')
        self.node.create_timer(_CAMERA_INFO_PERIOD_S, self._publish_camera_info)
        self._spin_until(lambda: self.diagnostics.get('rig_ready') == 'true',
                         _NODE_START_TIMEOUT_S,
                         f'the node to report rig_ready = true on /diagnostics (last: '
                         f'{self.diagnostics.get("rig_ready", "no diagnostics")})')

        def matched():
            # Our publishers reach the node and the recorder; the node's points
            # reach our subscription and the recorder.
            return (self.pairs_pub.get_subscription_count() >= 2
                    and self.marks_pub.get_subscription_count() >= 2
                    and self.points_sub.get_publisher_count() >= 1
                    and self.tracks.matched()
                    and self.recorder.matched_topic_count() == len(self.recorder.counts))

        self._spin_until(matched, 5.0, 'the node to subscribe keypoint_pairs and '
                         'reference_observations and publish points')
        print(f'demo: node up (rig_ready) after {time.monotonic() - self.start:.1f} s',
              flush=True)

    def _triangulate_frames(self):
        from stereo_normal_ros.core.geometry import triangulate
        from stereo_normal_ros.tools.scene import DEFAULT_PIXEL_NOISE_PX, keypoint_pairs_message
        from stereo_normal_ros.tools.scene import optical_frame, simulate_frame

        scene = self.scene
        left, right = scene.triangulation_pair
        centre_left = scene.camera(left).principal_point_px
        centre_right = scene.camera(right).principal_point_px
        print(f'{"frame":>5} {"points":>7} {"valid":>7} {"median err":>11} {"p95 err":>9} '
              f'{"noise model":>11} {"wrong rejected":>15}', flush=True)
        for index in range(self.args.frames):
            frame = simulate_frame(scene, self.rng, self.args.pairs)
            header = self._header()
            msg = keypoint_pairs_message(frame, header, frame_id=optical_frame(left))
            key = (header.stamp.sec, header.stamp.nanosec)
            self.pairs_pub.publish(msg)
            self._spin_until(lambda: key in self.points, _FRAME_TIMEOUT_S,
                             f'points of frame {index + 1}')
            out = self.points.pop(key)
            if out.width * out.height != len(frame):
                raise DemoError(f'frame {index + 1}: {len(frame)} pairs in, '
                                f'{out.width * out.height} points out')
            if out.header.frame_id != scene.base_frame:
                raise DemoError(f'points are in frame {out.header.frame_id!r}, expected '
                                f'{scene.base_frame!r}')
            columns = read_points(out)
            points = columns[:, :3]
            valid = np.all(np.isfinite(points), axis=1)
            correct = ~frame.wrong_match
            good = valid & correct
            errors = np.linalg.norm(points[good] - frame.points_base_m[good], axis=1)
            along, across = scene.predicted_error_m(frame.points_base_m[good],
                                                    DEFAULT_PIXEL_NOISE_PX)
            draws = self.rng.standard_normal((8, errors.size, 3))
            model = np.sqrt((along * draws[..., 0]) ** 2
                            + (across ** 2) * (draws[..., 1] ** 2 + draws[..., 2] ** 2))
            # Solution (18) here, on the very float32 pixels the node received.
            pixels = np.column_stack([frame.uv_left_px, frame.uv_right_px]).astype(np.float32)
            local = triangulate(scene.pair_rig, pixels[:, 0:2] - centre_left,
                                pixels[:, 2:4] - centre_right)
            # The node's limits: epipolar error, and depth B d / δ within its range.
            near, far = scene.depth_limits_m
            scale = scene.pair_rig.baseline * scene.pair_rig.focal_length
            local_valid = (local.valid
                           & (np.abs(local.epipolar_error) <= scene.max_epipolar_error_px)
                           & (local.disparity >= scale / far))
            if near > 0.0:
                local_valid &= local.disparity <= scale / near
            both = valid & local_valid
            result = {
                'count': len(frame), 'valid': int(valid.sum()),
                'errors': errors, 'model': model.ravel(),
                'wrong': int(frame.wrong_match.sum()),
                'wrong_rejected': int((~valid & frame.wrong_match).sum()),
                'correct': int(correct.sum()),
                'correct_rejected': int((~valid & correct).sum()),
                'agreement': float(np.max(np.abs(points[both] - local.points[both]),
                                          initial=0.0)),
                'agreement_count': int(both.sum()),
                'mask_differences': int((valid != local_valid).sum()),
                'points': points, 'valid_mask': valid,
            }
            self.frames.append(frame)
            self.results.append(result)
            print(f'{index + 1:>5} {result["count"]:>7} {100.0 * valid.mean():>6.1f}% '
                  f'{_median(errors):>9.3f} m {_percentile(errors, 95):>7.3f} m '
                  f'{_median(model):>9.3f} m '
                  f'{result["wrong_rejected"]:>8} of {result["wrong"]}', flush=True)
            self.tracks.send_frame(frame, index)
        return self._triangulation_summary()

    def _triangulation_summary(self):
        results = self.results
        errors = np.concatenate([r['errors'] for r in results])
        model = np.concatenate([r['model'] for r in results])
        count = sum(r['count'] for r in results)
        valid = sum(r['valid'] for r in results)
        wrong = sum(r['wrong'] for r in results)
        wrong_rejected = sum(r['wrong_rejected'] for r in results)
        correct = sum(r['correct'] for r in results)
        correct_rejected = sum(r['correct_rejected'] for r in results)
        agreement = max(r['agreement'] for r in results)
        agreement_count = sum(r['agreement_count'] for r in results)
        mask_differences = sum(r['mask_differences'] for r in results)
        median, predicted = _median(errors), _median(model)
        self.triangulation = {'frames': len(results), 'pairs': count,
                              'valid': 100.0 * valid / count, 'median': median,
                              'predicted': predicted,
                              'wrong_rejected': 100.0 * wrong_rejected / max(wrong, 1)}
        print(f'triangulation: {len(results)} frames, {count} pairs, '
              f'{100.0 * valid / count:.1f} % valid; correct matches: median error '
              f'{median:.3f} m, p95 {_percentile(errors, 95):.3f} m (noise model of 0.3 px: '
              f'median {predicted:.3f} m, p95 {_percentile(model, 95):.3f} m)', flush=True)
        print(f'outliers: {wrong_rejected} of {wrong} wrong matches rejected '
              f'({100.0 * wrong_rejected / max(wrong, 1):.0f} %; the others lie on the '
              f'epipolar line), {correct_rejected} of {correct} correct matches rejected '
              f'({100.0 * correct_rejected / max(correct, 1):.1f} %, |epipolar error| > '
              f'{self.scene.max_epipolar_error_px:g} px from noise)', flush=True)
        print(f'node vs solution (18) on the same pixels: max difference {agreement:.2g} m '
              f'over {agreement_count} points, {mask_differences} validity differences',
              flush=True)
        failures = []
        limit = _ERROR_FACTOR * predicted + _ERROR_SLACK_M
        if not median <= limit:
            failures.append(f'median 3-D error {median:.3f} m exceeds {limit:.3f} m '
                            f'({_ERROR_FACTOR} x the noise model + {_ERROR_SLACK_M} m)')
        if not agreement <= _AGREEMENT_M:
            failures.append(f'the node differs from solution (18) by up to {agreement:.3g} m '
                            f'(limit {_AGREEMENT_M} m)')
        total = sum(r['count'] for r in results)
        if mask_differences > 1e-3 * total:
            failures.append(f'the node and solution (18) disagree on the validity of '
                            f'{mask_differences} of {total} pairs (limit 0.1 %)')
        if wrong and wrong_rejected < _MIN_WRONG_REJECTED * wrong:
            failures.append(f'only {wrong_rejected} of {wrong} wrong matches rejected '
                            f'(expected at least {_MIN_WRONG_REJECTED:.0%})')
        if correct_rejected > _MAX_CORRECT_REJECTED * correct:
            failures.append(f'{correct_rejected} of {correct} correct matches rejected '
                            f'(expected at most {_MAX_CORRECT_REJECTED:.0%})')
        return failures

    def _correct_principal_points(self):
        from std_srvs.srv import Trigger
        from stereo_normal_ros.tools.scene import reference_observations_message
        from stereo_normal_ros.tools.scene import simulate_reference_marks

        scene = self.scene
        marks = simulate_reference_marks(scene, self.rng, _N_MARKS, noise_px=_MARK_NOISE_PX)
        before = _int(self.diagnostics.get('observations_stored'))
        self.marks_pub.publish(reference_observations_message(marks, self._header()))
        self._spin_until(
            lambda: _int(self.diagnostics.get('observations_stored')) >= before + len(marks),
            5.0, f'the node to store the {len(marks)} reference observations '
                 f'(diagnostics observations_stored)')
        self._spin_until(lambda: self.correct_client.service_is_ready(), 5.0,
                         'the correct_principal_points service')
        self._check_own_service()
        future = self.correct_client.call_async(Trigger.Request())
        self._spin_until(future.done, _SERVICE_TIMEOUT_S,
                         'the answer of correct_principal_points')
        response = future.result()
        if response is None:
            raise DemoError(f'correct_principal_points failed: {future.exception()}')
        summary, _, report_text = response.message.partition('\n')
        if not response.success:
            raise DemoError(f'correct_principal_points answered success = false: '
                            f'{response.message}')
        try:
            report = json.loads(report_text)
            reported = {name: np.asarray(report['corrections'][name], dtype=np.float64)
                        for name in scene.camera_names}
        except (ValueError, KeyError, TypeError) as exc:
            raise DemoError(f'correct_principal_points answered without a JSON report of '
                            f'the corrections ({exc}): {response.message!r}') from None
        injected = {camera.name: camera.principal_point_error_px for camera in scene.cameras}
        difference = np.concatenate([reported[n] - injected[n] for n in scene.camera_names])
        gauge = scene.gauge_basis()
        modulo_gauge = difference - gauge.T @ (gauge @ difference)
        error = float(np.linalg.norm(modulo_gauge))
        direct = float(np.max(np.abs(difference)))
        self.correction = {'reported': reported, 'injected': injected, 'error': error}

        print(f'principal-point correction: {len(marks)} reference marks seen by '
              f'{len(scene.camera_names)} cameras; the node says: {summary}', flush=True)
        print(f'  {"camera":<8} {"injected (du, dv)":>20} {"corrected by node":>20}', flush=True)
        for name in scene.camera_names:
            print(f'  {name:<8} {_pair_text(injected[name]):>20} '
                  f'{_pair_text(reported[name]):>20}', flush=True)
        print(f'  difference modulo the gauge (common shift and scale of all cameras): '
              f'{error:.3f} px; largest raw difference {direct:.3f} px', flush=True)

        failures = []
        if not error <= _CORRECTION_TOLERANCE_PX:
            failures.append(f'the corrections miss the injected offsets by {error:.3f} px '
                            f'modulo the gauge (limit {_CORRECTION_TOLERANCE_PX} px)')
        failures += self._check_correction_parameters(reported)
        return failures

    def _check_own_service(self):
        """Raise DemoError unless the correction service is our node's, and only its."""
        self._check_graph('before the correction call')
        servers = self.node.count_services(self.correct_service)
        offered = dict(self.node.get_service_names_and_types_by_node(self.node_name, '/'))
        if servers != 1 or self.correct_service not in offered:
            raise DemoError(f'{self.correct_service} has {servers} server(s) and /'
                            f'{self.node_name} offers {sorted(offered) or "nothing"}: the '
                            "demo calls no service but its own node's")

    def _check_correction_parameters(self, reported):
        """Compare the node's principal_point_correction parameters with its report."""
        from rcl_interfaces.msg import ParameterType
        from rcl_interfaces.srv import GetParameters

        names = [f'cameras.{name}.principal_point_correction'
                 for name in self.scene.camera_names]
        client = self.node.create_client(GetParameters, f'/{self.node_name}/get_parameters')
        try:
            self._spin_until(client.service_is_ready, 5.0, 'the node get_parameters service')
            future = client.call_async(GetParameters.Request(names=names))
            self._spin_until(future.done, 5.0, 'the node parameters')
        finally:
            self.node.destroy_client(client)
        values = future.result().values if future.result() is not None else []
        if len(values) != len(names):
            return [f'the node returned {len(values)} values for {len(names)} parameters']
        failures = []
        for name, parameter, value in zip(self.scene.camera_names, names, values):
            if value.type != ParameterType.PARAMETER_DOUBLE_ARRAY:
                failures.append(f'parameter {parameter} is not set to a double array '
                                f'(type {value.type})')
            elif not np.allclose(value.double_array_value, reported[name], atol=1e-9):
                failures.append(f'parameter {parameter} = {list(value.double_array_value)} '
                                f'differs from the reported correction '
                                f'{reported[name].tolist()}')
        if not failures:
            print('  the node parameters cameras.<camera>.principal_point_correction hold '
                  'these corrections', flush=True)
        return failures


def _int(text):
    try:
        return int(text)
    except (TypeError, ValueError):
        return -1


def _median(values):
    return float(np.median(values)) if np.size(values) else math.nan


def _percentile(values, q):
    return float(np.percentile(values, q)) if np.size(values) else math.nan


def _pair_text(pair):
    return f'({pair[0]:+.2f}, {pair[1]:+.2f}) px'


# --------------------------------------------------------------------------
# Plot
# --------------------------------------------------------------------------

def _plot(session, path):
    """Write the top (x-y) and side (x-z) views, truth vs triangulated, as a PNG."""
    from matplotlib.figure import Figure

    truth, result, accepted_wrong = [], [], []
    for frame, r in zip(session.frames, session.results):
        good = r['valid_mask'] & ~frame.wrong_match
        truth.append(frame.points_base_m[good])
        result.append(r['points'][good])
        accepted_wrong.append(r['points'][r['valid_mask'] & frame.wrong_match])
    truth = np.concatenate(truth) if truth else np.empty((0, 3))
    result = np.concatenate(result) if result else np.empty((0, 3))
    accepted_wrong = np.concatenate(accepted_wrong) if accepted_wrong else np.empty((0, 3))
    scene = session.scene
    centres = np.stack([camera.position_m for camera in scene.cameras])

    figure = Figure(figsize=(11, 8), layout='constrained')
    top, side = figure.subplots(2, 1, height_ratios=(2, 1))
    for axes, column, label in ((top, 1, 'y (left) [m]'), (side, 2, 'z (up) [m]')):
        axes.scatter(truth[:, 0], truth[:, column], s=1, c='black', alpha=0.6,
                     label='truth', rasterized=True)
        axes.scatter(result[:, 0], result[:, column], s=1, c='tab:blue', alpha=0.25,
                     label='triangulated by the node', rasterized=True)
        if accepted_wrong.size:
            axes.scatter(accepted_wrong[:, 0], accepted_wrong[:, column], s=8, c='tab:red',
                         marker='x', label='wrong matches the epipolar test cannot see')
        axes.scatter(centres[:, 0], centres[:, column], s=30, c='tab:green', marker='^',
                     label='cameras')
        axes.set_xlim(0.0, 18.0)
        axes.set_xlabel(f'x (forward) [m], {scene.base_frame}')
        axes.set_ylabel(label)
        axes.grid(True, alpha=0.3)
    top.set_ylim(-6.0, 6.0)
    top.set_title(f'Top view: {len(session.results)} frames, {len(truth)} valid correct '
                  'matches (0.3 px noise)')
    top.legend(loc='upper left', markerscale=4, fontsize='small')
    side.set_ylim(-0.5, 2.0)
    side.set_title('Side view (the error grows with the square of the range)')
    figure.savefig(path, dpi=100)
