# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What a node says: counters, drops by reason, throttled log lines, diagnostics.

Pure Python (no rclpy): a :class:`Reporter` wraps any logger with ``info``,
``warn`` and ``error`` methods (a node's ``get_logger()``), and the handlers
of both nodes count and log through it. A :class:`DiagnosticReport` is what
a node's ``/diagnostics`` status says; the node shell turns it into a
``DiagnosticArray``.
"""

import collections
from dataclasses import dataclass, field
import math
import time
from typing import Callable, Protocol

__all__ = ['DiagnosticReport', 'ERROR', 'LOG_THROTTLE_S', 'Logger', 'OK', 'Reporter', 'WARN',
           'shutdown_line']

#: The levels of diagnostic_msgs/DiagnosticStatus (its ``byte`` constants).
OK, WARN, ERROR = b'\x00', b'\x01', b'\x02'

#: A throttled line is logged at most once per this many seconds per key.
LOG_THROTTLE_S = 5.0


class Logger(Protocol):
    """What a Reporter needs of a logger (an rclpy node's logger has it)."""

    def info(self, message: str) -> object:
        """Log at info level."""

    def warn(self, message: str) -> object:
        """Log at warning level."""

    def error(self, message: str) -> object:
        """Log at error level."""


@dataclass
class DiagnosticReport:
    """
    One node's ``/diagnostics`` status, before it is a message.

    Attributes
    ----------
    level : bytes
        :data:`OK`, :data:`WARN` or :data:`ERROR`.
    message : str
        The status line.
    values : dict
        Key to value (published as strings), in order.

    """

    level: bytes
    message: str
    values: dict = field(default_factory=dict)


class Reporter:
    """
    A node's counters and log lines: drops by reason, throttled warnings.

    Parameters
    ----------
    logger : Logger
        Where the lines go.
    drop_noun : str
        What a dropped input is called in the log ('message', 'frame').
    clock : callable, optional
        Returns the time in seconds the throttles run on (the node's clock,
        simulated time included); ``time.monotonic`` by default.

    Attributes
    ----------
    counts : collections.Counter
        The node's counters (``dropped.<reason>`` among them).

    """

    def __init__(self, logger: Logger, *, drop_noun: str = 'message',
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.clock = clock
        self.counts: collections.Counter[str] = collections.Counter()
        self._drop_noun = drop_noun
        self._last_warned: dict[str, float] = {}

    def info(self, text: str) -> None:
        """Log ``text`` at info level."""
        self.logger.info(text)

    def warn(self, text: str) -> None:
        """Log ``text`` at warning level."""
        self.logger.warn(text)

    def error(self, text: str) -> None:
        """Log ``text`` at error level."""
        self.logger.error(text)

    def warn_throttled(self, key: str, text: str, *, error: bool = False) -> None:
        """Log ``text`` at most once per :data:`LOG_THROTTLE_S` per ``key``."""
        now = self.clock()
        # A clock that went back (a looping bag) ends the throttle.
        if 0.0 <= now - self._last_warned.get(key, -math.inf) < LOG_THROTTLE_S:
            return
        self._last_warned[key] = now
        # Two call sites: rclpy refuses two severities from one.
        if error:
            self.logger.error(text)
        else:
            self.logger.warn(text)

    def drop(self, reason: str, text: str) -> None:
        """Count an input dropped for ``reason`` and warn (throttled per reason)."""
        self.counts[f'dropped.{reason}'] += 1
        self.warn_throttled(f'dropped.{reason}',
                            f'dropped a {self._drop_noun} ({reason}): {text}')

    def guarded(self, callback: Callable, *args: object) -> None:
        """
        Run a subscription callback; count and log what goes wrong, never raise.

        The line names the callback as the node's own (``_on_keypoints``
        for a handler's ``on_keypoints``).
        """
        try:
            callback(*args)
        except Exception as exc:    # noqa: B902 - a message must never kill the node
            self.counts['dropped.internal_error'] += 1
            name = '_' + callback.__name__.lstrip('_')
            self.warn_throttled(f'internal_error.{name}', f'{name} failed: {exc!r}',
                                error=True)


def shutdown_line(counts: dict) -> str:
    """Return the line a node logs when it shuts down: its counters, sorted."""
    summary = ', '.join(f'{k} {v}' for k, v in sorted(counts.items())) or 'nothing'
    return f'shutting down; counts: {summary}'
