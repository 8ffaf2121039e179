# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Exact-time and approximate-time synchronisation of the frames of several cameras.

A hardware-synchronised stereo driver stamps the images of one exposure
identically. `ExactTimeSynchronizer` collects frames by stamp and hands out
the set once every camera's frame of that stamp has arrived. Pure Python (no
rclpy): the matcher node feeds it from its subscriptions.

What it does with frames that never complete a set:

- When a set completes, every older incomplete set is given up: each
  camera's frames arrive in order, so a camera that has delivered a newer
  stamp will not deliver an older one.
- At most ``queue_size`` incomplete stamps are kept; a new stamp beyond that
  gives up the oldest.
- A second frame with the stamp of a pending one replaces it.
- A frame older than its own camera's previous one means time went back
  (a bag looped, a driver restarted): everything pending is given up and
  the synchroniser starts afresh (counted as ``time_jumps``).

Each given-up frame is counted, per camera, as a frame without its partner.

Cameras without a common trigger stamp one exposure 1-20 ms apart:
`ApproximateTimeSynchronizer` pairs each frame of a reference camera with
the other cameras' frames nearest in time, within a tolerance, one to one
and in order (message_filters' ApproximateTime policy is its model).
"""

import collections
from collections.abc import Iterable
from typing import Any

__all__ = ['ApproximateTimeSynchronizer', 'ExactTimeSynchronizer']


class ExactTimeSynchronizer:
    """
    Pair frames of several cameras by identical stamps.

    Parameters
    ----------
    names : sequence of str
        The cameras (two or more, distinct).
    queue_size : int
        Most incomplete stamps kept (>= 1).

    Attributes
    ----------
    counts : collections.Counter
        ``sets_completed``, ``duplicates``, ``time_jumps``,
        ``unmatched.<camera>`` (frames given up without their partners),
        ``late.<camera>`` (frames at or before a completed set's stamp,
        dropped on arrival).

    """

    def __init__(self, names: Iterable[str], queue_size: int = 10) -> None:
        names = tuple(names)
        if len(names) < 2 or len(set(names)) != len(names):
            raise ValueError(f'names must be two or more distinct cameras, got {list(names)}')
        if int(queue_size) < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size!r}')
        self.names = names
        self.queue_size = int(queue_size)
        self.counts: collections.Counter[str] = collections.Counter()
        # stamp -> {name: frame}
        self._pending: collections.OrderedDict[Any, dict[str, Any]] = collections.OrderedDict()
        self._last_completed: Any = None
        self._latest: dict[str, Any] = {}                               # name -> newest stamp seen

    @property
    def pending(self) -> int:
        """Return the number of incomplete stamps waiting."""
        return len(self._pending)

    def unmatched(self) -> int:
        """Return the number of frames given up without their partners, all cameras."""
        return sum(v for k, v in self.counts.items() if k.startswith(('unmatched.', 'late.')))

    def add(self, name: str, stamp: Any, frame: Any) -> dict[str, Any] | None:
        """
        Add one camera's frame; return the complete set it finishes, if any.

        Parameters
        ----------
        name : str
            The camera, one of `names`.
        stamp : int or tuple
            The frame's stamp (e.g. nanoseconds, or ``(sec, nanosec)``);
            stamps must be ordered like time.
        frame : object
            Anything; returned in the set.

        Returns
        -------
        dict str -> object or None
            ``{camera: frame}`` for every camera when this frame completes
            its stamp, else None.

        Raises
        ------
        ValueError
            If `name` is not one of the cameras.

        """
        if name not in self.names:
            raise ValueError(f'unknown camera {name!r}; cameras: {", ".join(self.names)}')
        previous = self._latest.get(name)
        if previous is not None and stamp < previous:
            # This camera went back in time (a bag looped, a driver restarted):
            # start afresh rather than drop its frames from now on.
            self.counts['time_jumps'] += 1
            for older in list(self._pending):
                self._give_up(older)
            self._latest.clear()
            self._last_completed = None
        self._latest[name] = stamp
        if self._last_completed is not None and stamp <= self._last_completed:
            self.counts[f'late.{name}'] += 1
            return None
        frames = self._pending.get(stamp)
        if frames is None:
            frames = self._pending[stamp] = {}
            self._keep_sorted(stamp)
            while len(self._pending) > self.queue_size:
                self._give_up(next(iter(self._pending)))
            if stamp not in self._pending:      # the new stamp was the oldest
                self.counts[f'unmatched.{name}'] += 1
                return None
        if name in frames:
            self.counts['duplicates'] += 1
        frames[name] = frame
        if len(frames) < len(self.names):
            return None
        for older in [s for s in self._pending if s < stamp]:
            self._give_up(older)
        del self._pending[stamp]
        self._last_completed = stamp
        self.counts['sets_completed'] += 1
        return frames

    def restart(self) -> None:
        """Give up every pending stamp and forget the stamps seen (time went back)."""
        for older in list(self._pending):
            self._give_up(older)
        self._latest.clear()
        self._last_completed = None

    def _keep_sorted(self, stamp):
        """Keep the pending stamps in increasing order after adding `stamp` at the end."""
        keys = list(self._pending)
        if len(keys) > 1 and stamp < keys[-2]:
            for key in sorted(keys):
                self._pending.move_to_end(key)

    def _give_up(self, stamp):
        for name in self._pending.pop(stamp):
            self.counts[f'unmatched.{name}'] += 1


class ApproximateTimeSynchronizer:
    """
    Pair each reference frame with the other cameras' nearest frames within a tolerance.

    A reference frame is decided as soon as no frame still to come can be
    nearer to it: every other camera has delivered a frame at or after its
    stamp, or the camera's shortest recent frame interval shows that its
    next frame would be farther than the one it has. The nearest frame of
    each other camera is taken when it lies within the tolerance and is not
    nearer to a later reference frame already waiting; otherwise the
    reference frame has no partner. Frames are used once, in order: frames
    of a camera older than its partner in a set are given up, and so are
    frames too old to pair with any reference frame still to come.

    Parameters
    ----------
    names : sequence of str
        The cameras (two or more, distinct).
    reference : str
        The camera whose frames are paired (the published stamp is its).
    tolerance_ns : int
        Largest stamp difference in a set, ns (> 0).
    queue_size : int
        Most frames kept waiting per camera (>= 1).

    Attributes
    ----------
    counts : collections.Counter
        ``sets_completed``, ``time_jumps``, ``unmatched.<camera>``.
    last_stamps : dict
        ``{camera: newest stamp received, ns}`` (cameras heard from).

    """

    def __init__(self, names: Iterable[str], reference: str, tolerance_ns: int,
                 queue_size: int = 10) -> None:
        names = tuple(names)
        if len(names) < 2 or len(set(names)) != len(names):
            raise ValueError(f'names must be two or more distinct cameras, got {list(names)}')
        if reference not in names:
            raise ValueError(f'reference {reference!r} is not one of {list(names)}')
        if int(tolerance_ns) <= 0 or int(queue_size) < 1:
            raise ValueError(f'tolerance_ns must be > 0 and queue_size >= 1, got '
                             f'{tolerance_ns!r}, {queue_size!r}')
        self.names = names
        self.reference = reference
        self.tolerance_ns = int(tolerance_ns)
        self.queue_size = int(queue_size)
        self.counts: collections.Counter[str] = collections.Counter()
        self.last_stamps: dict[str, int] = {}
        self._others = tuple(n for n in names if n != reference)
        self._queues: dict[str, collections.deque[tuple[int, Any]]] = {
            n: collections.deque() for n in names}     # (stamp, frame)
        self._intervals: dict[str, collections.deque[int]] = {
            n: collections.deque(maxlen=8) for n in names}

    @property
    def pending(self) -> int:
        """Return the number of frames waiting, all cameras."""
        return sum(len(q) for q in self._queues.values())

    def unmatched(self) -> int:
        """Return the number of frames given up without their partners, all cameras."""
        return sum(v for k, v in self.counts.items() if k.startswith('unmatched.'))

    def restart(self) -> None:
        """Give up every waiting frame; forget the stamps and intervals seen (time went back)."""
        for name, queue in self._queues.items():
            if queue:
                self.counts[f'unmatched.{name}'] += len(queue)
            queue.clear()
            self._intervals[name].clear()
        self.last_stamps.clear()

    def add(self, name: str, stamp: int, frame: Any) -> list[tuple[dict[str, Any], int]]:
        """
        Add one camera's frame; return the sets it decides.

        Parameters
        ----------
        name : str
            The camera, one of `names`.
        stamp : int
            The frame's stamp, ns.
        frame : object
            Anything; returned in the sets.

        Returns
        -------
        list of (dict, int)
            ``({camera: frame}, largest stamp difference from the reference
            frame in ns)`` for every set completed, oldest first.

        """
        if name not in self.names:
            raise ValueError(f'unknown camera {name!r}; cameras: {", ".join(self.names)}')
        stamp = int(stamp)
        previous = self.last_stamps.get(name)
        if previous is not None and stamp < previous:
            self.counts['time_jumps'] += 1
            for camera, queue in self._queues.items():
                self.counts[f'unmatched.{camera}'] += len(queue)
                queue.clear()
                self._intervals[camera].clear()
            self.last_stamps.clear()
            previous = None
        if previous is not None:
            self._intervals[name].append(stamp - previous)
        self.last_stamps[name] = stamp
        queue = self._queues[name]
        queue.append((stamp, frame))
        while len(queue) > self.queue_size:
            queue.popleft()
            self.counts[f'unmatched.{name}'] += 1
        sets = []
        while self._queues[self.reference]:
            decided = self._decide()
            if decided is None:
                break
            if decided is not False:
                sets.append(decided)
        self._forget_old()
        return sets

    def _nearest(self, camera, stamp):
        """Return the nearest frame index of `camera` to `stamp`, None (none), or ... (wait)."""
        queue = self._queues[camera]
        before = None
        for index, (other, _) in enumerate(queue):
            if other >= stamp:
                if before is not None and stamp - queue[before][0] <= other - stamp:
                    return before
                return index
            before = index
        latest = self.last_stamps.get(camera)
        if latest is not None and latest >= stamp:
            return before       # the frames at or after it were used or given up
        intervals = self._intervals[camera]
        shortest = min(intervals) if intervals else 0
        anchor = queue[before][0] if before is not None else latest
        if anchor is None:
            return ...
        # Nearer than the frame it has (if any), or within the tolerance?
        bound = self.tolerance_ns + 1 if before is None else min(stamp - anchor,
                                                                 self.tolerance_ns + 1)
        if shortest > 0 and anchor + shortest - stamp >= bound:
            # Its next frame comes after the tolerance, or farther than this one.
            return before
        return ...

    def _decide(self):
        """Decide the oldest reference frame: a set, False (no partner) or None (wait)."""
        references = self._queues[self.reference]
        stamp, frame = references[0]
        chosen = {}
        for camera in self._others:
            index = self._nearest(camera, stamp)
            if index is ...:
                return None
            chosen[camera] = index
        partnered = True
        for camera, index in chosen.items():
            if index is None:
                partnered = False
                break
            other = self._queues[camera][index][0]
            difference = abs(other - stamp)
            later = [s for s, _ in list(references)[1:] if abs(s - other) < difference]
            if difference > self.tolerance_ns or later:
                partnered = False
                break
        references.popleft()
        if not partnered:
            self.counts[f'unmatched.{self.reference}'] += 1
            return False
        frames = {self.reference: frame}
        spread = 0
        for camera, index in chosen.items():
            queue = self._queues[camera]
            for _ in range(index):
                queue.popleft()
                self.counts[f'unmatched.{camera}'] += 1
            other, frames[camera] = queue.popleft()
            spread = max(spread, abs(other - stamp))
        self.counts['sets_completed'] += 1
        return frames, spread

    def _forget_old(self):
        """Give up frames too old to pair with any reference frame still to come."""
        references = self._queues[self.reference]
        if references:
            earliest = references[0][0]
        elif self.reference in self.last_stamps:
            earliest = self.last_stamps[self.reference] + 1
        else:
            return
        for camera in self._others:
            queue = self._queues[camera]
            while queue and queue[0][0] < earliest - self.tolerance_ns:
                queue.popleft()
                self.counts[f'unmatched.{camera}'] += 1
