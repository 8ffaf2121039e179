# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Image-to-points latency through both pipelines, against their compute: for ``bench-matcher``.

Per image size, from the same frames in one run:

- **compute**: the work of the pipeline in this process, no transport: both
  image messages handed to the matcher's handler, which matches them and
  hands the pairs to the triangulation node's pair path, which triangulates
  them into the serialized ``points`` message (the nodes of
  :func:`stereo_normal_ros.ros.pipeline_node.make_pipeline`, not spun;
  OpenCV's default threads, as in the nodes;
  :class:`stereo_normal_ros.tools.pipeline_timers.InProcess`), the frames
  handed over at the camera rate, as the pipelines get them (the nodes idle
  between them), and the same count back to back (the machine kept busy);
- **two processes**: the matcher and the triangulation node as subprocesses
  (:class:`stereo_normal_ros.tools.real_pipeline.Pipeline`);
- **one process**: ``stereo_pipeline_node`` as a subprocess (the pairs pass
  in memory);
- **transport only**: the same frames to a bare rclpy relay that answers
  each pair of images with an empty cloud
  (:mod:`stereo_normal_ros.tools.bench_transport`): what the image
  transport alone costs, the floor under both pipelines;
- **first image only**: the same relay answering at each frame's left
  image: the transport no pipeline can hide, as none of its work can start
  before the first image is in. Its median plus the back-to-back
  compute's, over the compute's at the camera rate, is the least
  median-to-compute ratio a pipeline can have (``p50_floor_over_compute``),
  since its work can neither start before that image is in nor go faster
  than on a busy machine; each pipeline's ``p50_above_floor_ms`` says how
  far its median is above the back-to-back compute's plus the first image's.

Each pipeline's frames are timed in :data:`SEGMENTS` segments, each right
after as many compute frames back to back and as many at the camera rate
(the in-process nodes stay up, in a namespace of their own), and its ratios
are taken over the median of the compute frames at the camera rate
interleaved with it: the same frames at the same rate, so that the ratio is
the transport's and the executors' share alone. A machine that idles
between frames wakes slower: on the 2-core VMs this was written on, the
compute at 30 Hz took 1.04-1.12x its back-to-back time at the median,
and each pipeline's median over the back-to-back compute's is given too
(``p50_over_back_to_back_compute``). Interleaving also makes a shared
machine whose speed drifts during the run (by 1.9x from one minute to the
next on those VMs) slow both sides alike. The compute rows
(one at the camera rate, ``rate_hz`` None for back to back) hold all of
their frames (twice ``frames`` each).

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
2-core VM), and runs with the launch files' default transports: the shipped
Fast DDS profile (``config/fastdds_large_images.xml``), unless
``--fastdds-profile`` names another or '' (none). The ratios of the
pipelines' percentiles to the median of the compute at the camera rate are
the transport's and the executors' share; the targets at 1280 x 720: one
process p50 <= 1.25x, p99 <= 2x, no frame over 100 ms; two processes p99
<= 3x.
"""

import os
import pathlib
import struct
import tempfile
from typing import Any, Dict, Mapping, Sequence

import numpy as np

from stereo_normal_ros.tools.bench_transport import FIRST_IMAGE, TRANSPORT
from stereo_normal_ros.tools.pipeline_timers import InProcess, Subprocesses, wait_for_kernels

__all__ = ['SEGMENTS', 'TARGETS', 'pipeline_ratios', 'print_report', 'restamped', 'run',
           'wait_for_kernels']

#: (pipeline, figure, at most this many times the compute median, or ms for 'max_ms').
TARGETS = (('one process', 'p50_ms', 1.25), ('one process', 'p99_ms', 2.0),
           ('one process', 'max_ms', 100.0), ('two processes', 'p99_ms', 3.0))
#: Segments of each pipeline's frames, each after as many compute frames.
SEGMENTS = 5
_TARGET_SIZE = '1280x720'
_WARM_UP_FRAMES = 3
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


def _percentiles(seconds: Sequence[float]) -> dict:
    ms = 1e3 * np.asarray(seconds, dtype=np.float64)
    if ms.size == 0:
        return {'p50_ms': None, 'p99_ms': None, 'max_ms': None}
    return {'p50_ms': float(np.percentile(ms, 50)), 'p99_ms': float(np.percentile(ms, 99)),
            'max_ms': float(ms.max())}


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
            rows = {}
            compute_times: dict = {rate_hz: [], None: []}
            compute_pairs: list = []
            own = InProcess(parameters, infos, messages)
            try:
                own.frames(_WARM_UP_FRAMES)
                for single_process in (False, True):
                    row, times, pairs = _interleaved(own, Subprocesses(
                        parameters, folder, infos, messages, single_process, _WARM_UP_FRAMES),
                        frames, rate_hz)
                    for pace in compute_times:
                        compute_times[pace] += times[pace]
                    compute_pairs += pairs
                    rows[row['pipeline']] = row
                    result['latency'].append({'size': size, 'encoding': encoding,
                                              'image_bytes': int(left.nbytes),
                                              'profile': profile, **row})
            finally:
                own.close()
            computes = {pace: {'size': size, 'encoding': encoding, 'rate_hz': pace,
                               'frames': len(times), **_percentiles(times),
                               'pairs': int(np.median(compute_pairs))}
                        for pace, times in compute_times.items()}
            result['compute'] += computes.values()
            for first_image in (False, True):
                floor = transport_floor(folder, messages, frames, rate_hz, first_image)
                seconds = floor.pop('seconds')
                row = {**floor, 'pairs': 0, **_percentiles(seconds), 'to_pairs_p50_ms': None,
                       'compute_p50_ms': computes[rate_hz]['p50_ms'],
                       'back_to_back_compute_p50_ms': computes[None]['p50_ms']}
                rows[row['pipeline']] = row
                result['latency'].append({'size': size, 'encoding': encoding,
                                          'image_bytes': int(left.nbytes), 'profile': profile,
                                          **row})
        result['pipeline_ratios'] += pipeline_ratios(size, rows)
    return result


def _interleaved(own: Any, through: Any, frames: int, rate_hz: float) -> tuple:
    """
    Time ``frames`` frames through a pipeline in :data:`SEGMENTS`, each after as many compute.

    Before each segment, as many compute frames back to back, then as many
    at the camera rate. Returns the pipeline's row (``compute_p50_ms``: the
    median of the compute frames at the camera rate interleaved with it,
    ``back_to_back_compute_p50_ms`` that of the others), those compute
    frames' seconds (``{rate_hz: [...], None: [...]}``) and pairs.
    """
    segment = -(-frames // SEGMENTS)
    times: dict = {rate_hz: [], None: []}
    pairs: list = []
    try:
        sent = 0
        while sent < frames:
            count = min(segment, frames - sent)
            for pace in (None, rate_hz):
                seconds, counts = own.frames(count, pace)
                times[pace] += seconds
                pairs += counts
            through.frames(count, rate_hz)
            sent += count
        figures = through.result()
    except BaseException:
        through.close()
        raise
    problems = through.close()
    if problems:
        raise OSError('; '.join(problems))
    row = {'pipeline': 'one process' if through.single_process else 'two processes',
           'frames': figures['frames'], 'received': figures['received'], 'rate_hz': rate_hz,
           'pairs': figures['pairs'], **_percentiles(figures['seconds']),
           'to_pairs_p50_ms': _percentiles(figures['to_pairs_seconds'])['p50_ms'],
           'compute_p50_ms': _percentiles(times[rate_hz])['p50_ms'],
           'back_to_back_compute_p50_ms': _percentiles(times[None])['p50_ms'],
           'slowest_frames': figures['slowest'], 'lost_frames': figures['lost']}
    return row, times, pairs


def pipeline_ratios(size: str, rows: Mapping[str, Mapping[str, Any]]) -> list:
    """
    Return each pipeline's p50, p99 and max over its compute median, and the targets' verdicts.

    A row's compute median is its ``compute_p50_ms``: that of the compute
    frames at the camera rate interleaved with its own (the transport's: of
    all of them); ``p50_over_back_to_back_compute`` is its median over
    ``back_to_back_compute_p50_ms``, the compute's on a machine kept busy.
    """
    first = rows.get(FIRST_IMAGE, {}).get('p50_ms')
    ratios = []
    for name, row in rows.items():
        entry = {'size': size, 'pipeline': name, 'received': row['received'],
                 'frames': row['frames']}
        for figure in ('p50_ms', 'p99_ms', 'max_ms'):
            entry[figure.replace('_ms', '_over_compute')] = (
                None if row[figure] is None else row[figure] / row['compute_p50_ms'])
        busy = row['back_to_back_compute_p50_ms']
        entry['p50_over_back_to_back_compute'] = (
            None if row['p50_ms'] is None else row['p50_ms'] / busy)
        # What the transport and the executors add to the median, in ms: a
        # machine twice as fast halves the compute but hardly the copies of
        # the images, so this figure moves less than the ratio does.
        entry['p50_minus_compute_ms'] = (
            None if row['p50_ms'] is None else row['p50_ms'] - row['compute_p50_ms'])
        # No work can start before the first image is in, nor go faster
        # than on a machine kept busy: a pipeline's median is at least the
        # back-to-back compute's plus that image's transport.
        entry['p50_floor_over_compute'] = (
            (row['p50_ms'] + busy) / row['compute_p50_ms'] if name == FIRST_IMAGE
            and row['p50_ms'] is not None else None)
        # And how far a pipeline's median is above that floor, in ms.
        entry['p50_above_floor_ms'] = (
            None if name in (TRANSPORT, FIRST_IMAGE) or first is None or row['p50_ms'] is None
            else row['p50_ms'] - busy - first)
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


def _slowest(line: Mapping[str, Any]) -> str:
    """One line: a pipeline row's slowest frames (when sent, to the points, to the pairs)."""
    text = 'slowest: ' + '; '.join(
        f'frame {frame["frame"]} (sent at {frame["sent_s"]:.1f} s) {frame["ms"]:.1f} ms'
        + ('' if frame['to_pairs_ms'] is None else f', its pairs at {frame["to_pairs_ms"]:.1f}')
        for frame in line['slowest_frames'])
    if line['lost_frames']:
        text += '; lost: ' + ', '.join(str(number) for number in line['lost_frames'])
    return text


def print_report(result: Mapping[str, list], rate_hz: float, encoding: str) -> None:
    """Print the compute, latency and ratio rows of :func:`run`."""
    profile = next((row['profile'] for row in result['latency']), '') or 'default Fast DDS'
    print(f'image-in to points-out at {rate_hz:g} Hz ({encoding} images, reliable; '
          f'{profile} transports in every process; OpenCV default threads), against the '
          'compute of the same frames in this process (matcher + kernel, no transport), '
          'at the camera rate and back to back:')
    print(f'  {"size":<9} {"pipeline":<22} {"frames":>7} {"pairs":>6} {"p50 ms":>8} '
          f'{"p99 ms":>8} {"max ms":>8} {"to pairs p50":>13}')
    for size in dict.fromkeys(row['size'] for row in result['compute']):
        for row in result['compute']:
            if row['size'] == size:
                pace = 'back to back' if row['rate_hz'] is None else f'at {row["rate_hz"]:g} Hz'
                print(f'  {row["size"]:<9} {"compute " + pace:<22} {row["frames"]:>7} '
                      f'{row["pairs"]:>6} {_ms(row["p50_ms"]):>8} {_ms(row["p99_ms"]):>8} '
                      f'{_ms(row["max_ms"]):>8}')
        for line in result['latency']:
            if line['size'] == size:
                received = f'{line["received"]}/{line["frames"]}'
                print(f'  {"":<9} {line["pipeline"]:<22} {received:>7} {"":>6} '
                      f'{_ms(line["p50_ms"]):>8} {_ms(line["p99_ms"]):>8} '
                      f'{_ms(line["max_ms"]):>8} {_ms(line["to_pairs_p50_ms"]):>13}')
                if line['slowest_frames'] or line['lost_frames']:
                    print(f'  {"":<9}   {_slowest(line)}')
    compute_ms = {(line['size'], line['pipeline']): line['compute_p50_ms']
                  for line in result['latency']}
    for row in result['pipeline_ratios']:
        ratios = ', '.join(f'{figure} {row[figure + "_over_compute"]:.2f}x'
                           for figure in ('p50', 'p99', 'max')
                           if row[figure + '_over_compute'] is not None)
        verdicts = ', '.join(f'{target} {"met" if met else "MISSED"}'
                             for target, met in row['targets_met'].items())
        floors = (TRANSPORT, FIRST_IMAGE)
        which = 'of the size' if row['pipeline'] in floors else 'interleaved with it'
        added = ''
        if row['p50_floor_over_compute'] is not None:
            added = (f' (so no pipeline\'s p50 goes below {row["p50_floor_over_compute"]:.2f}x '
                     'the compute: this plus the back-to-back compute)')
        elif row['p50_minus_compute_ms'] is not None and row['pipeline'] not in floors:
            above = row['p50_above_floor_ms']
            added = (f' (p50 {row["p50_minus_compute_ms"]:+.1f} ms, '
                     f'{row["p50_over_back_to_back_compute"]:.2f}x the back-to-back compute'
                     + ('' if above is None else f'; {above:+.1f} ms over that plus the first '
                        'image') + ')')
        print(f'  {row["size"]:<9} {row["pipeline"]} over the median of the compute frames '
              f'at the camera rate {which} ({_ms(compute_ms[(row["size"], row["pipeline"])])} '
              f'ms): {ratios}' + added + (f'; targets: {verdicts}' if verdicts else ''))
