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
import sys
import time
from typing import Callable, Dict, Mapping, Optional, Protocol, Sequence

__all__ = ['Arrivals', 'DiagnosticReport', 'ERROR', 'LOG_THROTTLE_S', 'Logger', 'OK',
           'Progress', 'Reporter', 'WARN', 'shutdown_line', 'silence_text']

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
    alive : callable, optional
        Returns whether the logger may still be used (an rclpy context's
        ``ok``): once it is shut down, /rosout is gone, and the lines go to
        stderr in the console's format instead. None: always.
    name : str, optional
        The logger's name for those stderr lines.

    Attributes
    ----------
    counts : collections.Counter
        The node's counters (``dropped.<reason>`` among them).

    """

    def __init__(self, logger: Logger, *, drop_noun: str = 'message',
                 clock: Callable[[], float] = time.monotonic,
                 alive: Optional[Callable[[], bool]] = None, name: str = '') -> None:
        self.logger = logger
        self.clock = clock
        self.counts: collections.Counter[str] = collections.Counter()
        self._drop_noun = drop_noun
        self._last_warned: dict[str, float] = {}
        self._alive = alive
        self._name = name
        #: The last text of every drop reason (what /diagnostics quotes).
        self.last_drop: dict[str, str] = {}

    def is_alive(self) -> bool:
        """Return whether the logger (and the node's context) may still be used."""
        return self._alive is None or bool(self._alive())

    def _stderr(self, severity: str, text: str) -> None:
        print(f'[{severity}] [{time.time():.9f}] [{self._name}]: {text}', file=sys.stderr)

    def info(self, text: str) -> None:
        """Log ``text`` at info level."""
        if self.is_alive():
            self.logger.info(text)
        else:
            self._stderr('INFO', text)

    def warn(self, text: str) -> None:
        """Log ``text`` at warning level."""
        if self.is_alive():
            self.logger.warn(text)
        else:
            self._stderr('WARN', text)

    def error(self, text: str) -> None:
        """Log ``text`` at error level."""
        if self.is_alive():
            self.logger.error(text)
        else:
            self._stderr('ERROR', text)

    def warn_throttled(self, key: str, text: str, *, error: bool = False) -> None:
        """Log ``text`` at most once per :data:`LOG_THROTTLE_S` per ``key``."""
        now = self.clock()
        # A clock that went back (a looping bag) ends the throttle.
        if 0.0 <= now - self._last_warned.get(key, -math.inf) < LOG_THROTTLE_S:
            return
        self._last_warned[key] = now
        # Two call sites: rclpy refuses two severities from one.
        if not self.is_alive():
            self._stderr('ERROR' if error else 'WARN', text)
        elif error:
            self.logger.error(text)
        else:
            self.logger.warn(text)

    def drop(self, reason: str, text: str) -> None:
        """Count an input dropped for ``reason`` and warn (throttled per reason)."""
        self.counts[f'dropped.{reason}'] += 1
        self.last_drop[reason] = text
        self.warn_throttled(f'dropped.{reason}',
                            f'dropped a {self._drop_noun} ({reason}): {text}')

    def guarded(self, callback: Callable, *args: object) -> None:
        """
        Run a subscription callback; count and log what goes wrong, never raise.

        The line names the callback as the node's own (``_on_keypoints``
        for a handler's ``on_keypoints``). A callback that fails because the
        node is shutting down (its context is gone: publishing raises) is the
        shutdown, not an error: counted as ``interrupted_by_shutdown``, no line.
        """
        try:
            callback(*args)
        except Exception as exc:    # noqa: B902 - a message must never kill the node
            if not self.is_alive():
                self.counts['interrupted_by_shutdown'] += 1
                return
            self.counts['dropped.internal_error'] += 1
            name = '_' + callback.__name__.lstrip('_')
            self.warn_throttled(f'internal_error.{name}', f'{name} failed: {exc!r}',
                                error=True)


class Progress:
    """
    Whether a node's inputs arrive while it publishes nothing, over its last periods.

    The node calls :meth:`update` once per diagnostics period with its
    counters; the window is the last ``periods`` periods (fewer at the start).

    Parameters
    ----------
    periods : int
        Diagnostics periods a stall must last (2).

    """

    def __init__(self, periods: int = 2) -> None:
        self._history: collections.deque = collections.deque(maxlen=int(periods) + 1)
        self._history.append(None)

    def update(self, counts: Mapping[str, int], received: str, published: str,
               watch: Sequence[str] = ()) -> dict:
        """
        Record the counters of one period; return what changed over the window.

        Parameters
        ----------
        counts : mapping
            The node's counters now.
        received, published : str
            The names of its input and output counters.
        watch : sequence of str, optional
            More counters whose growth over the window is wanted.

        Returns
        -------
        dict
            ``received`` and ``published`` (how many over the window),
            ``stalled`` (inputs arrived, nothing was published) and
            ``drops`` (``{reason: count}`` over the window, most first)
            and ``grown`` (``{counter: growth}`` of ``watch``).

        """
        now = dict(counts)
        self._history.append(now)
        # ``periods`` periods ago (the node's start, all zero, early on).
        first = self._history[0] or {}

        def grown(key):
            return now.get(key, 0) - first.get(key, 0)
        drops = {k[len('dropped.'):]: grown(k) for k in now
                 if k.startswith('dropped.') and grown(k) > 0}
        got, sent = grown(received), grown(published)
        return {'received': got, 'published': sent, 'stalled': got > 0 and sent == 0,
                'drops': dict(sorted(drops.items(), key=lambda item: -item[1])),
                'grown': {key: grown(key) for key in watch}}


class Arrivals:
    """
    When each of a node's sources last sent something, and its last stamp.

    Parameters
    ----------
    names : sequence of str
        The sources (cameras).
    clock : callable, optional
        Seconds, monotonic (default ``time.monotonic``).

    """

    def __init__(self, names: Sequence[str], clock: Callable[[], float] = time.monotonic,
                 ) -> None:
        self._clock = clock
        self._started = clock()
        self.last_arrival = dict.fromkeys(names)
        self.last_stamp_s = dict.fromkeys(names)

    def arrived(self, name: str, stamp_s: Optional[float] = None) -> None:
        """Note that ``name`` sent something now (stamped ``stamp_s`` seconds)."""
        self.last_arrival[name] = self._clock()
        if stamp_s is not None:
            self.last_stamp_s[name] = stamp_s

    def silent(self, quiet_s: float) -> Dict[str, Optional[float]]:
        """
        Return ``{source: seconds since its last arrival, None: never}`` of the quiet ones.

        A source is quiet when it sent nothing for ``quiet_s`` (counted from
        the start for one that never sent).
        """
        now = self._clock()
        if now - self._started < quiet_s:
            return {}
        quiet: dict = {}
        for name, last in self.last_arrival.items():
            if last is None:
                quiet[name] = None
            elif now - last >= quiet_s:
                quiet[name] = now - last
        return quiet


def silence_text(quiet: Mapping[str, Optional[float]], what: str) -> str:
    """Return ``'no images from top yet; no images from right for 2.5 s'``."""
    return '; '.join(f'no {what} from {name} yet' if age is None else
                     f'no {what} from {name} for {age:.1f} s' for name, age in quiet.items())


def shutdown_line(counts: dict) -> str:
    """Return the line a node logs when it shuts down: its counters, sorted."""
    summary = ', '.join(f'{k} {v}' for k, v in sorted(counts.items())) or 'nothing'
    return f'shutting down; counts: {summary}'
