# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The handlers without rclpy, and the Reporter they count and log through."""

import subprocess
import sys

from stereo_normal_ros.ros import reporting
from stereo_normal_ros.ros.reporting import Reporter, shutdown_line

HANDLERS = ('pair_path', 'reference_marks', 'correction_service', 'triangulation_report',
            'tracks', 'frame_matching', 'reporting', 'parameter_file', 'parameter_spec',
            'rig_config', 'triangulation_config', 'matcher_config')


def test_the_handlers_load_no_rclpy():
    code = ('import sys; '
            + '; '.join(f'import stereo_normal_ros.ros.{name}' for name in HANDLERS)
            + "; print(sorted({m.split('.')[0] for m in sys.modules} & {'rclpy'}))")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == '[]'


def test_the_levels_are_diagnostic_status_levels():
    from diagnostic_msgs.msg import DiagnosticStatus
    assert (reporting.OK, reporting.WARN, reporting.ERROR) == (
        DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)


class _Logger:
    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(('info', text))

    def warn(self, text):
        self.lines.append(('warn', text))

    def error(self, text):
        self.lines.append(('error', text))


def test_drops_are_counted_by_reason_and_warned_once_per_period_each():
    logger = _Logger()
    reporter = Reporter(logger, drop_noun='frame')
    for text in ('a', 'b'):
        reporter.drop('bad_step', text)
    reporter.drop('empty_image', 'c')
    assert reporter.counts == {'dropped.bad_step': 2, 'dropped.empty_image': 1}
    assert logger.lines == [('warn', 'dropped a frame (bad_step): a'),
                            ('warn', 'dropped a frame (empty_image): c')]


def test_a_failing_callback_is_counted_and_named_as_the_nodes_own():
    logger = _Logger()
    reporter = Reporter(logger)

    def on_keypoints(msg):
        raise RuntimeError(msg)
    reporter.guarded(on_keypoints, 'boom')
    reporter.guarded(on_keypoints, 'again')     # throttled
    assert reporter.counts['dropped.internal_error'] == 2
    assert logger.lines == [('error', "_on_keypoints failed: RuntimeError('boom')")]


def test_the_shutdown_line_lists_the_counts_sorted():
    assert shutdown_line({'b': 2, 'a': 1}) == 'shutting down; counts: a 1, b 2'
    assert shutdown_line({}) == 'shutting down; counts: nothing'
