# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The full pipeline on a real stereo pair, for ``demo --real`` and ``bench-matcher``.

Writes a parameter file for both nodes (the pair's rig: a horizontal base
along the image x axis, optical axis along the base frame's x), starts the
matcher and the triangulation node as subprocesses on it, or both in one
(:mod:`stereo_normal_ros.ros.pipeline_node`), on localhost DDS (see
:mod:`stereo_normal_ros.tools.ros_env`), and drives them from one rclpy
node: camera info of both cameras, images in, ``keypoint_pairs`` and
``points`` out, ``/diagnostics``. Call
:func:`stereo_normal_ros.tools.ros_env.configure_ros_environment` before
using it.
"""

import copy
import time

import numpy as np
from stereo_normal_ros.tools.ros_env import (
    log_tail, node_command, shut_down_client, start_logged, stop_process, wait_for_participant)
import yaml

MATCHER_NAME = 'stereo_keypoint_matcher'
TRIANGULATION_NAME = 'stereo_normal_triangulation'
PIPELINE_NAME = 'stereo_pipeline'
# The executables (ros/executables.py) each node runs as.
_EXECUTABLES = {MATCHER_NAME: 'stereo_matcher_node', TRIANGULATION_NAME: 'triangulation_node'}
_SINGLE_PROCESS_EXECUTABLES = {PIPELINE_NAME: 'stereo_pipeline_node'}
# A node that has not exited this long after SIGINT is killed (a hang guard).
_STOP_TIMEOUT_S = 30.0
# The longest wait for a node's DDS participant before ours is made anyway.
_START_WAIT_S = 60.0
# Warming up, a frame is sent again after this long without points, then
# after twice as long, and so on (re-sending only; never a verdict).
_WARM_UP_RESEND_S = 2.0


class PipelineError(Exception):
    """The pipeline did not come up or did not answer in time."""


def write_parameters(path, calibration, matcher_settings=None):
    """
    Write the parameter file of both nodes for a horizontal pair; return `path`.

    Parameters
    ----------
    path : pathlib.Path
        Where to write.
    calibration : stereo_normal_ros.tools.real_pair.Calibration
        The pair's calibration (only the baseline enters the rig).
    matcher_settings : dict, optional
        Matcher parameters beyond the defaults.

    """
    half = calibration.baseline_m / 2.0
    rig = {'camera_names': ['left', 'right'], 'triangulation_pair': ['left', 'right'],
           'cameras': {'left': {'position': [0.0, half, 0.0]},
                       'right': {'position': [0.0, -half, 0.0]}},
           'optical_axis': [1.0, 0.0, 0.0], 'image_x_axis': [0.0, -1.0, 0.0]}
    # Copies: rcl's parameter-file parser refuses YAML aliases, which shared
    # lists would become.
    matcher = dict(copy.deepcopy(rig), **(matcher_settings or {}))
    triangulation = dict(copy.deepcopy(rig), min_range_m=0.5, max_range_m=100.0,
                         max_epipolar_error_px=1.0)
    path.write_text(yaml.safe_dump({TRIANGULATION_NAME: {'ros__parameters': triangulation},
                                    MATCHER_NAME: {'ros__parameters': matcher}},
                                   sort_keys=False))
    return path


def camera_infos(calibration, width, height):
    """Return ``{camera: CameraInfo}`` of the rectified pair (P from the calibration)."""
    from sensor_msgs.msg import CameraInfo
    infos = {}
    f = calibration.focal_length_px
    for name, centre, tx in (('left', calibration.principal_point_left_px, 0.0),
                             ('right', calibration.principal_point_right_px,
                              calibration.baseline_m)):
        msg = CameraInfo(width=width, height=height, distortion_model='plumb_bob')
        msg.header.frame_id = f'{name}_optical'
        msg.k = [f, 0.0, centre[0], 0.0, f, centre[1], 0.0, 0.0, 1.0]
        msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        msg.p = [f, 0.0, centre[0], -f * tx, 0.0, f, centre[1], 0.0, 0.0, 0.0, 1.0, 0.0]
        msg.d = [0.0] * 5
        infos[name] = msg
    return infos


class Pipeline:
    """
    Both nodes as subprocesses and a client node talking to them.

    ``single_process``: both nodes in one subprocess (``stereo_pipeline_node``)
    instead of one each. ``deadline`` (``time.monotonic()``), when given,
    ends every wait, with or without a timeout of its own; ``deadline_note``
    says what it is in the error (``'demo --timeout 120'``). ``step``, when
    set, names the step under way in the error.
    """

    def __init__(self, parameters_file, log_folder, infos, single_process=False, *,
                 deadline=None, deadline_note='the deadline'):
        self.processes = {}
        self.logs = {}
        self.deadline = deadline
        self.deadline_note = deadline_note
        self.step = ''
        self.started = time.monotonic()
        self.context = self.node = self.executor = None
        try:
            self._start(parameters_file, log_folder, infos,
                        _SINGLE_PROCESS_EXECUTABLES if single_process else _EXECUTABLES)
        except BaseException:
            # Whatever did start (a node process, the client) is stopped again.
            self.close()
            raise

    def _start(self, parameters_file, log_folder, infos, executables):
        for name, executable in executables.items():
            self.logs[name] = log_folder / f'{name}.log'
            self.processes[name] = start_logged(
                [*node_command(executable), '--ros-args', '--params-file', str(parameters_file)],
                self.logs[name])
        # Our participant after the nodes' (a wait_for_participant: seconds less
        # discovery); a node that exits or hangs is found out by the waits after.
        for process in self.processes.values():
            limit = _START_WAIT_S if self.deadline is None else self.deadline - time.monotonic()
            wait_for_participant(process, max(0.0, min(_START_WAIT_S, limit)))
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('stereo_pipeline_client', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.infos = infos
        self.info_pubs = {name: self.node.create_publisher(CameraInfo, f'/{name}/camera_info',
                                                           reliable) for name in infos}
        self.image_pubs = {name: self.node.create_publisher(Image, f'/{name}/image_rect',
                                                            reliable) for name in infos}
        self.received = {'/keypoint_pairs': {}, '/points': {}}
        self.arrival = {'/keypoint_pairs': {}, '/points': {}}
        deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.subs = [self.node.create_subscription(
            PointCloud2, topic, lambda msg, topic=topic: self._on(topic, msg), deep)
            for topic in self.received]
        self.diagnostics = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      reliable)
        self.node.create_timer(0.1, self._publish_infos)

    def _on(self, topic, msg):
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self.arrival[topic][key] = time.perf_counter()
        self.received[topic][key] = msg

    def _on_diagnostics(self, msg):
        for status in msg.status:
            name = status.name.split(':')[-1].strip()
            self.diagnostics[name] = {value.key: value.value for value in status.values}

    def _publish_infos(self):
        stamp = self.node.get_clock().now().to_msg()
        for name, msg in self.infos.items():
            msg.header.stamp = stamp
            self.info_pubs[name].publish(msg)

    def _check_alive(self):
        for name, process in self.processes.items():
            if process.poll() is not None:
                raise PipelineError(f'{name} exited with code {process.returncode}:\n'
                                    + log_tail(self.logs[name]))

    def log_tails(self, lines=6):
        """Return the last lines of both nodes' logs, indented."""
        return '\n'.join(f'  {name}:\n' + log_tail(path, lines)
                         for name, path in self.logs.items())

    def spin_until(self, predicate, timeout_s, what):
        """
        Spin until `predicate()`; raise PipelineError naming `what` on timeout.

        ``timeout_s`` None: until the pipeline's deadline only.
        """
        start = time.monotonic()
        end = start + timeout_s if timeout_s is not None else float('inf')
        by_deadline = self.deadline is not None and self.deadline < end
        end = min(end, self.deadline) if self.deadline is not None else end
        if end == float('inf'):
            raise ValueError('spin_until needs a timeout or the pipeline a deadline')
        while not predicate():
            self._check_alive()
            if time.monotonic() > end:
                step = f'{self.step}: ' if self.step else ''
                limit = (f'{time.monotonic() - self.started:.1f} s after the start; '
                         f'{self.deadline_note}' if by_deadline else
                         f'after {time.monotonic() - start:.1f} s')
                raise PipelineError(f'{step}timed out waiting for {what} ({limit}); '
                                    f"the nodes' logs end with:\n{self.log_tails()}")
            self.executor.spin_once(timeout_sec=0.01)

    def wait_ready(self, timeout_s=30.0):
        """Wait until the triangulation node has its rig and every topic is matched."""
        self.spin_until(
            lambda: self.diagnostics.get(TRIANGULATION_NAME, {}).get('rig_ready') == 'true',
            timeout_s, 'the triangulation node to report rig_ready')
        self.spin_until(lambda: all(p.get_subscription_count() >= 1
                                    for p in self.image_pubs.values())
                        and all(s.get_publisher_count() >= 1 for s in self.subs),
                        timeout_s, 'the matcher to subscribe the images')

    def warm_up(self, images, timeout_s=30.0):
        """
        Send frames until one comes back as points; return how many were sent.

        The matcher's ``keypoint_pairs`` publisher may not be matched with the
        triangulation node yet when the images first arrive (discovery runs in
        the background): those first pairs are not received by anyone. So a
        frame is sent again after a while without points (then after twice as
        long, and so on), and the first frame of any back ends the warm-up;
        ``timeout_s`` (None: the deadline only) bounds it all. The stamps are
        1, 2, ... ns.
        """
        end = time.monotonic() + timeout_s if timeout_s is not None else None
        sent = []
        resend = _WARM_UP_RESEND_S

        def back():
            return any(key in self.received['/points'] for key in sent)
        while not back():
            sent.append(self._publish_images(images, len(sent) + 1)[0])
            resend_at = time.monotonic() + resend
            self.spin_until(lambda: back() or time.monotonic() >= resend_at,
                            None if end is None else max(0.0, end - time.monotonic()),
                            f'the points of any of the {len(sent)} frames sent to warm up')
            resend *= 2.0
        for key in sent:
            for topic in self.received:
                self.received[topic].pop(key, None)
                self.arrival[topic].pop(key, None)
        return len(sent)

    def _publish_images(self, images, stamp_ns):
        """Publish one frame of image messages stamped ``stamp_ns``; return (key, time)."""
        from stereo_normal_ros.ros.images import array_to_image
        key = divmod(int(stamp_ns), 10 ** 9)
        messages = {}
        for name, image in images.items():
            if isinstance(image, np.ndarray):
                image = array_to_image(image, 'rgb8' if image.ndim == 3 else 'mono8')
                image.header.frame_id = f'{name}_optical'
            image.header.stamp.sec, image.header.stamp.nanosec = key
            messages[name] = image
        started = time.perf_counter()
        for name, msg in messages.items():
            self.image_pubs[name].publish(msg)
        return key, started

    def send(self, images, stamp_ns, timeout_s=10.0):
        """
        Publish one frame of image messages; return (pairs, points, latency_s).

        ``images`` maps cameras to arrays (rgb8 or mono8) or Image messages
        (their stamps are set here). The latency runs from the first publish
        to the arrival of ``points``; `last_pairs_latency_s` keeps the time to
        the arrival of ``keypoint_pairs``. ``timeout_s`` None: until the
        pipeline's deadline.
        """
        key, started = self._publish_images(images, stamp_ns)
        self.spin_until(lambda: key in self.received['/points'], timeout_s,
                        f'the points of the frame stamped {key[0]}.{key[1]:09d}')
        self.spin_until(lambda: key in self.received['/keypoint_pairs'], timeout_s,
                        'its keypoint pairs')
        latency = self.arrival['/points'][key] - started
        self.last_pairs_latency_s = self.arrival['/keypoint_pairs'].pop(key) - started
        self.arrival['/points'].pop(key)
        return (self.received['/keypoint_pairs'].pop(key), self.received['/points'].pop(key),
                latency)

    def close(self):
        """Shut the client down and stop both nodes; return what went wrong stopping them."""
        try:
            shut_down_client(self.executor, self.node, self.context)
        finally:
            problems = []
            for name, process in self.processes.items():
                stopped = stop_process(process, _STOP_TIMEOUT_S)
                if stopped:
                    problems.append(f'{name} {stopped}')
        return problems


def read_fields(msg, names):
    """Return the named fields of a cloud as (N, k) float64; PipelineError if unreadable."""
    from stereo_normal_ros.ros.pointcloud import CloudFormatError, read_float_fields
    try:
        return read_float_fields(msg, names)
    except CloudFormatError as exc:
        raise PipelineError(f'cannot read {", ".join(names)}: {exc}') from None
