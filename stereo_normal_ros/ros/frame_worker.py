# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Work on the newest item only: a camera faster than the matcher is skipped, not queued.

No rclpy here. :class:`NewestWorker` runs a function on items in a thread
of its own. While it works on one item, at most one more waits: a newer
item replaces the waiting one (the replaced one is reported to ``on_skip``).
So the matcher always matches the newest complete frame set, and the age of
what it publishes stays bounded by about two frame times however fast the
camera is, where a queue in front of it would let the age grow.
"""

import threading
from typing import Any, Callable

__all__ = ['NewestWorker']


class NewestWorker:
    """
    Run ``work(item)`` in a thread for the newest submitted item.

    Parameters
    ----------
    work : callable
        Takes one item; runs in the worker thread (exceptions are its own
        to handle: one escaping stops nothing but is passed to ``on_error``).
    on_skip : callable
        Called (in the submitting thread) with no argument for each waiting
        item replaced by a newer one.
    name : str
        The thread's name.

    Attributes
    ----------
    busy : bool
        Whether an item is being worked on.

    """

    def __init__(self, work: Callable[[object], None], on_skip: Callable[[], None],
                 name: str = 'worker') -> None:
        self._work = work
        self._on_skip = on_skip
        self._condition = threading.Condition()
        self._waiting: Any = None
        self._has_waiting = False
        self._closed = False
        self.busy = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: object) -> None:
        """Hand over ``item``; it replaces an item still waiting."""
        with self._condition:
            if self._closed:
                return
            skipped = self._has_waiting
            self._waiting, self._has_waiting = item, True
            self._condition.notify_all()
        if skipped:
            self._on_skip()

    @property
    def idle_now(self) -> bool:
        """Whether nothing is being worked on or waiting, at this moment."""
        return not self.busy and not self._has_waiting

    def idle(self, timeout: float | None = None) -> bool:
        """Wait until nothing is waiting or being worked on; return whether so."""
        with self._condition:
            return self._condition.wait_for(
                lambda: not self.busy and not self._has_waiting, timeout)

    def close(self, wait: bool = True) -> None:
        """Drop a waiting item and stop the thread (after the current item; ``wait``: join it)."""
        with self._condition:
            self._closed = True
            self._has_waiting, self._waiting = False, None
            self._condition.notify_all()
        if wait and self._thread is not threading.current_thread():
            self._thread.join()

    def _run(self) -> None:
        while True:
            with self._condition:
                self._condition.wait_for(lambda: self._has_waiting or self._closed)
                if self._closed:
                    return
                item, self._waiting, self._has_waiting = self._waiting, None, False
                self.busy = True
            try:
                self._work(item)
            finally:
                with self._condition:
                    self.busy = False
                    self._condition.notify_all()
