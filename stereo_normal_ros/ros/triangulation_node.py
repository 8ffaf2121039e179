# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node: keypoint pairs in, PointCloud2 points out.

Node ``stereo_normal_triangulation``. Subscribes ``<camera>/camera_info``
(sensor-data QoS) for every camera of the rig, ``keypoint_pairs``,
``keypoint_tracks`` and ``reference_observations`` (reliable); publishes
``points``, ``track_points`` and ``/diagnostics``; serves
``~/correct_principal_points`` and ``~/clear_observations`` (std_srvs/Trigger).
A managed node (:class:`~stereo_normal_ros.ros.node_base.NodeShell`):
``configure`` builds the handlers, publishers, subscriptions and services
below; only while ``active`` are pairs, tracks and reference observations
answered (camera info is taken whenever configured, so the rig stays
current); the services answer "inactive" otherwise.

This module is the ROS wiring only; the work is done by handlers without
rclpy: :class:`~stereo_normal_ros.ros.pair_path.PairPath` (camera info, the
pair's rig, ``keypoint_pairs`` -> ``points`` on serialized bytes),
:class:`~stereo_normal_ros.ros.tracks.TrackHandler` (``keypoint_tracks`` ->
``track_points``, the drift monitor),
:class:`~stereo_normal_ros.ros.reference_marks.ReferenceMarks` (the marks and
the observation file), :class:`~stereo_normal_ros.ros.correction_service.CorrectionService`
and :func:`~stereo_normal_ros.ros.triangulation_report.triangulation_report`
(``/diagnostics``). The parameters are :data:`stereo_normal_ros.ros.
triangulation_config.PARAMETERS`; what both nodes share is
:class:`~stereo_normal_ros.ros.node_base.NodeShell`.

A new input topic goes here as one ``create_subscription`` in
``TriangulationNode.configure`` (its callback wrapped in ``reporter.guarded``)
plus one handler method taking the message, in the handler module that holds
what the message changes (e.g. ``ros/pair_path.py`` for the pair's inputs).
"""

import json
import sys
from typing import Any, Mapping, Sequence

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_srvs.srv import Trigger

from stereo_normal_ros.core.kernels import NUMBA_UNAVAILABLE
from stereo_normal_ros.core.kernels.warmup import BackgroundWarmUp
from stereo_normal_ros.ros.correction_service import CorrectionService
from stereo_normal_ros.ros.node_base import NodeShell
from stereo_normal_ros.ros.pair_path import PairPath, POINT_FIELDS
from stereo_normal_ros.ros.reference_marks import ReferenceMarks
from stereo_normal_ros.ros.reporting import DiagnosticReport, Progress
from stereo_normal_ros.ros.runtime import run_node
from stereo_normal_ros.ros.tracks import track_config_from_parameters, TrackHandler
from stereo_normal_ros.ros.triangulation_config import (
    config_from_parameters, NODE_NAME, NodeConfig, PARAMETERS)
from stereo_normal_ros.ros.triangulation_report import (
    stall_texts, triangulation_report, triangulation_status)

__all__ = ['NODE_NAME', 'POINT_FIELDS', 'TriangulationNode', 'main']


class TriangulationNode(NodeShell):
    """Triangulate matched keypoint pairs of a normal stereo rig by solution (18)."""

    def __init__(self, *, warm_up_kernel: bool = True, pairs_in_process: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(NODE_NAME, PARAMETERS, **kwargs)
        self._warm_up = warm_up_kernel
        self._pairs_in_process = pairs_in_process
        self.kernel_warm_up: Any = None
        # What arrived and what was answered over the last two periods.
        self._progress = {topic: Progress(2) for topic in ('keypoint_pairs', 'keypoint_tracks')}
        self._windows: dict = {}
        # The handlers: built by configure, released by cleanup (None meanwhile;
        # every callback that uses them runs only while configured).
        self.pairs: Any = None
        self.tracks: Any = None
        self.marks: Any = None
        self.correction: Any = None
        self.start()

    def configure(self, values: Mapping[str, Any]) -> None:
        """Build the handlers, publishers, subscriptions and services; raise to fail."""
        config = config_from_parameters(values)
        track_config = track_config_from_parameters(values)
        reporter = self.reporter
        depth = int(values['keypoint_qos_depth'])
        reliable = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        # No QoS event handlers: each is a waitable the executor would poll on
        # every spin. A reliable reader that a best-effort writer cannot match is
        # found from the graph instead, once per diagnostics period.
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._points_pub = self.create_lifecycle_publisher(
            PointCloud2, 'points', reliable, event_callbacks=quiet_pub)
        self._track_points_pub = self.create_lifecycle_publisher(
            PointCloud2, 'track_points', reliable, event_callbacks=quiet_pub)

        self.pairs = PairPath(self.camera_names, config, track_config, reporter,
                              self._points_pub.publish)
        self.tracks = TrackHandler(self.camera_names, reporter.counts)
        self.marks = ReferenceMarks(
            self.camera_names, reporter, self.post,
            lambda path: self.set_values({'reference_observations_file': path}))
        self.correction = CorrectionService(self.camera_names, self.pairs, self.marks,
                                            self.tracks, self.set_values)

        guarded = reporter.guarded
        for camera in self.camera_names:
            self.create_subscription(
                CameraInfo, f'{camera}/camera_info',
                lambda msg, camera=camera:  # type: ignore[misc]  # generic in rclpy
                guarded(self._on_camera_info, msg, camera),
                qos_profile_sensor_data, event_callbacks=quiet)
        self._drain_limit = depth
        # pairs_in_process: a matcher in this process hands the pairs to
        # self.pairs itself (ros/pipeline_node.py); the topic is not read.
        self._keypoints_sub = None if self._pairs_in_process else self.create_subscription(
            PointCloud2, 'keypoint_pairs', self._on_keypoint_stream, reliable,
            event_callbacks=quiet, raw=True)
        self._reliable_inputs = [
            self.create_subscription(
                PointCloud2, 'keypoint_tracks',
                lambda msg: guarded(self._on_tracks, msg) if self.active else None,
                reliable, event_callbacks=quiet),
            self.create_subscription(
                PointCloud2, 'reference_observations',
                lambda msg: guarded(self.marks.on_observations, msg) if self.active else None,
                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=quiet)]
        if self._keypoints_sub is not None:
            self._reliable_inputs.insert(0, self._keypoints_sub)
        # The correction awaits its worker: in a group of its own, so that
        # while it waits every other callback (of the default group) runs.
        self.create_service(Trigger, '~/correct_principal_points', self._on_correct,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, '~/clear_observations', self._on_clear)
        if config.reference_observations_file:
            self.marks.load_at_start(config.reference_observations_file)
        reporter.info(f'triangulating {"/".join(config.triangulation_pair)} into '
                      f'{config.base_frame}; cameras: {", ".join(self.camera_names)}')
        if self._warm_up:
            self.warm_up_kernel()

    def release(self) -> None:
        """Stop the workers (the correction, a file's load, the kernels' warm-up); drop them."""
        if self.kernel_warm_up is not None:
            self.kernel_warm_up.cancel()
            self.kernel_warm_up = None
        if self.correction is not None:
            self.correction.cancel()
            self.marks.cancel()
        self.pairs = self.tracks = self.marks = self.correction = None

    def clock_jumped_back(self) -> None:
        """Empty the drift window: a looping bag would show the same tracks again."""
        self.tracks.clear()

    @property
    def config(self) -> NodeConfig:
        """Return the node's current config."""
        return self.pairs.config

    def warm_up_kernel(self) -> None:
        """Compile the kernels, or load them from numba's cache, in the background."""
        self._warm_up = True    # at every configure from now on (then from the cache)
        if self.pairs is not None:
            self.start_kernel_warm_up()
        # else unconfigured: configure starts it

    def start_kernel_warm_up(self) -> None:
        """Compile (or load) the kernels in the background; numpy answers meanwhile."""
        if self.pairs is None or self.kernel_warm_up is not None:
            return
        if NUMBA_UNAVAILABLE:
            self.reporter.warn(NUMBA_UNAVAILABLE)
            return
        self.reporter.info('kernels: the numpy kernels answer while the numba kernels '
                           'compile, or load from the cache, in the background')
        self.kernel_warm_up = BackgroundWarmUp(
            [('tracks', self.warm_up_tracks_kernel), ('pairs', self.pairs.warm_up)],
            self._kernels_ready)
        self.kernel_warm_up.start()

    def _kernels_ready(self, seconds: float) -> None:
        counts = self.reporter.counts
        self.reporter.info(
            f'kernels: switched from numpy to numba after {seconds:.2f} s; numpy answered '
            f'{counts["messages_published"]} points and '
            f'{counts["track_messages_published"]} track_points messages')

    def warm_up_tracks_kernel(self) -> None:
        """Compile the tracks kernel, or load it from numba's cache, before the first track."""
        warning, line = self.tracks.prepare_kernel()
        if warning:
            self.reporter.warn(line)
        else:
            self.reporter.info(line)

    # -- parameters: validate everything, then apply ----------------------

    def stage_parameters(self, values: Mapping[str, Any]) -> tuple:
        """Build the configs of an update and stage its observation file; raise to reject."""
        config = config_from_parameters(values)
        track_config = track_config_from_parameters(values)
        self.pairs.check_update(config)
        return config, track_config, self.marks.stage(config.reference_observations_file)

    def apply_parameters(self, staged: tuple) -> None:
        """Swap in the staged configs, rebuild the rig, apply the observation file."""
        config, track_config, marks = staged
        previous = self.pairs.config
        self.pairs.set_config(config, track_config)
        self._rebuild()
        self.marks.apply(marks, config.reference_observations_file,
                         previous.reference_observations_file)

    def _rebuild(self) -> None:
        error = self.tracks.rebuild(self.pairs.config, self.pairs.models)
        if error:
            self.reporter.warn_throttled('tracks_rig', f'keypoint_tracks: {error}')
        if self.pairs.rebuild():
            self.publish_diagnostics()

    # -- subscriptions ----------------------------------------------------

    def _on_camera_info(self, msg: CameraInfo, camera: str) -> None:
        if not self.pairs.camera_info(msg, camera):
            return
        if camera in self.pairs.config.triangulation_pair:
            self._rebuild()
        else:
            self.tracks.rebuild(self.pairs.config, self.pairs.models)

    def _on_keypoint_stream(self, msg: bytes) -> None:
        """
        Answer a keypoint cloud, then those that arrived meanwhile (up to the depth).

        Each executor round costs more than a cloud of a thousand pairs (it
        rebuilds and scans the wait set of every entity). When clouds queue
        up (a bag replayed faster than real time, a burst) they are taken
        here, in order, as rclpy's own ``wait_for_message`` takes a message;
        at most ``keypoint_qos_depth`` per round, so the other callbacks
        still run between rounds.
        """
        if not self.active:
            return
        guarded, answer = self.reporter.guarded, self.pairs.on_keypoints
        guarded(answer, msg)
        subscription = self._keypoints_sub
        if subscription is None:    # pairs in process: no subscription to drain
            return
        for _ in range(self._drain_limit - 1):
            try:
                with subscription.handle:
                    taken = subscription.handle.take_message(PointCloud2, True)
            except Exception:   # noqa: B902 - destroyed at shutdown: the executor stops too
                return
            if taken is None:
                return
            guarded(answer, taken[0])

    def _on_tracks(self, msg: PointCloud2) -> None:
        cloud = self.tracks.answer(msg, self.pairs.config, self.pairs.track_config,
                                   self.pairs.models, self.reporter)
        if cloud is not None:
            self._track_points_pub.publish(cloud)
            self.reporter.counts['track_messages_published'] += 1

    # -- services ---------------------------------------------------------

    def _on_clear(self, request: Trigger.Request, response: Trigger.Response,
                  ) -> Trigger.Response:
        if not self.active:
            return self.inactive(response, 'clearing the observations')
        response.success = True
        response.message = self.correction.clear()
        return response

    async def _on_correct(self, request: Trigger.Request, response: Trigger.Response,
                          ) -> Trigger.Response:
        if not self.active:
            return self.inactive(response, 'a correction')
        if self.correction.running:
            response.success = False
            response.message = 'correction failed: a correction is already running'
            return response
        future = Future()
        try:
            self.correction.start(lambda outcome: self.post(lambda: future.set_result(outcome)))
        except ValueError as exc:
            return self._failed(response, exc)
        correction = self.correction
        try:
            outcome = await future
        finally:
            correction.job_done()
        if self.correction is not correction:
            # Cleaned up (or shut down) while it ran: nothing to apply it to.
            response.success = False
            response.message = 'correction dropped: the node was cleaned up while it ran'
            return response
        try:
            summary, report = self.correction.finish(outcome)
        except ValueError as exc:
            return self._failed(response, exc)
        response.success = True
        response.message = summary + '\n' + json.dumps(report)
        self.reporter.info(summary)
        return response

    def _failed(self, response: Trigger.Response, exc: ValueError) -> Trigger.Response:
        response.success = False
        response.message = f'correction failed: {exc}'
        self.reporter.warn(response.message)
        return response

    # -- diagnostics and shutdown -----------------------------------------

    def unmatched_writers(self) -> dict:
        """Return {topic: [node names]} of best-effort publishers of the reliable inputs."""
        found = {}
        for subscription in self._reliable_inputs:
            topic = subscription.topic_name
            try:
                writers = self.get_publishers_info_by_topic(topic)
            except Exception:   # noqa: B902 - the graph is gone at shutdown
                continue
            best_effort = sorted({w.node_name or '(unnamed)' for w in writers
                                  if w.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT})
            if best_effort:
                found[topic] = best_effort
        return found

    def status(self, drift: str = '') -> tuple:
        """Return the diagnostic level and message of the node's state."""
        return triangulation_status(self.pairs, self.marks, self.reporter.counts,
                                    self.unmatched_writers(), drift)

    def report(self) -> DiagnosticReport:
        """Return the node's /diagnostics status."""
        warm_up = self.kernel_warm_up
        return triangulation_report(
            self.pairs, self.marks, self.tracks, self.reporter.counts, self.unmatched_writers(),
            self.correction.running, stall_texts(self._windows, self.reporter.last_drop),
            kernel=warm_up.serving if warm_up is not None else '')

    def publish_diagnostics(self) -> None:
        """Take the period's progress of each input, then publish the report (while active)."""
        counts = self.reporter.counts
        self._windows = {
            'keypoint_pairs': self._progress['keypoint_pairs'].update(
                counts, 'messages_received', 'messages_published'),
            'keypoint_tracks': self._progress['keypoint_tracks'].update(
                counts, 'track_messages_received', 'track_messages_published')}
        super().publish_diagnostics()


def main(args: Sequence[str] | None = None) -> int:
    """Run the node until shutdown (``ros2 run stereo_normal_ros triangulation_node``)."""
    def make_node() -> TriangulationNode:
        return TriangulationNode(warm_up_kernel=False)
    # The kernels compile in the background once the node exists; the numpy
    # kernels answer from the first message on.
    return run_node(make_node, NODE_NAME, args=args,
                    prepare=lambda node: node.warm_up_kernel())


if __name__ == '__main__':
    sys.exit(main())
