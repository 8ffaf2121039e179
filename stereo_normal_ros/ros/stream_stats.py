# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What the matcher's streams did in one diagnostics period: rates, ages, stamp differences.

No rclpy here. :class:`StreamStats` is told of every image that arrives, every
frame set paired (its stamp difference) and every frame published (its
stamp); :meth:`StreamStats.take` returns the period's figures and starts the
next period. The age of a published frame is ``now - stamp`` on the node's
clock (ROS time: simulated time with a bag and ``use_sim_time``).
"""

import time
from typing import Callable, Dict, List, Optional

import numpy as np

__all__ = ['StreamStats']


class StreamStats:
    """
    Input and output rates, ages and stamp differences of one period.

    Parameters
    ----------
    names : sequence of str
        The cameras.
    clock_ns : callable
        Returns the node's time now, ns (the clock of the stamps).
    monotonic : callable
        Returns a steady time in seconds (the rates' period).

    Attributes
    ----------
    last_stamps : dict
        ``{camera: stamp of its newest image, ns}`` (cameras heard from).
    last_arrivals : dict
        ``{camera: monotonic time its newest image arrived, s}``.
    last_published_stamp : int or None
        Stamp of the newest frame published, ns.

    """

    def __init__(self, names: tuple, clock_ns: Callable[[], int] = time.time_ns,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self._names = tuple(names)
        self._clock_ns = clock_ns
        self._monotonic = monotonic
        self.last_stamps: Dict[str, int] = {}
        self.last_arrivals: Dict[str, float] = {}
        self.last_published_stamp: Optional[int] = None
        self._start()

    def _start(self) -> None:
        self._since = self._monotonic()
        self._arrived = dict.fromkeys(self._names, 0)
        self._published = 0
        self._ages_ns: List[int] = []
        self._differences_ns: List[int] = []

    def arrived(self, camera: str, stamp_ns: int) -> None:
        """Count an image of ``camera`` with stamp ``stamp_ns``."""
        self._arrived[camera] += 1
        self.last_stamps[camera] = stamp_ns
        self.last_arrivals[camera] = self._monotonic()

    def paired(self, difference_ns: int) -> None:
        """Record the largest stamp difference of a paired frame set."""
        self._differences_ns.append(int(difference_ns))

    def published(self, stamp_ns: int) -> None:
        """Record a published frame of stamp ``stamp_ns`` (its age is taken now)."""
        self._published += 1
        self._ages_ns.append(self._clock_ns() - int(stamp_ns))
        self.last_published_stamp = stamp_ns

    def take(self) -> dict:
        """Return the period's figures (rates in Hz, times in ms) and start a new period."""
        seconds = max(self._monotonic() - self._since, 1e-9)
        values = {f'input_rate_hz.{camera}': round(count / seconds, 2)
                  for camera, count in self._arrived.items()}
        values['output_rate_hz'] = round(self._published / seconds, 2)
        if self._ages_ns:
            ages = np.asarray(self._ages_ns, dtype=np.float64) * 1e-6
            values['age_ms.median'] = round(float(np.median(ages)), 2)
            values['age_ms.max'] = round(float(ages.max()), 2)
        if self._differences_ns:
            differences = np.asarray(self._differences_ns, dtype=np.float64) * 1e-6
            values['stamp_difference_ms.mean'] = round(float(differences.mean()), 3)
            values['stamp_difference_ms.max'] = round(float(differences.max()), 3)
        self._start()
        return values
