# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The kernels compiled in the background while their numpy references serve.

A node that compiled its numba kernels before answering would lose every
message of the first seconds (a first compilation takes 5-15 s, loading a
warm cache 1-2 s on a busy machine). :class:`BackgroundWarmUp` instead holds
the default backend at numpy (:func:`stereo_normal_ros.core.kernels.runtime.
serve_numpy`: the same bytes), runs the warm-up steps in a daemon thread and
releases the hold when they are done: the next call, i.e. the next message,
runs the compiled kernel. The thread never delays the process's exit (it is
a daemon, and the node's run loop ends the process without waiting for it).
"""

import threading
import time
from typing import Callable, Optional, Sequence, Tuple

from stereo_normal_ros.core.kernels.runtime import NUMBA_UNAVAILABLE, serve_numpy

__all__ = ['BackgroundWarmUp']


class BackgroundWarmUp:
    """
    Warm-up steps in a daemon thread; the numpy kernels serve until they are done.

    Parameters
    ----------
    steps : sequence of (str, callable)
        A name and a callable each, run in order; a step that raises is
        reported through ``on_step_failed`` and the others still run.
    on_done : callable
        Called (in the thread) with the seconds since :meth:`start` once
        every step has run and the compiled kernels serve.
    on_step_failed : callable, optional
        Called with the step's name and the exception.

    Attributes
    ----------
    serving : str
        'numpy' until the steps are done, then 'numba'.

    """

    def __init__(self, steps: Sequence[Tuple[str, Callable[[], object]]],
                 on_done: Callable[[float], None],
                 on_step_failed: Optional[Callable[[str, BaseException], None]] = None) -> None:
        self._steps = tuple(steps)
        self._on_done = on_done
        self._on_step_failed = on_step_failed
        self._thread: Optional[threading.Thread] = None
        self._finished = threading.Event()
        self._started = 0.0
        self.serving = 'numpy'

    @property
    def running(self) -> bool:
        """Return whether the steps are still running."""
        return self._thread is not None and not self._finished.is_set()

    def start(self) -> None:
        """Hold the default at numpy and start the thread (at once; nothing waits)."""
        if NUMBA_UNAVAILABLE or self._thread is not None:
            return
        serve_numpy(self, True)
        self._started = time.perf_counter()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name='stereo_normal_ros warm-up')
        self._thread.start()

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Wait until the steps are done; return whether they are."""
        if self._thread is None:
            return True
        return self._finished.wait(timeout)

    def cancel(self) -> None:
        """Give the hold back (at shutdown); a running step is left to the daemon thread."""
        serve_numpy(self, False)

    def _run(self) -> None:
        try:
            for name, step in self._steps:
                try:
                    step()
                except Exception as exc:    # noqa: B902 - the numpy kernel serves on
                    if self._on_step_failed is not None:
                        self._on_step_failed(name, exc)
        finally:
            serve_numpy(self, False)
            self.serving = 'numba'
            self._finished.set()
        self._on_done(time.perf_counter() - self._started)
