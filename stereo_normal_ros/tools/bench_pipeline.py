# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Image-to-points latency through both pipelines, against their compute: for ``bench-matcher``.

Three figures per image size, from the same frames in one run:

- **compute**: the work of the pipeline in this process, no transport: both
  image messages handed to the matcher's handler, which matches them and
  hands the pairs to the triangulation node's pair path, which triangulates
  them into the serialized ``points`` message (the nodes of
  :func:`stereo_normal_ros.ros.pipeline_node.make_pipeline`, not spun;
  OpenCV's default threads, as in the nodes). p50, p99 and max of the frames.
- **two processes**: the matcher and the triangulation node as subprocesses
  (:class:`stereo_normal_ros.tools.real_pipeline.Pipeline`);
- **one process**: ``stereo_pipeline_node`` as a subprocess (the pairs pass
  in memory);
- **transport only**: the same frames to a bare rclpy relay that answers
  each pair of images with an empty cloud
  (:mod:`stereo_normal_ros.tools.bench_transport`): what the image
  transport alone costs, the floor under both pipelines.

Through the pipelines, this process is the camera driver: it publishes both
images (reliable, as the matcher subscribes them) at a fixed rate (30 Hz by
default) and times each frame from its first publish to the arrival of its
``points``; p50, p99 and max. The messages are serialized once and
restamped per frame before the clock starts (the driver's work, like
filling them), and the timing starts once both nodes' numba kernels serve
(they compile or load in the background, the numpy kernels matching
meanwhile), after a few frames more; so does the compute's. Every process
keeps freed memory for reuse, as the nodes' processes do
(:func:`stereo_normal_ros.ros.runtime.retain_freed_memory`: without it, each
2.7 MB image is copied into freshly mapped pages, about 3 ms per copy on a
2-core VM), and runs with the launch files' default transports: the shipped Fast DDS profile
(``config/fastdds_large_images.xml``), unless ``--fastdds-profile`` names
another or '' (none). The ratios of the pipelines' percentiles to the compute
median are the transport's and the executor's share; the targets at
1280 x 720: one process p50 <= 1.25x, p99 <= 2x, no frame over 100 ms; two
processes p99 <= 3x.
"""

import os
import pathlib
import struct
import sys
import tempfile
import time
from typing import Any, Dict, Mapping, Sequence

import numpy as np

__all__ = ['TARGETS', 'compute', 'pipeline_ratios', 'print_report', 'restamped', 'run',
           'through_pipeline', 'wait_for_kernels']

#: (pipeline, figure, at most this many times the compute median, or ms for 'max_ms').
TARGETS = (('one process', 'p50_ms', 1.25), ('one process', 'p99_ms', 2.0),
           ('one process', 'max_ms', 100.0), ('two processes', 'p99_ms', 3.0))
_TARGET_SIZE = '1280x720'
_WARM_UP_FRAMES = 3
_DRAIN_TIMEOUT_S = 10.0
_KERNEL_TIMEOUT_S = 120.0
# What each node logs once its numba kernels serve (node_base's nodes: the
# matcher and the triangulation node).
_KERNELS_READY = 'kernels: switched from numpy to numba'
# A serialized message: the 4-byte CDR encapsulation, then the header's
# stamp (int32 sec, uint32 nanosec; little-endian, as rmw serializes here).
_STAMP = struct.Struct('<iI')
_STAMP_OFFSET = 4


def restamped(serialized: bytes, stamp: tuple) -> bytes:
    """Return a serialized message with a header first, its stamp ``(sec, nanosec)`` replaced."""
    if serialized[:2] != b'\x00\x01':
        raise ValueError('not a little-endian CDR message (encapsulation '
                         f'{serialized[:2].hex()})')
    return b''.join((serialized[:_STAMP_OFFSET], _STAMP.pack(*stamp),
                     serialized[_STAMP_OFFSET + _STAMP.size:]))


def _stamp(message: Any, stamp_ns: int) -> None:
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)


def _percentiles(seconds: Sequence[float]) -> dict:
    ms = 1e3 * np.asarray(seconds, dtype=np.float64)
    if ms.size == 0:
        return {'p50_ms': None, 'p99_ms': None, 'max_ms': None}
    return {'p50_ms': float(np.percentile(ms, 50)), 'p99_ms': float(np.percentile(ms, 99)),
            'max_ms': float(ms.max())}


def compute(parameters_file: pathlib.Path, infos: Mapping[str, object],
            messages: Mapping[str, Any], frames: int) -> dict:
    """
    Time the pipeline's work in this process: images in, serialized points out.

    Parameters
    ----------
    parameters_file : pathlib.Path
        The nodes' parameter file (as the subprocesses get it).
    infos : dict
        ``{camera: CameraInfo}``.
    messages : dict
        ``{camera: Image}`` of one frame (their stamps are set here).
    frames : int
        Frames timed (after a few that warm up).

    Returns
    -------
    dict
        ``frames``, ``p50_ms``, ``p99_ms``, ``max_ms``, ``pairs`` (median per frame).

    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from stereo_normal_ros.ros.pipeline_node import make_pipeline
    from stereo_normal_ros.ros.runtime import hand_over_the_gil_quickly

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    nodes: tuple = ()
    # The GIL hand-over of the nodes' processes (ros/runtime.py), for the compute's length.
    interval = sys.getswitchinterval()
    hand_over_the_gil_quickly()
    try:
        nodes = make_pipeline(context=context,
                              cli_args=['--ros-args', '--params-file', str(parameters_file)])
        matcher, triangulation = nodes
        # Camera info as the nodes take it, through their own subscriptions.
        client = rclpy.create_node('bench_compute_camera', context=context)
        nodes += (client,)
        publishers = {name: client.create_publisher(type(info), f'/{name}/camera_info', 10)
                      for name, info in infos.items()}
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        end = time.monotonic() + 60.0
        while (triangulation.pairs.pair is None
               or any(p is None for p in matcher.matching.principal_points.values())):
            if time.monotonic() > end:
                raise OSError('the in-process pipeline did not take the camera info in 60 s')
            for name, info in infos.items():
                publishers[name].publish(info)
            executor.spin_once(timeout_sec=0.05)
        # Timed on the compiled kernels: the warm-ups hold every kernel at
        # numpy (the same bytes, slower) while they compile or load them, and
        # their compiling competes for the GIL and the cores.
        matcher.start_kernel_warm_up()
        for node in (matcher, triangulation):
            if node.kernel_warm_up is not None \
                    and not node.kernel_warm_up.wait(_KERNEL_TIMEOUT_S):
                raise OSError(f'the kernels of {node.get_name()} did not compile in '
                              f'{_KERNEL_TIMEOUT_S:g} s')
        counts = triangulation.reporter.counts
        times, pairs = [], []
        for frame in range(frames + _WARM_UP_FRAMES):
            published = counts['messages_published']
            received = counts['pairs_received']
            for message in messages.values():
                _stamp(message, (frame + 1) * 10 ** 7)
            started = time.perf_counter()
            for name, message in messages.items():
                matcher.matching.on_image(message, name)
            # The matcher's thread matches; the executor's answers the pairs.
            end = time.monotonic() + 60.0
            while counts['messages_published'] != published + 1:
                if time.monotonic() > end:
                    raise OSError(f'the in-process pipeline gave no points for frame {frame} '
                                  'in 60 s')
                executor.spin_once(timeout_sec=0.001)
            elapsed = time.perf_counter() - started
            if frame >= _WARM_UP_FRAMES:
                times.append(elapsed)
                pairs.append(counts['pairs_received'] - received)
    finally:
        sys.setswitchinterval(interval)
        for node in reversed(nodes):
            node.destroy_node()
        context.try_shutdown()
    return {'frames': frames, **_percentiles(times), 'pairs': int(np.median(pairs))}


def through_pipeline(parameters_file: pathlib.Path, log_folder: pathlib.Path,
                     infos: Mapping[str, object], messages: Mapping[str, Any],
                     frames: int, rate_hz: float, single_process: bool) -> dict:
    """
    Time frames sent at ``rate_hz`` through a pipeline of subprocesses, image to points.

    Returns
    -------
    dict
        ``pipeline``, ``frames``, ``received``, ``rate_hz``, ``p50_ms``,
        ``p99_ms``, ``max_ms`` and ``to_pairs_p50_ms`` (to the arrival of
        ``keypoint_pairs``, over the frames whose points arrived).

    """
    from rclpy.serialization import serialize_message
    from stereo_normal_ros.tools.bench_transport import timed_frames
    from stereo_normal_ros.tools.real_pipeline import Pipeline, PipelineError

    # The camera driver's work, not timed: the messages are serialized once
    # and restamped per frame before their publish (rclpy's conversion and
    # serialization of a 2.7 MB image cost about as much as its transport).
    serialized = {name: serialize_message(message) for name, message in messages.items()}
    pipeline = Pipeline(parameters_file, log_folder, infos, single_process=single_process)
    try:
        pipeline.wait_ready()
        pipeline.warm_up(messages)
        wait_for_kernels(pipeline)
        for frame in range(_WARM_UP_FRAMES):
            pipeline.send(messages, 10 ** 9 - _WARM_UP_FRAMES + frame)
        arrived = pipeline.arrival['/points']

        def drain(done: Any) -> None:
            try:
                pipeline.spin_until(done, _DRAIN_TIMEOUT_S, 'the points of every frame')
            except PipelineError:
                pass    # lost frames are counted, not fatal
        sent = timed_frames(lambda timeout: pipeline.executor.spin_once(timeout_sec=timeout),
                            pipeline.image_pubs, serialized, arrived, frames, rate_hz, drain)
        latencies = [arrived[key] - start for key, start in sent.items() if key in arrived]
        clouds = pipeline.arrival['/keypoint_pairs']
        # Over the same frames as the latencies, so that the two medians compare.
        to_pairs = [clouds[key] - start for key, start in sent.items()
                    if key in clouds and key in arrived]
        pairs = [msg.width for msg in pipeline.received['/keypoint_pairs'].values()]
    finally:
        problems = pipeline.close()
    if problems:
        raise OSError('; '.join(problems))
    return {'pipeline': 'one process' if single_process else 'two processes',
            'frames': frames, 'received': len(latencies), 'rate_hz': rate_hz,
            'pairs': int(np.median(pairs)) if pairs else 0, **_percentiles(latencies),
            'to_pairs_p50_ms': _percentiles(to_pairs)['p50_ms']}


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


def run(frame_sets: Sequence[tuple], frames: int, rate_hz: float = 30.0,
        encoding: str = 'rgb8') -> dict:
    """
    Return the compute and both pipelines' latency of each frame set, in one run.

    Parameters
    ----------
    frame_sets : sequence of tuple
        ``(left, right, calibration, matcher_settings)``: rgb8 images (H, W, 3),
        the pair's :class:`~stereo_normal_ros.tools.real_pair.Calibration`, the
        matcher parameters beyond the defaults.
    frames : int
        Frames per measurement.
    rate_hz : float
        The camera rate of the pipelines' runs.
    encoding : str
        'rgb8' or 'mono8'.

    Returns
    -------
    dict
        ``compute``, ``latency`` (one row per size and pipeline) and
        ``pipeline_ratios`` rows.

    """
    import cv2
    from stereo_normal_ros.ros.images import array_to_image
    from stereo_normal_ros.ros.runtime import retain_freed_memory
    from stereo_normal_ros.tools.bench_transport import transport_floor
    from stereo_normal_ros.tools.real_pipeline import camera_infos, write_parameters
    from stereo_normal_ros.tools.ros_env import configure_ros_environment, DDS_PROFILE_VARIABLE

    configure_ros_environment()
    # This process is the camera driver (and runs the compute): it keeps
    # freed memory for reuse as the nodes' processes do (ros/runtime.py), so
    # that its publishes do not page-fault fresh buffers for every image.
    retain_freed_memory()
    profile = os.environ.get(DDS_PROFILE_VARIABLE, '')
    result: Dict[str, list] = {'compute': [], 'latency': [], 'pipeline_ratios': []}
    for left, right, calibration, matcher_settings in frame_sets:
        if encoding == 'mono8':
            left, right = (cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for image in (left, right))
        height, width = left.shape[:2]
        size = f'{width}x{height}'
        # The camera driver's work (filling the messages) is not timed.
        messages = {name: array_to_image(image, encoding)
                    for name, image in (('left', left), ('right', right))}
        for name, message in messages.items():
            message.header.frame_id = f'{name}_optical'
        infos = camera_infos(calibration, width, height)
        with tempfile.TemporaryDirectory(prefix='bench_pipeline_') as name:
            folder = pathlib.Path(name)
            parameters = write_parameters(folder / 'parameters.yaml', calibration,
                                          matcher_settings)
            own = compute(parameters, infos, messages, frames)
            result['compute'].append({'size': size, 'encoding': encoding, **own})
            rows = {}
            for single_process in (False, True):
                row = through_pipeline(parameters, folder, infos, messages, frames, rate_hz,
                                       single_process)
                rows[row['pipeline']] = row
                result['latency'].append({'size': size, 'encoding': encoding,
                                          'image_bytes': int(left.nbytes),
                                          'profile': profile, **row})
            floor = transport_floor(folder, messages, frames, rate_hz)
            seconds = floor.pop('seconds')
            row = {**floor, 'pairs': 0, **_percentiles(seconds), 'to_pairs_p50_ms': None}
            rows[row['pipeline']] = row
            result['latency'].append({'size': size, 'encoding': encoding,
                                      'image_bytes': int(left.nbytes), 'profile': profile,
                                      **row})
        result['pipeline_ratios'] += pipeline_ratios(size, own, rows)
    return result


def pipeline_ratios(size: str, own: Mapping[str, Any],
                    rows: Mapping[str, Mapping[str, Any]]) -> list:
    """Return each pipeline's p50, p99 over the compute median, and the targets' verdicts."""
    ratios = []
    for name, row in rows.items():
        entry = {'size': size, 'pipeline': name, 'received': row['received'],
                 'frames': row['frames']}
        for figure in ('p50_ms', 'p99_ms', 'max_ms'):
            entry[figure.replace('_ms', '_over_compute')] = (
                None if row[figure] is None else row[figure] / own['p50_ms'])
        targets = {}
        for pipeline, figure, bound in TARGETS:
            if pipeline != name or size != _TARGET_SIZE:
                continue
            value = row[figure] if figure == 'max_ms' else entry[
                figure.replace('_ms', '_over_compute')]
            targets[f'{figure}<={bound:g}{" ms" if figure == "max_ms" else "x"}'] = (
                value is not None and row['received'] == row['frames'] and value <= bound)
        entry['targets_met'] = targets
        ratios.append(entry)
    return ratios


def _ms(value: float | None) -> str:
    return '-' if value is None else f'{value:.1f}'


def print_report(result: Mapping[str, list], rate_hz: float, encoding: str) -> None:
    """Print the compute, latency and ratio rows of :func:`run`."""
    profile = next((row['profile'] for row in result['latency']), '') or 'default Fast DDS'
    print(f'image-in to points-out at {rate_hz:g} Hz ({encoding} images, reliable; '
          f'{profile} transports in every process; OpenCV default threads), against the '
          'compute of the same frames in this process (matcher + kernel, no transport):')
    print(f'  {"size":<9} {"pipeline":<14} {"frames":>7} {"pairs":>6} {"p50 ms":>8} '
          f'{"p99 ms":>8} {"max ms":>8} {"to pairs p50":>13}')
    for row in result['compute']:
        print(f'  {row["size"]:<9} {"compute":<14} {row["frames"]:>7} {row["pairs"]:>6} '
              f'{_ms(row["p50_ms"]):>8} {_ms(row["p99_ms"]):>8} {_ms(row["max_ms"]):>8}')
        for line in result['latency']:
            if line['size'] == row['size']:
                received = f'{line["received"]}/{line["frames"]}'
                print(f'  {"":<9} {line["pipeline"]:<14} {received:>7} {"":>6} '
                      f'{_ms(line["p50_ms"]):>8} {_ms(line["p99_ms"]):>8} '
                      f'{_ms(line["max_ms"]):>8} {_ms(line["to_pairs_p50_ms"]):>13}')
    for row in result['pipeline_ratios']:
        ratios = ', '.join(f'{figure} {row[figure + "_over_compute"]:.2f}x'
                           for figure in ('p50', 'p99', 'max')
                           if row[figure + '_over_compute'] is not None)
        verdicts = ', '.join(f'{target} {"met" if met else "MISSED"}'
                             for target, met in row['targets_met'].items())
        print(f'  {row["size"]:<9} {row["pipeline"]} over the compute median: {ratios}'
              + (f'; targets: {verdicts}' if verdicts else ''))
