# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The two sides of the latency bench, timed a segment at a time so that they interleave.

:class:`InProcess` is the compute: the nodes of
:func:`stereo_normal_ros.ros.pipeline_node.make_pipeline` in this process,
images handed to the matcher's handler, the time until the serialized
``points``. :class:`Subprocesses` is a pipeline of node processes
(:class:`stereo_normal_ros.tools.real_pipeline.Pipeline`) fed at the camera
rate, image publish to ``points`` arrival. Both stay up between segments:
:func:`stereo_normal_ros.tools.bench_pipeline.run` alternates their
segments, so that a machine whose speed drifts during the run (a shared VM's
can by 1.9x from one minute to the next) slows both sides alike and their
ratio holds.

The in-process nodes run in a namespace of their own (:data:`NAMESPACE`):
the images published for the subprocesses do not reach them.
"""

import pathlib
import sys
import time
from typing import Any, Mapping

from stereo_normal_ros.tools.bench_transport import at_rate, slowest_frames, timed_frames

__all__ = ['InProcess', 'NAMESPACE', 'Subprocesses', 'wait_for_kernels']

#: The namespace of the in-process nodes.
NAMESPACE = '/bench_compute'
_KERNEL_TIMEOUT_S = 120.0
_DRAIN_TIMEOUT_S = 10.0
_FRAME_TIMEOUT_S = 60.0
# What each node logs once its numba kernels serve (node_base's nodes: the
# matcher and the triangulation node).
_KERNELS_READY = 'kernels: switched from numpy to numba'


def wait_for_kernels(pipeline: Any, timeout_s: float = _KERNEL_TIMEOUT_S) -> None:
    """
    Spin until every node of ``pipeline`` logged that its numba kernels serve.

    Both nodes compile (or load) their kernels in the background and match
    with the numpy kernels meanwhile: frames timed before then measure the
    warm-up. Without numba nothing is waited for.
    """
    from stereo_normal_ros.core.kernels import NUMBA_UNAVAILABLE
    if NUMBA_UNAVAILABLE:
        return
    nodes = 2      # the matcher and the triangulation node, in one process or two

    def ready() -> bool:
        return sum(path.read_text(errors='replace').count(_KERNELS_READY)
                   for path in pipeline.logs.values() if path.exists()) >= nodes
    pipeline.spin_until(ready, timeout_s, "the nodes' numba kernels")


def _in_namespace(parameters_file: pathlib.Path) -> pathlib.Path:
    """Write the parameter file's sections for the nodes in :data:`NAMESPACE`, beside it."""
    import yaml
    sections = yaml.safe_load(parameters_file.read_text())
    path = parameters_file.with_name(f'in_process_{parameters_file.name}')
    path.write_text(yaml.safe_dump({f'{NAMESPACE}/{node}': section
                                    for node, section in sections.items()}))
    return path


def _stamp(message: Any, stamp_ns: int) -> None:
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)


class InProcess:
    """
    The pipeline's work in this process: images in, serialized points out, no transport.

    Parameters
    ----------
    parameters_file : pathlib.Path
        The nodes' parameter file (as the subprocesses get it).
    infos : dict
        ``{camera: CameraInfo}``.
    messages : dict
        ``{camera: Image}`` of one frame (their stamps are set per frame).

    """

    def __init__(self, parameters_file: pathlib.Path, infos: Mapping[str, object],
                 messages: Mapping[str, Any]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from stereo_normal_ros.ros.pipeline_node import make_pipeline
        from stereo_normal_ros.ros.runtime import hand_over_the_gil_quickly, StartUpObjects

        self._messages = messages
        self._frame = 0
        self._nodes: tuple = ()
        self._context = rclpy.Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        # The GIL hand-over of the nodes' processes (ros/runtime.py), for the compute's length.
        self._interval = sys.getswitchinterval()
        hand_over_the_gil_quickly()
        try:
            self._nodes = make_pipeline(
                context=self._context,
                cli_args=['--ros-args', '--params-file', str(_in_namespace(parameters_file)),
                          '-r', f'__ns:={NAMESPACE}'])
            self.matcher, self.triangulation = self._nodes
            # Camera info as the nodes take it, through their own subscriptions.
            client = rclpy.create_node('bench_compute_camera', context=self._context)
            self._nodes += (client,)
            publishers = {name: client.create_publisher(
                type(info), f'{NAMESPACE}/{name}/camera_info', 10)
                for name, info in infos.items()}
            self.executor = SingleThreadedExecutor(context=self._context)
            for node in self._nodes:
                self.executor.add_node(node)
            end = time.monotonic() + _FRAME_TIMEOUT_S
            while (self.triangulation.pairs.pair is None
                   or any(p is None for p in self.matcher.matching.principal_points.values())):
                if time.monotonic() > end:
                    raise OSError('the in-process pipeline did not take the camera info in '
                                  f'{_FRAME_TIMEOUT_S:g} s')
                for name, info in infos.items():
                    publishers[name].publish(info)
                self.executor.spin_once(timeout_sec=0.05)
            # Timed on the compiled kernels: the warm-ups hold every kernel at
            # numpy (the same bytes, slower) while they compile or load them,
            # and their compiling competes for the GIL and the cores.
            self.matcher.start_kernel_warm_up()
            for node in (self.matcher, self.triangulation):
                if node.kernel_warm_up is not None \
                        and not node.kernel_warm_up.wait(_KERNEL_TIMEOUT_S):
                    raise OSError(f'the kernels of {node.get_name()} did not compile in '
                                  f'{_KERNEL_TIMEOUT_S:g} s')
            # As the nodes' processes do (run_node).
            StartUpObjects.freeze()
        except BaseException:
            self.close()
            raise

    def frames(self, count: int, rate_hz: float | None = None) -> tuple[list, list]:
        """
        Time ``count`` frames; return their seconds and pair counts.

        ``rate_hz``: each frame handed over at its due time at that rate,
        the nodes idle in between as they are between a camera's frames
        (this thread waits in the executor, as the camera driver of
        :class:`Subprocesses` does); None: each right after the last one's
        points, the machine kept busy.
        """
        counts = self.triangulation.reporter.counts
        times, pairs = [], []
        for _ in range(count) if rate_hz is None else at_rate(
                count, rate_hz, lambda timeout: self.executor.spin_once(timeout_sec=timeout)):
            self._frame += 1
            published = counts['messages_published']
            received = counts['pairs_received']
            for message in self._messages.values():
                _stamp(message, self._frame * 10 ** 7)
            started = time.perf_counter()
            for name, message in self._messages.items():
                self.matcher.matching.on_image(message, name)
            # The matcher's thread matches; the executor's answers the pairs.
            # It waits in the wait set for them, as a node's executor does:
            # polling would take the GIL from the matcher's threads (measured:
            # a 1 ms poll made the compute up to 15 % slower at the median).
            end = time.monotonic() + _FRAME_TIMEOUT_S
            while counts['messages_published'] != published + 1:
                left = end - time.monotonic()
                if left <= 0:
                    raise OSError(f'the in-process pipeline gave no points for frame '
                                  f'{self._frame} in {_FRAME_TIMEOUT_S:g} s')
                self.executor.spin_once(timeout_sec=left)
            times.append(time.perf_counter() - started)
            pairs.append(counts['pairs_received'] - received)
        return times, pairs

    def close(self) -> None:
        """Destroy the nodes and give the GIL interval back."""
        sys.setswitchinterval(self._interval)
        for node in reversed(self._nodes):
            node.destroy_node()
        self._nodes = ()
        self._context.try_shutdown()


class Subprocesses:
    """
    A pipeline of node processes, fed at the camera rate by this process.

    Parameters
    ----------
    parameters_file, log_folder, infos
        As :class:`~stereo_normal_ros.tools.real_pipeline.Pipeline`.
    messages : dict
        ``{camera: Image}`` of one frame, serialized once here (the
        driver's work, not timed: rclpy's conversion and serialization of a
        2.7 MB image cost about as much as its transport) and restamped per
        frame before its publish.
    single_process : bool
        ``stereo_pipeline_node`` instead of the two node processes.
    warm_up_frames : int
        Frames sent, one at a time and untimed, once the kernels serve.

    """

    def __init__(self, parameters_file: pathlib.Path, log_folder: pathlib.Path,
                 infos: Mapping[str, object], messages: Mapping[str, Any],
                 single_process: bool, warm_up_frames: int) -> None:
        from rclpy.serialization import serialize_message
        from stereo_normal_ros.tools.real_pipeline import Pipeline

        self.single_process = single_process
        self._serialized = {name: serialize_message(message)
                            for name, message in messages.items()}
        self._sent: dict = {}
        self.pipeline = Pipeline(parameters_file, log_folder, infos,
                                 single_process=single_process)
        try:
            self.pipeline.wait_ready()
            self.pipeline.warm_up(messages)
            wait_for_kernels(self.pipeline)
            for frame in range(warm_up_frames):
                self.pipeline.send(messages, 10 ** 9 - warm_up_frames + frame)
        except BaseException:
            self.close()
            raise

    def frames(self, count: int, rate_hz: float) -> None:
        """Send ``count`` frames at ``rate_hz`` and wait for their points (or give up)."""
        from stereo_normal_ros.tools.real_pipeline import PipelineError

        pipeline = self.pipeline
        arrived = pipeline.arrival['/points']

        def drain(done: Any) -> None:
            try:
                pipeline.spin_until(done, _DRAIN_TIMEOUT_S, 'the points of every frame')
            except PipelineError:
                pass    # lost frames are counted, not fatal
        self._sent.update(timed_frames(
            lambda timeout: pipeline.executor.spin_once(timeout_sec=timeout),
            pipeline.image_pubs, self._serialized, arrived, count, rate_hz, drain,
            already_sent=len(self._sent)))

    def result(self) -> dict:
        """
        Return the figures of every frame sent.

        ``frames``, ``received``, ``seconds`` (of each frame whose points
        arrived), ``to_pairs_seconds`` (to the arrival of ``keypoint_pairs``,
        over the same frames), ``pairs`` (median per frame), and ``slowest``
        and ``lost`` of
        :func:`~stereo_normal_ros.tools.bench_transport.slowest_frames`.
        """
        import numpy as np
        arrival = self.pipeline.arrival
        sent = self._sent
        seconds = [arrival['/points'][key] - start for key, start in sent.items()
                   if key in arrival['/points']]
        to_pairs = [arrival['/keypoint_pairs'][key] - start for key, start in sent.items()
                    if key in arrival['/keypoint_pairs'] and key in arrival['/points']]
        pairs = [msg.width for msg in self.pipeline.received['/keypoint_pairs'].values()]
        slowest, lost = slowest_frames(sent, arrival['/points'], arrival['/keypoint_pairs'])
        return {'frames': len(sent), 'received': len(seconds), 'seconds': seconds,
                'to_pairs_seconds': to_pairs, 'pairs': int(np.median(pairs)) if pairs else 0,
                'slowest': slowest, 'lost': lost}

    def close(self) -> list:
        """Stop the processes; return what went wrong with them (empty if nothing)."""
        return self.pipeline.close()
