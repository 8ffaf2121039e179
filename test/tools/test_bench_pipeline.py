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
