# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The newest-item worker: while it works, a newer item replaces the waiting one."""

import threading

from stereo_normal_ros.ros.frame_worker import NewestWorker


def test_items_submitted_while_busy_are_skipped_except_the_newest():
    release = threading.Event()
    started = threading.Event()
    done = []
    skipped = []

    def work(item):
        started.set()
        release.wait(10.0)
        done.append(item)

    worker = NewestWorker(work, lambda: skipped.append(1))
    try:
        worker.submit(0)
        assert started.wait(10.0)
        for item in range(1, 6):
            worker.submit(item)
        release.set()
        assert worker.idle(10.0)
        assert done == [0, 5] and len(skipped) == 4
    finally:
        worker.close()
    worker.submit(7)        # after close: ignored
    assert done == [0, 5]
