# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The latency bench's helpers: restamping serialized images, waiting for the kernels."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image
from stereo_normal_ros.ros.images import array_to_image, image_to_array
from stereo_normal_ros.tools import bench_pipeline


def test_restamped_changes_the_stamp_and_nothing_else():
    pixels = np.random.default_rng(1).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    message = array_to_image(pixels, 'rgb8')
    message.header.frame_id = 'left_optical'
    message.header.stamp.sec, message.header.stamp.nanosec = 7, 8
    data = serialize_message(message)
    again = deserialize_message(bench_pipeline.restamped(data, (2 ** 31 - 1, 999_999_999)),
                                Image)
    assert (again.header.stamp.sec, again.header.stamp.nanosec) == (2 ** 31 - 1, 999_999_999)
    assert again.header.frame_id == 'left_optical' and again.encoding == 'rgb8'
    assert (again.width, again.height, again.step) == (8, 6, 24)
    np.testing.assert_array_equal(image_to_array(again), pixels)
    # The input is left as it was.
    assert deserialize_message(data, Image).header.stamp.sec == 7


def test_restamped_refuses_what_is_no_little_endian_cdr():
    with pytest.raises(ValueError, match='not a little-endian CDR message'):
        bench_pipeline.restamped(b'\x00\x00' + bytes(20), (1, 2))


class _Pipeline:
    """What wait_for_kernels reads of a Pipeline: its logs, and its spin_until."""

    def __init__(self, logs, lines_per_spin):
        self.logs = logs
        self._lines = list(lines_per_spin)
        self.spins = 0

    def spin_until(self, predicate, timeout_s, what):
        while not predicate():
            if not self._lines:
                raise TimeoutError(what)
            path, line = self._lines.pop(0)
            with open(path, 'a') as log:
                log.write(line + '\n')
            self.spins += 1


def test_wait_for_kernels_waits_for_both_nodes(tmp_path, monkeypatch):
    import stereo_normal_ros.core.kernels as kernels
    monkeypatch.setattr(kernels, 'NUMBA_UNAVAILABLE', '')
    matcher, triangulation = tmp_path / 'matcher.log', tmp_path / 'triangulation.log'
    ready = '[INFO] [1.0] [node]: kernels: switched from numpy to numba after 0.50 s'
    pipeline = _Pipeline({'m': matcher, 't': triangulation},
                         [(matcher, '[INFO] configured'), (matcher, ready),
                          (triangulation, ready), (matcher, 'never read')])
    bench_pipeline.wait_for_kernels(pipeline)
    assert pipeline.spins == 3
    # One process, one log: both lines in it.
    single = tmp_path / 'pipeline.log'
    pipeline = _Pipeline({'p': single}, [(single, ready), (single, ready)])
    bench_pipeline.wait_for_kernels(pipeline)
    assert pipeline.spins == 2


def test_wait_for_kernels_waits_for_nothing_without_numba(tmp_path, monkeypatch):
    import stereo_normal_ros.core.kernels as kernels
    monkeypatch.setattr(kernels, 'NUMBA_UNAVAILABLE', 'numba is not installed')
    pipeline = _Pipeline({'m': tmp_path / 'missing.log'}, [])
    bench_pipeline.wait_for_kernels(pipeline)
    assert pipeline.spins == 0


class _Compute:
    """InProcess's frames(): back to back each takes 1 ms, at a rate 2 ms."""

    def __init__(self, calls):
        self.calls = calls

    def frames(self, count, rate_hz=None):
        self.calls.append(('compute', count, rate_hz))
        return [0.001 if rate_hz is None else 0.002] * count, [400] * count


class _Through:
    """Subprocesses: each frame 3 ms, all received."""

    single_process = True

    def __init__(self, calls):
        self.calls = calls
        self.sent = 0

    def frames(self, count, rate_hz):
        self.calls.append(('pipeline', count, rate_hz))
        self.sent += count

    def result(self):
        return {'frames': self.sent, 'received': self.sent, 'pairs': 400,
                'seconds': [0.003] * self.sent, 'to_pairs_seconds': [0.0025] * self.sent,
                'slowest': [{'frame': 4, 'sent_s': 0.13, 'ms': 3.0, 'to_pairs_ms': 2.5}],
                'lost': []}

    def close(self):
        self.calls.append(('close',))
        return []


def test_each_pipeline_segment_follows_as_many_compute_frames_back_to_back_then_at_its_rate():
    calls = []
    row, times, pairs = bench_pipeline._interleaved(_Compute(calls), _Through(calls), 7, 30.0)
    segment = -(-7 // bench_pipeline.SEGMENTS)
    counts = [segment] * (7 // segment) + ([7 % segment] if 7 % segment else [])
    assert calls == [step for count in counts for step in (
        ('compute', count, None), ('compute', count, 30.0), ('pipeline', count, 30.0))] \
        + [('close',)]
    assert len(times[30.0]) == len(times[None]) == 7 and len(pairs) == 14
    # The ratios' compute is the one at the camera rate; the other is beside it.
    assert row['compute_p50_ms'] == pytest.approx(2.0)
    assert row['back_to_back_compute_p50_ms'] == pytest.approx(1.0)
    assert row['p50_ms'] == pytest.approx(3.0) and row['to_pairs_p50_ms'] == pytest.approx(2.5)
    assert row['pipeline'] == 'one process' and row['frames'] == row['received'] == 7
    assert row['slowest_frames'] == [{'frame': 4, 'sent_s': 0.13, 'ms': 3.0,
                                      'to_pairs_ms': 2.5}] and row['lost_frames'] == []


def test_pipeline_ratios_judge_the_targets_over_the_compute_at_the_camera_rate():
    def row(p50, p99, max_ms, received=100):
        return {'received': received, 'frames': 100, 'p50_ms': p50, 'p99_ms': p99,
                'max_ms': max_ms, 'compute_p50_ms': 12.0, 'back_to_back_compute_p50_ms': 10.0}
    rows = {'two processes': row(16.0, 37.0, 40.0), 'one process': row(15.0, 24.0, 30.0),
            'transport only': row(5.0, 7.0, 8.0), 'first image only': row(3.5, 5.0, 6.0)}
    ratios = {entry['pipeline']: entry
              for entry in bench_pipeline.pipeline_ratios('1280x720', rows)}
    one = ratios['one process']
    assert one['p50_over_compute'] == pytest.approx(15.0 / 12.0)
    assert one['p99_over_compute'] == pytest.approx(2.0)
    assert one['p50_over_back_to_back_compute'] == pytest.approx(1.5)
    assert one['p50_minus_compute_ms'] == pytest.approx(3.0)
    assert one['p50_above_floor_ms'] == pytest.approx(15.0 - 10.0 - 3.5)
    assert one['targets_met'] == {'p50_ms<=1.25x': True, 'p99_ms<=2x': True,
                                  'max_ms<=100 ms': True}
    # 37 ms is over 3x the 12 ms compute.
    assert ratios['two processes']['targets_met'] == {'p99_ms<=3x': False}
    floor = ratios['first image only']
    assert floor['p50_floor_over_compute'] == pytest.approx((3.5 + 10.0) / 12.0)
    assert floor['targets_met'] == {} and floor['p50_above_floor_ms'] is None
    # A lost frame fails every target of its pipeline.
    rows['one process'] = row(15.0, 24.0, 30.0, received=99)
    lost = bench_pipeline.pipeline_ratios('1280x720', rows)[1]
    assert not any(lost['targets_met'].values())


def test_the_report_line_of_the_slowest_frames_names_each_and_the_lost_ones():
    line = bench_pipeline._slowest({
        'slowest_frames': [{'frame': 57, 'sent_s': 1.94, 'ms': 143.9, 'to_pairs_ms': 141.2},
                           {'frame': 3, 'sent_s': 0.1, 'ms': 20.0, 'to_pairs_ms': None}],
        'lost_frames': [7, 9]})
    assert line == ('slowest: frame 57 (sent at 1.9 s) 143.9 ms, its pairs at 141.2; '
                    'frame 3 (sent at 0.1 s) 20.0 ms; lost: 7, 9')
