# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Waiting in tests: for an event, never for a guessed length of time.

Every wait ends as soon as what it waits for happens; its timeout is a hang
guard only (a loaded machine may be several times slower than a quiet one,
and a first start compiles the numba kernels), and it fails naming what did
not happen.
"""

import subprocess
import threading
import time
from typing import Callable, Optional

#: The hang guard of a wait for something that does happen on a working system.
HANG_GUARD_S = 300.0
#: What a node logs once it is configured and active (autostart): its DDS participant exists.
#: A test's own participant made after that finds the node with its first announcements; made
#: before, it learns of the node only at its next periodic announcement (Fast DDS with localhost
#: discovery: up to 3 s later, on every start).
NODE_ACTIVE_LINE = ']: activated'


def wait_until(predicate: Callable[[], object], what: str,
               timeout_s: float = HANG_GUARD_S, *,
               process: Optional[subprocess.Popen] = None,
               step: Callable[[], None] = lambda: time.sleep(0.02)) -> None:
    """
    Call `step` until `predicate()` is true; raise AssertionError naming `what` otherwise.

    Parameters
    ----------
    predicate : callable
        The event waited for.
    what : str
        The event in words, for the failure message.
    timeout_s : float, optional
        The hang guard, s.
    process : subprocess.Popen, optional
        A process the event depends on: its exit fails the wait at once.
    step : callable, optional
        What to do between two checks (sleep, or spin an executor once).

    """
    end = time.monotonic() + timeout_s
    while not predicate():
        if process is not None and process.poll() is not None:
            raise AssertionError(f'the process exited with code {process.returncode} '
                                 f'before {what}')
        if time.monotonic() >= end:
            raise AssertionError(f'timed out after {timeout_s:g} s (a hang guard) '
                                 f'waiting for {what}')
        step()


class OutputLines:
    """The stdout lines of a text-mode ``subprocess.Popen``, read as they come."""

    def __init__(self, process: subprocess.Popen):
        self.process = process
        self.lines = []
        self.ended = False      # the process closed its output
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        for line in self.process.stdout:
            with self._lock:
                self.lines.append(line)
        self.ended = True

    def text(self) -> str:
        """Return the output so far."""
        with self._lock:
            return ''.join(self.lines)

    def wait_for_line(self, *fragments: str, timeout_s: float = HANG_GUARD_S) -> str:
        """Wait for a line containing one of `fragments`; return it (AssertionError if none)."""
        def found():
            with self._lock:
                return next((line for line in self.lines
                             if any(f in line for f in fragments)), None)
        what = 'a line with ' + ' or '.join(map(repr, fragments))
        try:
            wait_until(lambda: found() or self.ended, what, timeout_s)
        except AssertionError as exc:
            raise AssertionError(f'{exc}; the output so far:\n{self.text()}') from None
        line = found()
        if line is None:
            raise AssertionError(f'the process closed its output (exit code '
                                 f'{self.process.wait()}) before {what}:\n{self.text()}')
        return line

    def finish(self, timeout_s: float = HANG_GUARD_S) -> str:
        """Wait for the process to exit (killed after the hang guard); return all output."""
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            self._thread.join()
            raise AssertionError(f'the process did not exit within {timeout_s:g} s (a hang '
                                 f'guard) and was killed; its output:\n{self.text()}') from None
        self._thread.join()
        return self.text()
