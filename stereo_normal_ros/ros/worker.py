# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Long jobs of the node, run in a worker process of their own.

A principal-point correction over many marks, or the loading of a large
observation file, takes seconds of CPU. In the node's process it would hold
the GIL and stall triangulation (a thread is not enough); in a worker process
it does not. :class:`WorkerJob` starts ``python -m stereo_normal_ros.ros.worker``,
sends it one job (a name from :data:`JOBS` and its keyword arguments,
pickled over stdin) and reads the pickled outcome in a thread of its own, then
calls ``on_done(outcome)`` from that thread. The worker runs in a session of
its own, so a terminal's Ctrl-C (SIGINT to the foreground process group) never
reaches it; it also ignores SIGINT, and it ends when its job is done or its
parent closes the pipe.

The job functions are plain functions of arrays (no rclpy in the worker).
"""

from collections.abc import Callable, Mapping, Sequence
import json
import os
import pickle
import signal
import subprocess
import sys
import threading
from typing import Any

import numpy as np

__all__ = ['JOBS', 'JobOutcome', 'WorkerJob', 'correction_job', 'load_observations_job']


class JobOutcome:
    """
    What a worker job returned: a value, or the error that a user should read.

    Attributes
    ----------
    value : object
        The job's return value (None on error).
    error : str
        Empty on success, else one line saying what went wrong.

    """

    def __init__(self, value: Any = None, error: str = '') -> None:
        self.value = value
        self.error = error

    @property
    def ok(self) -> bool:
        """Return whether the job succeeded."""
        return not self.error


def load_observations_job(path: str, camera_names: Sequence[str]) -> np.ndarray:
    """
    Read an observation file and return its marks in pixels.

    Parameters
    ----------
    path : str
        The observation file (:mod:`stereo_normal_ros.core.observations`).
    camera_names : sequence of str
        The node's cameras; the file's must be among them.

    Returns
    -------
    ndarray, shape (M, n, 2)
        Pixel coordinates per mark and node camera, NaN where unseen.

    Raises
    ------
    ValueError, OSError
        If the file cannot be read or is not a valid observation file.

    """
    from stereo_normal_ros.core.observations import read_observations
    loaded = read_observations(path)
    camera_names = list(camera_names)
    unknown = sorted(set(loaded.camera_names) - set(camera_names))
    if unknown:
        raise ValueError(f'{path}: cameras {unknown} are not in camera_names {camera_names}')
    # The file's offsets are relative to its principal points: make them pixels.
    pixels = np.full((len(loaded.mark_ids), len(camera_names), 2), np.nan)
    for column, name in enumerate(loaded.camera_names):
        pixels[:, camera_names.index(name)] = \
            loaded.observations[:, column] + loaded.principal_points[column]
    return pixels


def correction_job(offsets: np.ndarray, centres: np.ndarray, anchors: np.ndarray,
                   iterations: int, camera_names: Sequence[str], pair: tuple[int, int],
                   report_file: str = '', weighting: str = 'none') -> dict[str, Any]:
    """
    Run the principal-point correction of the node (digital model).

    Parameters
    ----------
    offsets : ndarray, shape (M, n, 2)
        Marks relative to the current principal points, px (NaN where unseen).
    centres : ndarray, shape (n, 2)
        The current principal points, px.
    anchors : ndarray, shape (n, 2)
        Camera centres along the image axes, m.
    iterations : int
        Gauss-Newton iterations after the first step.
    camera_names : sequence of str
        Names of the n cameras.
    pair : tuple of 2 int
        Indices of the triangulating pair, whose gauge is fixed.
    report_file : str, optional
        Where to write the full JSON report ('' for nowhere).
    weighting : {'none', 'gradient'}, optional
        Weighting of the concurrency determinants (gradient for noisy tracks).

    Returns
    -------
    dict
        ``increments`` (n, 2) px to add to the corrections, and ``summary``:
        the solver's small figures (condition number, rank, gauge, marks).

    """
    from stereo_normal_ros.core.correction import correct_principal_points
    from stereo_normal_ros.core.gauge import pair_referenced_corrections
    names = list(camera_names)
    result = correct_principal_points(
        offsets, centres, anchors=anchors, model='digital', iterations=iterations,
        camera_names=names, weighting=weighting)
    increments = pair_referenced_corrections(result.corrections, result.gauge, anchors, pair)
    summary = {
        'condition_number': float(result.condition_number),
        'minimum_norm_increments': {
            name: [float(v) for v in result.corrections[index]]
            for index, name in enumerate(names)},
    }
    if report_file:
        report = result.to_dict()
        report['increments'] = {name: [float(v) for v in increments[index]]
                                for index, name in enumerate(names)}
        report['gauge_reference'] = [names[i] for i in pair]
        report['marks'] = int(offsets.shape[0])
        tmp = f'{report_file}.tmp{os.getpid()}'
        with open(tmp, 'w', encoding='utf-8') as stream:
            json.dump(report, stream)
        os.replace(tmp, report_file)
    return {'increments': increments, 'summary': summary}


#: The jobs a worker can run, by name.
JOBS = {'correction': correction_job, 'load_observations': load_observations_job}


class WorkerJob:
    """
    One job in a worker process, awaited by a thread of the caller's.

    Parameters
    ----------
    name : str
        A key of :data:`JOBS`.
    kwargs : dict
        Its keyword arguments (picklable: arrays, numbers, strings).
    on_done : callable
        Called once with the :class:`JobOutcome`, from the waiting thread,
        unless the job was cancelled.

    """

    def __init__(self, name: str, kwargs: Mapping[str, Any],
                 on_done: Callable[[JobOutcome], object]) -> None:
        if name not in JOBS:
            raise ValueError(f'unknown worker job {name!r}; known: {", ".join(JOBS)}')
        self.name = name
        self._on_done = on_done
        self._cancelled = False
        payload = pickle.dumps((name, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        self._process = subprocess.Popen(
            [sys.executable, '-m', 'stereo_normal_ros.ros.worker'],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            start_new_session=True, env=_worker_environment())
        self._thread = threading.Thread(target=self._wait, args=(payload,), daemon=True,
                                        name=f'worker-{name}')
        self._thread.start()

    def _wait(self, payload):
        try:
            out, err = self._process.communicate(payload)
        except (OSError, ValueError) as exc:
            outcome = JobOutcome(error=f'the {self.name} worker failed: {exc}')
        else:
            outcome = _decode(self.name, self._process.returncode, out, err)
        if not self._cancelled:
            self._on_done(outcome)

    def cancel(self, timeout_s: float = 2.0) -> None:
        """Stop the worker (SIGTERM, then SIGKILL); ``on_done`` is not called."""
        self._cancelled = True
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._thread.join(timeout=timeout_s)


def _worker_environment():
    """Return the environment for the worker: this process's, importing this package."""
    environment = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    environment['PYTHONPATH'] = os.pathsep.join(
        [root] + [p for p in environment.get('PYTHONPATH', '').split(os.pathsep) if p])
    return environment


def _decode(name, returncode, out, err):
    """Turn the worker's exit code and output into a JobOutcome."""
    try:
        status, value = pickle.loads(out) if out else ('crash', None)
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError) as exc:
        status, value = 'crash', f'unreadable output ({exc})'
    if status == 'ok':
        return JobOutcome(value=value)
    if status == 'user_error':
        return JobOutcome(error=value)
    if status == 'internal_error':
        return JobOutcome(error=f'the {name} job failed with an internal error: {value}')
    tail = err.decode('utf-8', 'replace').strip().splitlines()[-1:] if err else []
    why = value or (tail[0] if tail else 'no output')
    return JobOutcome(error=f'the {name} worker exited with code {returncode}: {why}')


def _run(stdin, stdout):
    """Run one job read from ``stdin``; write its pickled outcome to ``stdout``."""
    try:
        name, kwargs = pickle.load(stdin)
        value = ('ok', JOBS[name](**kwargs))
    except (ValueError, OSError) as exc:
        value = ('user_error', str(exc))
    except Exception as exc:    # noqa: B902 - reported to the node, which stays up
        value = ('internal_error', repr(exc))
    pickle.dump(value, stdout, protocol=pickle.HIGHEST_PROTOCOL)
    stdout.flush()


if __name__ == '__main__':
    # In a session of its own already; ignore SIGINT as well, should one come.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _run(sys.stdin.buffer, sys.stdout.buffer)
