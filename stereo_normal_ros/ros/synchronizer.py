# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Exact-time synchronisation of the frames of several cameras.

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
"""

import collections

__all__ = ['ExactTimeSynchronizer']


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

    def __init__(self, names, queue_size=10):
        names = tuple(names)
        if len(names) < 2 or len(set(names)) != len(names):
            raise ValueError(f'names must be two or more distinct cameras, got {list(names)}')
        if int(queue_size) < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size!r}')
        self.names = names
        self.queue_size = int(queue_size)
        self.counts = collections.Counter()
        self._pending = collections.OrderedDict()       # stamp -> {name: frame}
        self._last_completed = None
        self._latest = {}                               # name -> newest stamp seen

    @property
    def pending(self):
        """Return the number of incomplete stamps waiting."""
        return len(self._pending)

    def unmatched(self):
        """Return the number of frames given up without their partners, all cameras."""
        return sum(v for k, v in self.counts.items() if k.startswith(('unmatched.', 'late.')))

    def add(self, name, stamp, frame):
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

    def restart(self):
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
