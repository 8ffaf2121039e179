# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node's ``/diagnostics`` status: level, message and values.

No rclpy here: the node shell asks the graph which publishers of its
reliable inputs are best effort, and publishes what
:func:`triangulation_report` returns.
"""

from typing import Mapping, Optional

from stereo_normal_ros.ros.pair_path import PairPath
from stereo_normal_ros.ros.reference_marks import ReferenceMarks
from stereo_normal_ros.ros.reporting import DiagnosticReport, WARN
from stereo_normal_ros.ros.tracks import TrackHandler

__all__ = ['stall_texts', 'triangulation_report', 'triangulation_status']

#: What each input is called in a stall's text, and its answer.
_STREAMS = (('keypoint clouds', 'keypoint_pairs'), ('keypoint tracks', 'keypoint_tracks'))


def stall_texts(windows: Mapping[str, dict], last_drop: Mapping[str, str]) -> list:
    """
    Return why inputs arrive but nothing is answered, one text per stalled input.

    Parameters
    ----------
    windows : mapping
        ``{input topic: Progress.update(...) result}`` over the last periods.
    last_drop : mapping
        The reporter's last text per drop reason.

    """
    texts = []
    for noun, topic in _STREAMS:
        window = windows.get(topic)
        if not window or not window['stalled']:
            continue
        reasons = ', '.join(f'{reason} ({last_drop.get(reason, "")})'.replace(' ()', '')
                            for reason in window['drops']) or 'no reason counted'
        texts.append(f'{noun} arrive but none is answered: {reasons}')
    return texts


def triangulation_status(pairs: PairPath, marks: ReferenceMarks, counts: Mapping[str, int],
                         unmatched: Mapping[str, list], drift: Optional[str] = '',
                         stalls: Optional[list] = None) -> tuple[bytes, str]:
    """
    Return the diagnostic level and message of the node's state.

    Parameters
    ----------
    pairs : PairPath
        The rig's state and the cameras' camera info.
    marks : ReferenceMarks
        The reference marks (the file's state).
    counts : mapping
        The node's counters.
    unmatched : mapping
        ``{topic: [node names]}`` of best-effort publishers of a reliable input.
    drift : str or None
        The drift monitor's warning ('' or None when none).
    stalls : list of str, optional
        :func:`stall_texts`: inputs that arrive while nothing is answered.

    """
    level, parts = pairs.rig_level, [pairs.rig_status]
    for text in (stalls or []) + list(pairs.rig_warnings if pairs.pair is not None else ()):
        level = max(level, WARN)
        parts.append(text)
    if drift:
        level = max(level, WARN)
        parts.append(drift)
    pair = pairs.config.triangulation_pair
    for camera, model in pairs.models.items():
        reason = pairs.rejected_info.get(camera)
        if reason is None:
            continue
        if camera in pair:
            level = max(level, WARN)
        kept = 'using its last good one' if model is not None else 'none accepted yet'
        parts.append(f'{camera}/camera_info rejected ({reason}); {kept}')
    for topic, writers in unmatched.items():
        level = max(level, WARN)
        parts.append(f'{topic}: {", ".join(writers)} publish(es) best effort, which this '
                     'reliable subscription cannot receive (replaying a bag: give ros2 bag '
                     'play a reliable QoS override)')
    if marks.status.startswith('reference_observations_file:'):
        level = max(level, WARN)
        parts.append(marks.status)
    info = counts.get('dropped.bad_camera_info', 0)
    keypoints = sum(v for k, v in counts.items()
                    if k.startswith('dropped.') and k != 'dropped.bad_camera_info')
    if keypoints:
        parts.append(f'{keypoints} keypoint/observation messages dropped')
    if info:
        parts.append(f'{info} camera-info messages rejected')
    return level, '; '.join(parts)


def triangulation_report(pairs: PairPath, marks: ReferenceMarks, tracks: TrackHandler,
                         counts: Mapping[str, int], unmatched: Mapping[str, list],
                         correction_running: bool, stalls: Optional[list] = None,
                         kernel: str = '') -> DiagnosticReport:
    """
    Return the node's diagnostic status (arguments as :func:`triangulation_status`).

    ``kernel`` names the kernels that answer ('numpy' while numba compiles).
    """
    drift, track_values = tracks.diagnostic_values(pairs.track_config)
    level, message = triangulation_status(pairs, marks, counts, unmatched, drift, stalls)
    values = {
        'rig_ready': 'true' if pairs.pair is not None else 'false',
        'messages_received': counts.get('messages_received', 0),
        'messages_published': counts.get('messages_published', 0),
        'pairs_received': counts.get('pairs_received', 0),
        'observations_stored': marks.stored_count(),
        'correction_running': 'true' if correction_running else 'false',
    }
    if kernel:
        values['kernel'] = kernel
    values.update(track_values)
    values.update(sorted((k, v) for k, v in counts.items() if k not in values))
    return DiagnosticReport(level, message, values)
