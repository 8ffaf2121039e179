# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The background warm-up: numpy serves while it runs, the compiled kernels after."""

import threading

from stereo_normal_ros.core.kernels import runtime
from stereo_normal_ros.core.kernels.warmup import BackgroundWarmUp
from waiting import wait_until


def test_the_default_is_numpy_while_the_steps_run_and_numba_after():
    release = threading.Event()
    seen = []
    done = []

    def step():
        seen.append(runtime.default_backend())
        release.wait(30)

    warm = BackgroundWarmUp([('step', step)], done.append)
    assert runtime.default_backend() == 'numba'
    warm.start()
    assert warm.running and warm.serving == 'numpy'
    assert runtime.default_backend() == 'numpy'
    release.set()
    assert warm.wait(30)
    assert seen == ['numpy']
    assert warm.serving == 'numba' and runtime.default_backend() == 'numba'
    # The thread calls on_done after wait() returns: waited for, not assumed.
    wait_until(lambda: done, 'the warm-up to call on_done', 30)
    assert len(done) == 1 and done[0] >= 0.0


def test_a_failing_step_is_reported_and_the_others_still_run():
    failures, ran = [], []

    def broken():
        raise RuntimeError('LLVM ERROR')

    warm = BackgroundWarmUp([('broken', broken), ('fine', lambda: ran.append(1))],
                            lambda seconds: None, lambda name, exc: failures.append(name))
    warm.start()
    assert warm.wait(30)
    assert failures == ['broken'] and ran == [1]
    assert runtime.default_backend() == 'numba'


def test_cancel_gives_the_hold_back_at_once():
    release = threading.Event()
    warm = BackgroundWarmUp([('slow', lambda: release.wait(30))], lambda seconds: None)
    warm.start()
    assert runtime.default_backend() == 'numpy'
    warm.cancel()
    assert runtime.default_backend() == 'numba'
    release.set()
    assert warm.wait(30)


def test_explicit_backends_are_not_held():
    import numpy as np
    from stereo_normal_ros.core.kernels import matching

    runtime.serve_numpy('test', True)
    try:
        words = np.arange(8, dtype=np.uint64).reshape(2, 4)
        index = np.array([0, 1], dtype=np.int64)
        compiled = matching.pair_hamming_distances(words, words, index, index[::-1].copy(),
                                                   backend='numba')
        reference = matching.pair_hamming_distances(words, words, index, index[::-1].copy())
        np.testing.assert_array_equal(compiled, reference)
        assert matching.warm_up()['backend'] == 'numba'
    finally:
        runtime.serve_numpy('test', False)
