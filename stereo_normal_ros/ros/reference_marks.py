# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node's store of reference marks: the topic's and the file's.

No rclpy here. Marks arrive on ``reference_observations`` or come from the
``reference_observations_file`` parameter. A small file is read and checked
while the parameter update waits; a large one loads in a worker process
(:mod:`stereo_normal_ros.ros.worker`) and, if it cannot be used, the
parameter is set back. Marks that are broken or seen by fewer than three
cameras are counted by reason and left out.
"""

import os
from typing import Callable

import numpy as np

from stereo_normal_ros.ros.pointcloud import CloudFormatError, read_reference_observations
from stereo_normal_ros.ros.reporting import Reporter
from stereo_normal_ros.ros.worker import JobOutcome, load_observations_job, WorkerJob

__all__ = ['MARK_DROP_REASONS', 'ReferenceMarks', 'SYNC_OBSERVATIONS_FILE_BYTES',
           'check_observations_path', 'screen_marks']

#: Observation files up to this size are read and checked while the parameter
#: update waits (a few ms); larger ones load in a worker process.
SYNC_OBSERVATIONS_FILE_BYTES = 256 * 1024

#: Reasons a reference mark is not stored.
MARK_DROP_REASONS = ('non_finite', 'fewer_than_three_cameras')


def screen_marks(pixels: np.ndarray) -> tuple[np.ndarray, dict]:
    """
    Split reference marks into usable ones and counts of the others by reason.

    Parameters
    ----------
    pixels : ndarray, shape (M, n, 2)
        Marks in pixels, NaN (both coordinates) where a camera did not see one.

    Returns
    -------
    kept : ndarray, shape (K, n, 2)
        Marks whose every coordinate is finite or NaN in pairs, seen by three
        or more cameras.
    dropped : dict
        ``{reason: count}`` over :data:`MARK_DROP_REASONS`.

    """
    pixels = np.asarray(pixels, dtype=np.float64)
    nan = np.isnan(pixels)
    # A coordinate that is infinite, or one of u, v NaN without the other.
    broken = np.isinf(pixels).any(axis=(1, 2)) | (nan[..., 0] != nan[..., 1]).any(axis=1)
    seen = (~nan).all(axis=2).sum(axis=1)
    few = ~broken & (seen < 3)
    kept = pixels[~broken & ~few]
    return kept, {'non_finite': int(np.count_nonzero(broken)),
                  'fewer_than_three_cameras': int(np.count_nonzero(few))}


def check_observations_path(path: str) -> int:
    """Return the size of an observation file, or raise ValueError saying why not."""
    try:
        status = os.stat(path)
    except OSError as exc:
        raise ValueError(f'{path}: cannot be read ({exc.strerror or exc})') from None
    if not os.path.isfile(path):
        raise ValueError(f'{path}: is not a regular file')
    if not os.access(path, os.R_OK):
        raise ValueError(f'{path}: is not readable')
    return status.st_size


class ReferenceMarks:
    """
    The stored reference marks, from ``reference_observations`` and the file.

    Parameters
    ----------
    camera_names : sequence of str
        The rig's cameras (the marks' second axis).
    reporter : Reporter
        Counters and log lines.
    post : callable
        Runs a function in the node's executor thread (from a worker's thread).
    set_file_parameter : callable
        Sets ``reference_observations_file`` (to set it back after a failed load).

    Attributes
    ----------
    status : str
        The file's state for /diagnostics ('' when there is nothing to say).

    """

    def __init__(self, camera_names: tuple, reporter: Reporter,
                 post: Callable[[Callable], None],
                 set_file_parameter: Callable[[str], object]) -> None:
        self._camera_names = tuple(camera_names)
        self._reporter = reporter
        self._counts = reporter.counts
        self._post = post
        self._set_file_parameter = set_file_parameter
        self._topic: list[np.ndarray] = []
        self._file = np.empty((0, len(self._camera_names), 2))
        self._file_path = ''
        self._wanted_path = ''
        self._load: WorkerJob | None = None
        self.status = ''

    # -- the store --------------------------------------------------------

    def stored_count(self) -> int:
        """Return how many marks are stored, without joining them."""
        return self._file.shape[0] + sum(marks.shape[0] for marks in self._topic)

    def stored(self) -> np.ndarray:
        """Return every stored mark, shape (M, n, 2) px (NaN: not seen)."""
        return np.concatenate([self._file] + self._topic)

    def clear(self) -> int:
        """Forget every stored mark; return how many there were."""
        count = self.stored_count()
        self._topic = []
        self._file = self._file[:0]
        return count

    def on_observations(self, msg: object) -> None:
        """Store the usable marks of a ``reference_observations`` cloud."""
        try:
            observations = read_reference_observations(msg, self._camera_names)
        except CloudFormatError as exc:
            self._reporter.drop(exc.reason, f'reference_observations: {exc}')
            return
        self._counts['observation_messages_received'] += 1
        kept = self._screened(observations, 'reference_observations')
        if kept.shape[0]:
            self._topic.append(kept)

    def _screened(self, pixels: np.ndarray, source: str) -> np.ndarray:
        kept, dropped = screen_marks(pixels)
        for reason, count in dropped.items():
            if count:
                self._counts[f'marks_dropped.{reason}'] += count
                self._reporter.warn_throttled(
                    f'marks_dropped.{reason}',
                    f'{source}: dropped {count} reference marks ({reason})')
        return kept

    # -- the file ---------------------------------------------------------

    @property
    def loading(self) -> bool:
        """Whether a worker is loading a file."""
        return self._load is not None

    def stage(self, path: str) -> object:
        """
        Check a new ``reference_observations_file``; return its marks if read now.

        Returns None when nothing is to change, ``'clear'`` for '', an array
        of marks for a small file (read and checked here), or ``'load'`` for a
        large file, which a worker reads after the update. Raises ValueError
        for a file that cannot be used.
        """
        if path == self._file_path and not self.loading:
            return None
        if not path:
            return 'clear'
        size = check_observations_path(path)
        if size > SYNC_OBSERVATIONS_FILE_BYTES:
            return 'load'
        try:
            return load_observations_job(path, self._camera_names)
        except (ValueError, OSError) as exc:
            raise ValueError(f'reference_observations_file: {exc}') from None
        except (RecursionError, MemoryError, OverflowError) as exc:
            raise ValueError(f'reference_observations_file: {path}: cannot be read '
                             f'({type(exc).__name__})') from None

    def apply(self, staged: object, path: str, previous: str) -> None:
        """Apply what :meth:`stage` returned for ``path`` (``previous``: the old one)."""
        self._wanted_path = path
        if isinstance(staged, np.ndarray):
            self.cancel()
            self._set_file_marks(path, staged)
        elif isinstance(staged, str) and staged == 'clear':
            self.cancel()
            self._set_file_marks('', np.empty((0, len(self._camera_names), 2)))
        elif isinstance(staged, str) and staged == 'load':
            self._start_load(path, previous)

    def load_at_start(self, path: str) -> None:
        """Load the file the node starts with (a failure sets the parameter to '')."""
        self._wanted_path = path
        try:
            marks = self.stage(path)
        except ValueError as exc:
            self._file_failed(path, str(exc), revert_to='')
            return
        if isinstance(marks, np.ndarray):
            self._set_file_marks(path, marks)
        else:
            self._start_load(path, '')

    def cancel(self) -> None:
        """Stop a file's load in the worker, if one runs."""
        job, self._load = self._load, None
        if job is not None:
            job.cancel()

    def _start_load(self, path: str, previous: str) -> None:
        self.cancel()
        self.status = f'loading {path}'
        self._reporter.info(f'reference_observations_file: loading {path} in a worker')

        jobs: list[WorkerJob] = []

        def done(outcome: JobOutcome) -> None:
            self._post(lambda: self._file_loaded(jobs[0], path, previous, outcome))
        self._load = WorkerJob(
            'load_observations', {'path': path, 'camera_names': list(self._camera_names)},
            done)
        jobs.append(self._load)

    def _file_loaded(self, job: WorkerJob, path: str, previous: str,
                     outcome: JobOutcome) -> None:
        if self._load is job:
            self._load = None
        if self._wanted_path != path:
            return      # superseded while it loaded
        if outcome.ok:
            self._set_file_marks(path, outcome.value)
        else:
            self._file_failed(path, f'reference_observations_file: {outcome.error}',
                              revert_to=previous)

    def _file_failed(self, path: str, reason: str, revert_to: str) -> None:
        """Report a file that could not be loaded and set the parameter back."""
        self._counts['observation_files_rejected'] += 1
        self.status = f'{reason}; kept {revert_to or "no file"}'
        self._reporter.error(f'{reason}; reference_observations_file set back to '
                             f'{revert_to!r}')
        self._set_file_parameter(revert_to)

    def _set_file_marks(self, path: str, pixels: np.ndarray) -> None:
        kept = self._screened(pixels, path or 'file')
        self._file = kept
        self._file_path = path
        self.status = f'{kept.shape[0]} marks from {path}' if path else ''
        if path:
            self._reporter.info(f'loaded {kept.shape[0]} reference marks from {path}')
