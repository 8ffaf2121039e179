# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The node's kernel: numba by default, numpy when numba fails, the same bytes."""

import numpy as np
import pytest
from ros_harness import Harness, keypoint_cloud, pixels

from stereo_normal_ros.core import kernels
from stereo_normal_ros.ros import pair_path
from waiting import HANG_GUARD_S

LEFT = np.array([0.30, 0.06, 0.80])
RIGHT = np.array([0.30, -0.06, 0.80])


def _frame(count=300, seed=4):
    rng = np.random.default_rng(seed)
    truth = np.stack([rng.uniform(0.3, 150.0, count), rng.uniform(-3.0, 3.0, count),
                      rng.uniform(0.0, 1.0, count)], axis=1)
    uv_left, uv_right = pixels(truth, LEFT), pixels(truth, RIGHT)
    uv_right[::7] += rng.normal(scale=2.0, size=uv_right[::7].shape)
    uv_left[::50, 0] = np.nan
    return uv_left, uv_right


def _published_and_expected(harness):
    """Publish one frame; return the node's bytes and the numpy kernel's."""
    assert harness.send_camera_info()
    uv_left, uv_right = _frame()
    msg = keypoint_cloud(uv_left, uv_right)
    [out] = harness.send_pairs(msg)
    expected = np.empty((uv_left.shape[0], 5), dtype=np.float32)
    counts = kernels.triangulate_records(
        harness.node.pairs.kernel, np.hstack([uv_left, uv_right]).astype(np.float32), expected,
        backend='numpy')
    return bytes(out.data), expected.tobytes(), counts


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def test_the_node_publishes_the_numpy_reference_bytes(harness):
    # The compiled kernels load in the background; numpy serves until then.
    assert harness.node.kernel_warm_up is None or harness.node.kernel_warm_up.wait(HANG_GUARD_S)
    assert harness.node.pairs.backend is None and kernels.default_backend() == 'numba'
    published, expected, counts = _published_and_expected(harness)
    assert published == expected
    node_counts = harness.node.counts()
    assert 0 < counts.valid < 300
    for reason, count in counts.invalid().items():
        assert node_counts.get(f'invalid_pairs.{reason}', 0) == count, reason


def test_a_failing_numba_kernel_leaves_the_node_on_numpy(monkeypatch):
    def broken():
        raise RuntimeError('no compiler here')
    monkeypatch.setattr(pair_path, 'warm_up', broken)
    harness = Harness()
    try:
        # The warm-up runs in the background; its failure is seen once it ends.
        warm_up = harness.node.kernel_warm_up
        assert warm_up is None or warm_up.wait(HANG_GUARD_S)
        assert harness.node.pairs.backend == 'numpy'
        published, expected, _ = _published_and_expected(harness)
        assert published == expected
    finally:
        harness.close()
