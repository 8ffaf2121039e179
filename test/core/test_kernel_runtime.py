# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""What the kernels share: two threads, per-thread scratch, read-only input, backends."""

import threading

import numpy as np
import pytest

from stereo_normal_ros.core.kernels import runtime


def test_two_threads_take_every_chunk_once_and_pass_errors_on():
    seen = []

    def work(start, stop):
        seen.extend(range(start, stop))
        return stop - start
    for count, chunk in ((1, 5), (100, 7), (100000, 4096)):
        seen.clear()
        assert sum(runtime.run_in_two_threads(work, count, chunk)) == count
        assert sorted(seen) == list(range(count))
    assert runtime.run_in_two_threads(work, 0, 16) == []

    def failing(start, stop):
        raise ZeroDivisionError(f'chunk {start}')
    with pytest.raises(ZeroDivisionError, match='chunk'):
        runtime.run_in_two_threads(failing, 64, 8)
    # Callers in other threads at the same time: each gets its own results.
    results = {}

    def caller(name):
        results[name] = sorted(runtime.run_in_two_threads(lambda a, b: (name, a), 50000, 128))
    threads = [threading.Thread(target=caller, args=(name,)) for name in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert results == {name: [(name, a) for a in range(0, 50000, 128)] for name in range(4)}


def test_scratch_arrays_are_per_thread_and_grow_but_never_shrink():
    scratch = runtime.ThreadScratch()
    first = scratch.array('a', (10, 5), np.float32, minimum=64)
    assert first.shape == (10, 5) and first.dtype == np.float32
    assert np.shares_memory(scratch.array('a', (64, 5), np.float32), first)
    grown = scratch.array('a', (100, 5), np.float32)
    assert grown.shape == (100, 5) and not np.shares_memory(grown, first)
    assert np.shares_memory(scratch.array('a', (3, 5), np.float32), grown)
    other = {}
    thread = threading.Thread(target=lambda: other.update(a=scratch.array('a', (3, 5))))
    thread.start()
    thread.join(timeout=30)
    assert not np.shares_memory(other['a'], grown)


def test_read_only_keeps_the_data_and_never_changes_the_caller_flags():
    array = np.arange(6.0)
    view = runtime.read_only(array)
    assert not view.flags.writeable and array.flags.writeable
    assert np.shares_memory(view, array)
    assert runtime.read_only(view) is view


def test_backends_and_the_numba_requirement():
    assert runtime.backend_or_default(None) == runtime.default_backend()
    assert runtime.backend_or_default('numpy') == 'numpy'
    with pytest.raises(ValueError, match='backend must be one of'):
        runtime.backend_or_default('cuda')
    if runtime.numba is not None:
        runtime.require_numba()
        assert runtime.default_backend() == 'numba'


def _plus_one(x):
    return x + 1


def test_a_warm_up_calls_the_kernels_and_tells_whether_anything_compiled():
    calls = []
    if runtime.numba is None:
        report = runtime.warm_up_kernels(lambda: calls.append(1), ())
        assert report['backend'] == 'numpy' and calls == []
        assert report['reason'] == runtime.NUMBA_UNAVAILABLE
        return
    # Not cached on disk: every first call of a type compiles.
    kernel = runtime.numba.njit(cache=False)(_plus_one)
    report = runtime.warm_up_kernels(lambda: calls.append(kernel(1)), (kernel,))
    assert calls == [2]
    assert report['backend'] == 'numba' and report['version'] == runtime.numba.__version__
    assert report['loaded_from_cache'] is False and report['seconds'] > 0.0
    assert report['cache_error'] == runtime.cache_error()
