# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Each image's front half started as it arrives, while the rest of its frame is on its way.

No rclpy here. A camera's image, once it is in, needs nothing of the other
cameras until the matching: its grey (decoded, rectified) image and its
features can be computed while the next camera's image is still being
transported and taken. :class:`EarlyFeatures` starts that work in the
matcher's detection pool as each image arrives, keyed by camera and stamp,
and hands the result to the frame's matching, which then waits only for the
images that came last. On two cores the cameras' detections hardly overlap
(the GIL, the executor's thread, the camera driver), so the work done before
the last image arrives comes off the image-to-points latency.

The matcher starts early only while its worker is idle: under overload a
frame set may be skipped, and its early work would take cores from the
frame being matched. A result is used only with the settings it was made
with (``token``: the node's config object, replaced by every parameter
change); otherwise the frame computes its own. Results nobody takes (a
skipped or incomplete set) are dropped: at most :data:`KEPT_PER_CAMERA` stay
per camera.
"""

from concurrent.futures import Executor, Future
import threading
from typing import Any, Callable

__all__ = ['EarlyFeatures', 'KEPT_PER_CAMERA']

#: Early results kept per camera (the newest ones; older ones are dropped).
KEPT_PER_CAMERA = 2


class EarlyFeatures:
    """
    Front halves (grey image and features) computed in ``pool`` as the images come in.

    Parameters
    ----------
    pool : concurrent.futures.Executor
        Where the work runs (the matcher's detection threads).
    front_half : callable
        ``front_half(camera, msg, token)``: the camera's result for that
        image under the settings ``token`` stands for.

    """

    def __init__(self, pool: Executor, front_half: Callable[[str, Any, Any], Any]) -> None:
        self._pool = pool
        self._front_half = front_half
        self._lock = threading.Lock()
        # {(camera, stamp_ns): (token, future)}, oldest first.
        self._pending: dict[tuple[str, int], tuple[Any, Future]] = {}
        self.started = 0
        self.used = 0

    def start(self, camera: str, stamp_ns: int, msg: Any, token: Any) -> None:
        """Start the front half of one camera's image (at once; nothing waits for it)."""
        try:
            future = self._pool.submit(self._front_half, camera, msg, token)
        except RuntimeError:
            return      # the pool is shut down: the node is going
        with self._lock:
            self._pending[(camera, stamp_ns)] = (token, future)
            self.started += 1
            mine = [key for key in self._pending if key[0] == camera]
            for key in mine[:-KEPT_PER_CAMERA]:
                self._pending.pop(key)[1].cancel()

    def take(self, camera: str, stamp_ns: int, token: Any) -> Future | None:
        """
        Return the future of that image's front half, or None (not started, other settings).

        Drops the camera's results of that stamp and older: the frame that
        takes them is the newest matched.
        """
        with self._lock:
            entry = self._pending.pop((camera, stamp_ns), None)
            for key in [k for k in self._pending if k[0] == camera and k[1] < stamp_ns]:
                self._pending.pop(key)[1].cancel()
        if entry is None or entry[0] is not token:
            return None
        self.used += 1
        return entry[1]

    def clear(self) -> None:
        """Drop every result not taken (the pairing restarted, the node is going)."""
        with self._lock:
            pending, self._pending = self._pending, {}
        for _, future in pending.values():
            future.cancel()
