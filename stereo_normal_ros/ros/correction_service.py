# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node's ``~/correct_principal_points`` and ``~/clear_observations``.

No rclpy here. :class:`CorrectionService` gathers the stored marks and, as
``correction_source`` says, the drift window's tracks, starts the
principal-point correction (:func:`stereo_normal_ros.ros.worker.correction_job`)
in a worker process, and applies its result as one atomic update of every
``cameras.<name>.principal_point_correction``. The node shell awaits the
worker and answers the service.
"""

from typing import Any, Callable, Mapping

import numpy as np

from stereo_normal_ros.ros.camera_model import rectify_points
from stereo_normal_ros.ros.pair_path import PairPath
from stereo_normal_ros.ros.reference_marks import ReferenceMarks
from stereo_normal_ros.ros.tracks import TrackHandler
from stereo_normal_ros.ros.triangulation_config import principal_point
from stereo_normal_ros.ros.worker import JobOutcome, WorkerJob

__all__ = ['CorrectionService']


class CorrectionService:
    """
    The principal-point correction from the stored marks and tracks.

    Parameters
    ----------
    camera_names : sequence of str
        The rig's cameras.
    pairs : PairPath
        Its current config and camera models.
    marks : ReferenceMarks
        The stored reference marks.
    tracks : TrackHandler
        The drift window of tracks.
    set_values : callable
        Sets parameters ``{name: value}`` in one atomic update; returns a
        result with ``successful`` and ``reason``.

    """

    def __init__(self, camera_names: tuple, pairs: PairPath, marks: ReferenceMarks,
                 tracks: TrackHandler, set_values: Callable[[Mapping[str, Any]], Any],
                 ) -> None:
        self._camera_names = tuple(camera_names)
        self._pairs = pairs
        self._marks = marks
        self._tracks = tracks
        self._set_values = set_values
        self._job: WorkerJob | None = None
        self._snapshot: tuple | None = None

    @property
    def running(self) -> bool:
        """Whether a correction runs in the worker."""
        return self._job is not None

    def clear(self) -> str:
        """Forget the stored marks and tracks; return the service's answer."""
        count = self._marks.clear()
        tracks = self._tracks.clear()
        return f'cleared {count} reference marks' + (f' and {tracks} tracks' if tracks else '')

    def start(self, on_done: Callable[[JobOutcome], None]) -> None:
        """
        Start the correction in a worker; ``on_done(outcome)`` is called from its thread.

        Raises
        ------
        ValueError
            Saying why it cannot run (no observations, fewer than three
            cameras, no camera info, one already running).

        """
        if self.running:
            raise ValueError('a correction is already running')
        job, self._snapshot = self._inputs()
        self._job = WorkerJob('correction', job, on_done)

    def job_done(self) -> None:
        """Forget the worker (its outcome has come, or the wait was given up)."""
        self._job = None

    def cancel(self) -> None:
        """Stop a running correction."""
        job, self._job = self._job, None
        if job is not None:
            job.cancel()

    def _inputs(self) -> tuple[dict, tuple]:
        """Return the worker job's arguments and what the result must be applied to."""
        config = self._pairs.config
        track_config = self._pairs.track_config
        models = self._pairs.models
        names = self._camera_names
        if len(names) < 3:
            raise ValueError(f'the correction needs three or more cameras, the rig has '
                             f'{len(names)} ({", ".join(names)})')
        source = track_config.correction_source
        observations = self._marks.stored()
        if source == 'tracks':
            observations = observations[:0]
        tracks = self._tracks.correction_tracks(track_config) if source != 'marks' \
            else observations[:0]
        if observations.shape[0] == 0 and tracks.shape[0] == 0:
            raise ValueError({
                'marks': 'no reference observations stored (publish them on '
                         'reference_observations or set reference_observations_file)',
                'tracks': 'no tracks seen by three or more cameras stored (publish them on '
                          'keypoint_tracks)',
                'both': 'no reference observations and no tracks seen by three or more '
                        'cameras stored'}[source])
        centres = np.stack([principal_point(config, name, models[name]) for name in names])
        offsets = observations.copy()
        if not config.keypoints_rectified:
            for index, name in enumerate(names):
                if models[name] is None:
                    raise ValueError(f'no camera info received yet for camera {name!r}')
                offsets[:, index] = rectify_points(offsets[:, index], models[name])
        # Stored tracks are rectified already.
        offsets = np.concatenate([offsets, tracks]) - centres[None]
        pair = tuple(names.index(name) for name in config.triangulation_pair)
        job = {'offsets': offsets, 'centres': centres, 'anchors': config.anchors(),
               'iterations': config.correction_iterations, 'camera_names': list(names),
               'pair': pair, 'report_file': config.correction_report_file,
               # Noisy feature tracks: each determinant weighted by its gradient.
               'weighting': 'gradient' if tracks.shape[0] else 'none'}
        # The drift monitor's estimate on the same tracks, in the same gauge.
        drift = self._tracks.drift(track_config).estimate if tracks.shape[0] else None
        snapshot = {name: config.principal_point_corrections[name].copy() for name in names}
        return job, (snapshot, int(observations.shape[0]), int(tracks.shape[0]), drift)

    def finish(self, outcome: JobOutcome) -> tuple[str, dict]:
        """
        Set the corrected principal points in one atomic update; return the answer.

        Returns
        -------
        summary : str
            One line for the log and the answer's first line.
        report : dict
            Marks and tracks used, corrections (totals) and increments per
            camera, condition number, gauge reference (and the drift
            estimate, the report file).

        Raises
        ------
        ValueError
            If the correction failed, the corrections changed meanwhile or
            the update was rejected.

        """
        if not outcome.ok:
            raise ValueError(outcome.error)
        before, marks, tracks, drift = self._snapshot  # type: ignore[misc]  # set by start
        config = self._pairs.config
        names = self._camera_names
        if any(not np.array_equal(before[name], config.principal_point_corrections[name])
               for name in names):
            raise ValueError('the principal-point corrections changed while it ran; '
                             'run it again')
        increments = outcome.value['increments']
        totals = {name: before[name] + increments[index] for index, name in enumerate(names)}
        result = self._set_values({
            f'cameras.{name}.principal_point_correction': [float(v) for v in totals[name]]
            for name in names})
        if not result.successful:
            raise ValueError('the corrected principal points were rejected: ' + result.reason)
        largest = float(np.max(np.linalg.norm(increments, axis=1)))
        condition = outcome.value['summary']['condition_number']
        report = {
            'marks': marks,
            'tracks': tracks,
            'corrections': {name: [float(v) for v in totals[name]] for name in names},
            'increments': {name: [float(v) for v in increments[index]]
                           for index, name in enumerate(names)},
            'condition_number': condition,
            'gauge_reference': list(config.triangulation_pair),
        }
        if drift is not None:
            report['drift'] = {name: [float(v) for v in drift.offsets_px[index]]
                               for index, name in enumerate(names)}
        report_file = self._pairs.config.correction_report_file
        if report_file:
            report['report_file'] = report_file
        used = ' and '.join(text for count, text in (
            (marks, f'{marks} marks'), (tracks, f'{tracks} tracks')) if count)
        summary = (f'corrected the principal points of {len(names)} cameras from {used} '
                   f'(largest change {largest:.3f} px, condition number '
                   f'{condition:.3g}; common shift and scale fixed by '
                   f'{"/".join(config.triangulation_pair)}); corrections are totals, '
                   'increments what this run added')
        return summary, report
