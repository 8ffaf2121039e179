# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The demo's session: its rclpy node talking to the triangulation node, and what it measured.

:class:`DemoSession` opens an rclpy context of its own, publishes camera
info, keypoint pairs and reference marks of the synthetic scene, records
everything into a bag, waits for the node's ``points`` and compares them
with the truth and with solution (18), then calls the node's
``correct_principal_points`` service and checks its answer. The tracks
part is :class:`~stereo_normal_ros.tools.demo_tracks.TrackSteps`; the
command, the node subprocess and the summary are
:mod:`stereo_normal_ros.tools.demo`. rclpy is imported only once a session
opens (after the ROS environment is set).

Every step waits for its condition (a node in the graph, a message, an
answer) for as long as it takes, up to the demo's one deadline (``--timeout``
after its start); a wait still open then raises
:class:`~stereo_normal_ros.tools.demo_report.DemoError` naming the step and
what it waited for.
"""

import argparse
from collections import Counter
import json
import os
import pathlib
import secrets
import subprocess
import time
from typing import Any, Callable, Dict, List, Tuple, TYPE_CHECKING

import numpy as np

from stereo_normal_ros.tools.demo_report import DemoError, median, pair_text, percentile
from stereo_normal_ros.tools.demo_report import read_points
from stereo_normal_ros.tools.demo_tracks import TrackSteps
from stereo_normal_ros.tools.ros_env import foreign_participant_ports, log_tail
from stereo_normal_ros.tools.ros_env import shut_down_client, wait_for_participant
from stereo_normal_ros.tools.scene import KeypointFrame, NODE_NAME, RoverScene

if TYPE_CHECKING:
    from std_msgs.msg import Header

__all__ = ['DemoSession']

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


class DemoSession:
    """
    Everything the demo does over rclpy, and what it measured.

    Parameters
    ----------
    scene : RoverScene
        The synthetic rig and terrain.
    args : argparse.Namespace
        The demo's arguments (``frames``, ``pairs``, ``seed``).
    bag_path : pathlib.Path
        Where the recorder writes the bag.
    node_process : subprocess.Popen
        The triangulation node.
    log_path : pathlib.Path
        The node's log (quoted when it misbehaves).
    start : float
        ``time.monotonic()`` when the demo started.
    timeout_s : float
        Every wait ends by ``start + timeout_s`` (the demo's ``--timeout``).
    node_name : str
        The node's name in the graph (without the leading slash).

    Attributes
    ----------
    step : str
        The step under way, for a failure message.

    """

    def __init__(self, scene: RoverScene, args: argparse.Namespace, bag_path: pathlib.Path,
                 node_process: subprocess.Popen, log_path: pathlib.Path, *, start: float,
                 timeout_s: float, node_name: str) -> None:
        self.scene = scene
        self.node_name = node_name
        self.client_name = f'stereo_normal_demo_{os.getpid()}_{secrets.token_hex(3)}'
        self.args = args
        self.bag_path = bag_path
        self.process = node_process
        self.log_path = log_path
        self.start = start
        self.timeout_s = timeout_s
        self.deadline = start + timeout_s
        self.step = 'starting'
        # Messages this session published or received, per topic (the bag must hold them).
        self.traffic: Counter = Counter()
        self.rng = np.random.default_rng(args.seed + 1)
        # rclpy's context, node and executor and the recorder, once opened.
        self.context: Any = None
        self.node: Any = None
        self.executor: Any = None
        self.recorder: Any = None
        self.frames: List[KeypointFrame] = []
        self.results: List[Dict[str, Any]] = []
        # The figures of the triangulation and the correction, once measured.
        self.triangulation: Any = None
        self.correction: Any = None
        self.tracks = TrackSteps(self)
        self.diagnostics_count = 0
        self.diagnostics_status: Any = None

    def summary_text(self) -> str:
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
        from stereo_normal_ros.tools.bag_live import BagRecorder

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
        self.points: Dict[Tuple[int, int], PointCloud2] = {}
        self.points_sub = self.node.create_subscription(
            PointCloud2, '/points', self._on_points, QoSProfile(
                depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.diagnostics: Dict[str, str] = {}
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
        self.traffic['/points'] += 1
        self.points[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg

    def _on_diagnostics(self, msg):
        for status in msg.status:
            # The node names its status after itself (its default or our run's name).
            if status.name.split(':')[-1].strip() in (NODE_NAME, self.node_name):
                self.diagnostics = {value.key: value.value for value in status.values}
                self.diagnostics_status = status
                self.diagnostics_count += 1

    def _publish_camera_info(self):
        from stereo_normal_ros.tools.scene_messages import camera_info_message
        header = self.header()
        for name, publisher in self.info_pubs.items():
            publisher.publish(camera_info_message(self.scene, name, header))

    def header(self) -> 'Header':
        """Return a header stamped now by our node's clock, with no frame."""
        from std_msgs.msg import Header
        return Header(stamp=self.node.get_clock().now().to_msg(), frame_id='')

    def _check_node_alive(self):
        code = self.process.poll()
        if code is not None:
            raise DemoError(f'the node exited with code {code}; its log '
                            f'({self.log_path}) ends with:\n{log_tail(self.log_path, 15)}')

    def spin_until(self, predicate: Callable[[], bool], what: str) -> None:
        """Spin until `predicate()` holds; at the deadline raise DemoError (the step, `what`)."""
        while not predicate():
            self._check_node_alive()
            remaining = self.deadline - time.monotonic()
            if remaining <= 0.0:
                elapsed = time.monotonic() - self.start
                raise DemoError(
                    f'{self.step}: timed out waiting for {what} ({elapsed:.1f} s after the '
                    f'start; demo --timeout {self.timeout_s:g}); the node log '
                    f'({self.log_path}) ends with:\n{log_tail(self.log_path, 15)}')
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    def publish(self, publisher: Any, topic: str, msg: Any) -> None:
        """Publish `msg` on `topic` with `publisher`, counted for the bag check."""
        publisher.publish(msg)
        self.traffic[topic] += 1

    def _wait_for_recorder(self):
        """Wait until the bag holds every message this session published or received."""
        # Camera info goes on being published: at least one of each.
        expected = dict(self.traffic, **dict.fromkeys(self.info_topics.values(), 1))

        def recorded():
            return all(self.recorder.counts.get(topic, 0) >= count
                       for topic, count in expected.items())
        counts = ', '.join(f'{topic} {count}' for topic, count in sorted(expected.items()))
        self.spin_until(recorded, f'the recorder to take every message sent and received '
                                  f'({counts})')

    def close(self) -> None:
        """Finish the bag and shut our rclpy context down (whatever was opened)."""
        try:
            if self.recorder is not None:
                self.recorder.close()
        finally:
            shut_down_client(self.executor, self.node, self.context)

    # -- the demo ----------------------------------------------------------

    def run(self) -> List[str]:
        """Run every step; return the list of failed checks (empty: all passed)."""
        # Our participant after the node's (see wait_for_participant: seconds
        # less discovery); a node that exits or hangs is found out after.
        self.step = 'starting the node'
        wait_for_participant(self.process, max(0.0, self.deadline - time.monotonic()))
        self._open()
        self._wait_for_node()
        failures = []
        failures += self._triangulate_frames()
        failures += self.tracks.drift_monitor()
        failures += self._correct_principal_points()
        failures += self.tracks.three_views(self.results)
        self.step = 'finishing the bag'
        self._wait_for_recorder()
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
        self.step = 'starting the node'
        self.spin_until(lambda: f'/{self.node_name}' in self._graph_nodes(),
                        f'the node /{self.node_name} to join the graph')
        self._check_graph('before the first message')
        self.node.create_timer(_CAMERA_INFO_PERIOD_S, self._publish_camera_info)
        self.spin_until(lambda: self.diagnostics.get('rig_ready') == 'true',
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

        self.spin_until(matched, 'the node to subscribe keypoint_pairs and '
                        'reference_observations and publish points')
        print(f'demo: node up (rig_ready) after {time.monotonic() - self.start:.1f} s',
              flush=True)

    def _triangulate_frames(self):
        from stereo_normal_ros.core.geometry import triangulate
        from stereo_normal_ros.tools.scene import DEFAULT_PIXEL_NOISE_PX, simulate_frame
        from stereo_normal_ros.tools.scene_messages import keypoint_pairs_message, optical_frame

        scene = self.scene
        left, right = scene.triangulation_pair
        centre_left = scene.camera(left).principal_point_px
        centre_right = scene.camera(right).principal_point_px
        print(f'{"frame":>5} {"points":>7} {"valid":>7} {"median err":>11} {"p95 err":>9} '
              f'{"noise model":>11} {"wrong rejected":>15}', flush=True)
        for index in range(self.args.frames):
            self.step = f'triangulating frame {index + 1} of {self.args.frames}'
            frame = simulate_frame(scene, self.rng, self.args.pairs)
            header = self.header()
            msg = keypoint_pairs_message(frame, header, frame_id=optical_frame(left))
            key = (header.stamp.sec, header.stamp.nanosec)
            self.publish(self.pairs_pub, '/keypoint_pairs', msg)
            self.spin_until(lambda: key in self.points, f'points of frame {index + 1}')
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
                  f'{median(errors):>9.3f} m {percentile(errors, 95):>7.3f} m '
                  f'{median(model):>9.3f} m '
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
        median_error, predicted = median(errors), median(model)
        self.triangulation = {'frames': len(results), 'pairs': count,
                              'valid': 100.0 * valid / count, 'median': median_error,
                              'predicted': predicted,
                              'wrong_rejected': 100.0 * wrong_rejected / max(wrong, 1)}
        print(f'triangulation: {len(results)} frames, {count} pairs, '
              f'{100.0 * valid / count:.1f} % valid; correct matches: median error '
              f'{median_error:.3f} m, p95 {percentile(errors, 95):.3f} m (noise model of 0.3 px: '
              f'median {predicted:.3f} m, p95 {percentile(model, 95):.3f} m)', flush=True)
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
        if not median_error <= limit:
            failures.append(f'median 3-D error {median_error:.3f} m exceeds {limit:.3f} m '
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
        from stereo_normal_ros.tools.scene import simulate_reference_marks
        from stereo_normal_ros.tools.scene_messages import reference_observations_message

        scene = self.scene
        self.step = 'principal-point correction'
        marks = simulate_reference_marks(scene, self.rng, _N_MARKS, noise_px=_MARK_NOISE_PX)
        before = _int(self.diagnostics.get('observations_stored'))
        self.publish(self.marks_pub, '/reference_observations',
                     reference_observations_message(marks, self.header()))
        self.spin_until(
            lambda: _int(self.diagnostics.get('observations_stored')) >= before + len(marks),
            f'the node to store the {len(marks)} reference observations '
            f'(diagnostics observations_stored)')
        self.spin_until(lambda: self.correct_client.service_is_ready(),
                        'the correct_principal_points service')
        self._check_own_service()
        future = self.correct_client.call_async(Trigger.Request())
        self.spin_until(future.done, 'the answer of correct_principal_points')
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
            print(f'  {name:<8} {pair_text(injected[name]):>20} '
                  f'{pair_text(reported[name]):>20}', flush=True)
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
            self.spin_until(client.service_is_ready, 'the node get_parameters service')
            future = client.call_async(GetParameters.Request(names=names))
            self.spin_until(future.done, 'the node parameters')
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
