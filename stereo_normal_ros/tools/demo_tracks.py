# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The demo's tracks: every camera of the rig, the drift monitor, three views vs the pair.

With each frame of pairs the demo also publishes the same features tracked
over all three cameras (``keypoint_tracks``). Before any reference mark is
used it reads the node's drift monitor on ``/diagnostics``, which has to
find the top camera's injected principal-point offset from those ordinary
tracks alone; after the correction it publishes the tracks again and
compares the three-view points with the pair's on the same features.
Used by :mod:`stereo_normal_ros.tools.demo_session` (the session does the
spinning).
"""

import argparse
from collections import Counter
from typing import Any, Callable, Dict, List, Mapping, Protocol, Sequence, Tuple
from typing import TYPE_CHECKING

import numpy as np

from stereo_normal_ros.tools.demo_report import DemoError, median, pair_text, percentile
from stereo_normal_ros.tools.demo_report import read_points

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Header
    from stereo_normal_ros.tools.scene import KeypointFrame, RoverScene, TrackFrame

__all__ = ['TrackSession', 'TrackSteps']

_TRACK_FIELDS = ('x', 'y', 'z', 'views', 'residual_px')
# The drift monitor must find the injected offsets, modulo the gauge, this
# close; three views must beat the pair's median error on the same features.
_DRIFT_TOLERANCE_PX = 0.2


class TrackSession(Protocol):
    """What the tracks need of the demo's session (its node, scene and spinning)."""

    args: argparse.Namespace
    node: 'Node'
    scene: 'RoverScene'
    diagnostics: Dict[str, str]
    diagnostics_status: Any
    diagnostics_count: int
    step: str
    traffic: Counter

    def header(self) -> 'Header':
        """Return a header stamped now, with no frame."""

    def spin_until(self, predicate: Callable[[], bool], what: str) -> None:
        """Spin until `predicate()` holds; at the demo's deadline raise DemoError naming `what`."""

    def publish(self, publisher: Any, topic: str, msg: Any) -> None:
        """Publish `msg` on `topic`, counted for the bag check."""


class TrackSteps:
    """
    The tracks part of one demo session.

    Parameters
    ----------
    session : TrackSession
        The session whose node publishes, subscribes and spins
        (:class:`~stereo_normal_ros.tools.demo_session.DemoSession`).

    """

    def __init__(self, session: TrackSession) -> None:
        self.session = session
        self.rng = np.random.default_rng(session.args.seed + 2)
        self.outputs: Dict[Tuple[int, int], Any] = {}
        self.frames: List[TrackFrame] = []
        self.first_pass: List[np.ndarray] = []
        # What the drift monitor found and three views vs the pair, once measured.
        self.drift: Any = None
        self.comparison: Any = None

    def create(self, reliable: 'QoSProfile') -> Dict[str, type]:
        """Create the publisher and subscription; return the topics to record."""
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        node = self.session.node
        self.publisher = node.create_publisher(PointCloud2, '/keypoint_tracks', reliable)
        self.subscription = node.create_subscription(
            PointCloud2, '/track_points', self._on_points,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        return {'/keypoint_tracks': PointCloud2, '/track_points': PointCloud2}

    def matched(self) -> bool:
        """Return whether the node (and the recorder) take tracks and give points."""
        return (self.publisher.get_subscription_count() >= 2
                and self.subscription.get_publisher_count() >= 1)

    def _on_points(self, msg):
        self.session.traffic['/track_points'] += 1
        self.outputs[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg

    def _triangulate(self, tracks, what):
        """Publish one frame of tracks; return the node's (N, 5) columns."""
        from stereo_normal_ros.tools.scene_messages import keypoint_tracks_message
        session = self.session
        header = session.header()
        key = (header.stamp.sec, header.stamp.nanosec)
        session.publish(self.publisher, '/keypoint_tracks',
                        keypoint_tracks_message(tracks, header))
        session.spin_until(lambda: key in self.outputs, f'track_points of {what}')
        columns = read_points(self.outputs.pop(key), _TRACK_FIELDS)
        if columns.shape[0] != len(tracks):
            raise DemoError(f'{what}: {len(tracks)} tracks in, {columns.shape[0]} points out')
        return columns

    def send_frame(self, frame: 'KeypointFrame', index: int) -> None:
        """Publish the tracks of a frame's features (after its pairs)."""
        from stereo_normal_ros.tools.scene import simulate_tracks
        tracks = simulate_tracks(self.session.scene, self.rng, frame)
        self.frames.append(tracks)
        self.first_pass.append(self._triangulate(tracks, f'frame {index + 1}'))

    # -- before any mark: the drift monitor -----------------------------------

    def drift_monitor(self) -> List[str]:
        """Read the drift monitor after the frames; print it; return failures."""
        from diagnostic_msgs.msg import DiagnosticStatus
        session = self.session
        session.step = 'drift monitor'
        scene = session.scene
        seen = session.diagnostics_count
        # The next status is published after the node has taken every frame.
        session.spin_until(lambda: session.diagnostics_count > seen,
                           'a /diagnostics status after the frames of tracks')
        status, values = session.diagnostics_status, session.diagnostics
        offsets, errors = {}, {}
        for name in scene.camera_names:
            text = values.get(f'drift.{name}', '').replace('(', '').replace(')', '').split()
            if len(text) < 6:
                return [f'the drift monitor has no estimate for camera {name} '
                        f'(drift_status: {values.get("drift_status", "none")})']
            offsets[name] = np.array([float(text[0]), float(text[1])])
            errors[name] = np.array([float(text[4]), float(text[5])])
        injected = {camera.name: camera.principal_point_error_px for camera in scene.cameras}
        difference = np.concatenate([offsets[n] - injected[n] for n in scene.camera_names])
        gauge = scene.gauge_basis()
        error = float(np.linalg.norm(difference - gauge.T @ (gauge @ difference)))
        warned = status.level == DiagnosticStatus.WARN and 'principal point drift' in \
            status.message
        self.drift = {'offsets': offsets, 'error': error, 'warned': warned}
        print(f'drift monitor (ordinary tracks only, before any mark): '
              f'{values.get("drift_tracks_used")} tracks of three views used, '
              f'{values.get("drift_tracks_rejected")} rejected; the node says: '
              f'{values.get("drift_status")}', flush=True)
        print(f'  {"camera":<8} {"injected (du, dv)":>20} {"drift estimate":>20} '
              f'{"standard error":>18}', flush=True)
        for name in scene.camera_names:
            print(f'  {name:<8} {pair_text(injected[name]):>20} {pair_text(offsets[name]):>20} '
                  f'{f"({errors[name][0]:.3f}, {errors[name][1]:.3f}) px":>18}', flush=True)
        print(f'  difference modulo the gauge: {error:.3f} px; /diagnostics level '
              f'{"WARN" if warned else "not WARN"}', flush=True)
        failures = []
        if not warned:
            failures.append(f'the drift monitor did not warn about the top camera '
                            f'(level {status.level}, message {status.message!r})')
        if not error <= _DRIFT_TOLERANCE_PX:
            failures.append(f'the drift monitor misses the injected offsets by {error:.3f} px '
                            f'modulo the gauge (limit {_DRIFT_TOLERANCE_PX} px)')
        return failures

    # -- after the correction: three views vs the pair ------------------------

    def three_views(self, results: Sequence[Mapping[str, Any]]) -> List[str]:
        """Triangulate the frames' tracks again, compare with the pair; return failures."""
        self.session.step = 'three views after the correction'
        again = [self._triangulate(tracks, f'frame {index + 1} after the correction')
                 for index, tracks in enumerate(self.frames)]
        truth = np.concatenate([tracks.points_base_m for tracks in self.frames])
        wrong = np.concatenate([tracks.wrong_match for tracks in self.frames])
        pair = np.concatenate([result['points'] for result in results])
        three = np.concatenate(again)[:, :3]
        before = np.concatenate(self.first_pass)[:, :3]
        pair_valid = np.all(np.isfinite(pair), axis=1)
        three_valid = np.all(np.isfinite(three), axis=1)
        both = pair_valid & three_valid & ~wrong
        pair_errors = np.linalg.norm(pair[both] - truth[both], axis=1)
        three_errors = np.linalg.norm(three[both] - truth[both], axis=1)
        self.comparison = {'three': median(three_errors), 'pair': median(pair_errors)}
        before_valid = float(np.mean(np.all(np.isfinite(before), axis=1)))
        print(f'three views vs the pair on the same features (after the correction): '
              f'{int(both.sum())} correct matches valid in both; median error '
              f'{median(three_errors):.3f} m vs {median(pair_errors):.3f} m, p95 '
              f'{percentile(three_errors, 95):.3f} m vs {percentile(pair_errors, 95):.3f} m; '
              f'wrong matches accepted {int((three_valid & wrong).sum())} vs '
              f'{int((pair_valid & wrong).sum())} of {int(wrong.sum())}', flush=True)
        print(f'  before the correction {100.0 * before_valid:.1f} % of the tracks passed '
              'the residual test (the principal point of the top camera was off)', flush=True)
        failures = []
        if not self.comparison['three'] < self.comparison['pair']:
            failures.append(f'three views ({self.comparison["three"]:.3f} m) are not more '
                            f'accurate than the pair ({self.comparison["pair"]:.3f} m) on the '
                            'same features')
        return failures

    def summary_text(self) -> str:
        """Return the tracks part of the summary line."""
        top = self.drift['offsets'].get('top') if self.drift else None
        found = f'top {_short(top)} px' if top is not None else 'the offsets'
        return (f'; the drift monitor found {found} from tracks alone; three views: median '
                f'error {self.comparison["three"]:.3f} m (pair {self.comparison["pair"]:.3f} m)')


def _short(pair):
    return f'({pair[0]:+.2f}, {pair[1]:+.2f})'
