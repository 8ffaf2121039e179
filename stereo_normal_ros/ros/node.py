# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The triangulation node: keypoint pairs in, PointCloud2 points out.

Node ``stereo_normal_triangulation``. Subscribes ``<camera>/camera_info``
(sensor-data QoS) for every camera of the rig, ``keypoint_pairs``,
``keypoint_tracks`` and ``reference_observations`` (reliable); publishes
``points``, ``track_points`` and ``/diagnostics``; serves
``~/correct_principal_points`` and ``~/clear_observations`` (std_srvs/Trigger).
The geometry is the core's (solution (18), :mod:`stereo_normal_ros.core.geometry`,
the principal-point correction, :mod:`stereo_normal_ros.core.correction`, and n
views, :mod:`stereo_normal_ros.core.nview`, whose tracks and drift monitor
:mod:`stereo_normal_ros.ros.tracks` handles); this module only wires it to ROS.
``keypoint_pairs`` arrive and ``points`` leave as serialized bytes
(:mod:`stereo_normal_ros.ros.cdr`): no Python message objects on that path.
A bad message is counted and reported, never fatal; long jobs (the
correction, loading a large observation file) run in a worker process
(:mod:`stereo_normal_ros.ros.worker`), so triangulation never waits for them.
"""

import collections
import json
import math
import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_srvs.srv import Trigger

from stereo_normal_ros.core.kernels import (
    NUMBA_UNAVAILABLE, pair_array, SignedPairKernel, triangulate_records)
from stereo_normal_ros.core.kernels.pairs import warm_up
from stereo_normal_ros.ros.camera_model import camera_model_from_info, rectify_points
from stereo_normal_ros.ros.cdr import CloudReader, CloudRecordWriter
from stereo_normal_ros.ros.config import (
    build_pair, config_from_parameters, principal_point)
from stereo_normal_ros.ros.parameters import (
    coerced, declare_parameters, descriptor as _descriptor, parameter_value, parameter_values)
from stereo_normal_ros.ros.pointcloud import (
    CloudFormatError, read_keypoint_block, read_reference_observations)
from stereo_normal_ros.ros.runtime import run_node
from stereo_normal_ros.ros.tracks import (
    add_pair_covariance, COVARIANCE_FIELDS, track_config_from_parameters, TrackHandler)
from stereo_normal_ros.ros.worker import load_observations_job, WorkerJob

NODE_NAME = 'stereo_normal_triangulation'
POINT_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')
_LOG_THROTTLE_S = 5.0
# Observation files up to this size are read and checked while the parameter
# update waits (a few ms); larger ones load in a worker process.
SYNC_OBSERVATIONS_FILE_BYTES = 256 * 1024


# name: (default or type, descriptor); declared once, at start-up, in this order.
_PARAMETERS = {
    'base_frame': ('base_link', _descriptor('frame of the published points (the base frame '
                                            'the camera positions and axes are given in)')),
    'camera_names': (Parameter.Type.STRING_ARRAY, _descriptor(
        'the rig cameras (two or more); each has cameras.<name>.* parameters and a '
        '<name>/camera_info subscription', read_only=True)),
    'optical_axis': ([1.0, 0.0, 0.0], _descriptor(
        'common optical axis (camera z) in the base frame')),
    'image_x_axis': ([0.0, -1.0, 0.0], _descriptor(
        'image x axis (camera x, right) in the base frame; y = optical_axis x image_x_axis')),
    'triangulation_pair': (Parameter.Type.STRING_ARRAY, _descriptor(
        'the two cameras called left and right in keypoint_pairs')),
    'keypoints_rectified': (True, _descriptor(
        'true: keypoints are rectified pixels (camera info P is used); false: raw pixels, '
        'undistorted and rectified with K, D, R, P')),
    'max_epipolar_error_px': (1.0, _descriptor(
        'pairs whose mismatch across the base exceeds this are invalid, px',
        floating=(0.0, 1e6))),
    'min_disparity_px': (0.0, _descriptor(
        'pairs with a smaller (signed) disparity are invalid, px', floating=(0.0, 1e6))),
    'min_range_m': (0.0, _descriptor(
        'points closer than this along the optical axis are invalid (rover body, wrong '
        'matches with a huge disparity), m', floating=(0.0, 1e12))),
    'max_range_m': (100.0, _descriptor(
        'points deeper than this along the optical axis are invalid, m',
        floating=(1e-6, 1e12))),
    'image_margin_px': (1.0, _descriptor(
        'pairs and tracks with a keypoint farther than this outside the image of camera '
        'info (width x height) are invalid, px', floating=(0.0, 1e9))),
    'drop_invalid': (False, _descriptor(
        'true: leave invalid pairs out of points; false: publish them with x, y, z = NaN')),
    'focal_length_tolerance': (1e-3, _descriptor(
        'largest relative fx difference of the pair for it to count as normal',
        floating=(0.0, 1.0))),
    'baseline_tolerance_m': (0.005, _descriptor(
        'warn when the camera-info baseline (Tx, Ty of P) and the centres differ by more, m',
        floating=(0.0, 1e6))),
    'normal_tolerance': (1e-6, _descriptor(
        'largest |cos| between a base and the optical axis', floating=(0.0, 0.5))),
    'keypoint_qos_depth': (10, _descriptor(
        'history depth of the reliable keypoint_pairs subscription and of the points '
        'publisher (a recorder may fall as far behind)', read_only=True,
        integer=(1, 100000))),
    'reference_observations_file': ('', _descriptor(
        'YAML file of reference observations (the correct-principal-points format) whose '
        'marks are in the store; changing it replaces them, empty: none')),
    'correction_iterations': (3, _descriptor(
        'Gauss-Newton iterations of the principal-point correction after the first step',
        integer=(0, 100))),
    'correction_report_file': ('', _descriptor(
        'where ~/correct_principal_points writes its full JSON report (per-mark residuals, '
        'singular values, verification); empty: nowhere')),
    'diagnostics_period_s': (1.0, _descriptor(
        'period of /diagnostics, s', read_only=True, floating=(0.01, 3600.0))),
    # Tracks over every camera, covariance, the principal-point drift monitor.
    'max_track_residual_px': (1.0, _descriptor(
        'tracks whose RMS residual per degree of freedom exceeds this are invalid, px',
        floating=(1e-6, 1e6))),
    'publish_covariance': (False, _descriptor(
        'true: points and track_points carry float32 cov_xx, cov_xy, cov_xz, cov_yy, '
        'cov_yz, cov_zz (m^2, base frame)')),
    'pixel_noise_px': (0.3, _descriptor(
        'standard deviation of the keypoint noise per coordinate, for the covariance, px',
        floating=(1e-6, 1e3))),
    'drift_window_tracks': (5000, _descriptor(
        'the drift monitor estimates principal-point offsets from this many recent tracks '
        'seen by three or more cameras', integer=(100, 1000000))),
    'drift_warn_px': (1.0, _descriptor(
        'diagnostics warn when a principal-point offset exceeds this by 3 standard errors, px',
        floating=(0.0, 1e3))),
    'correction_source': ('marks', _descriptor(
        'observations of ~/correct_principal_points: marks (reference_observations), '
        'tracks (the drift window of keypoint_tracks) or both')),
}

_CAMERA_PARAMETERS = {
    'position': (Parameter.Type.DOUBLE_ARRAY, 'projection centre of camera {name}, base '
                                              'frame, m'),
    'principal_point_override': ([math.nan], 'principal point of camera {name} to use '
                                             'instead of camera info, [cx, cy] px; [] (or '
                                             '[nan]): use camera info'),
    'principal_point_correction': ([0.0, 0.0], 'offset added to the principal point of '
                                               'camera {name}, [dx, dy] px (set by '
                                               '~/correct_principal_points)'),
}

# Reasons a reference mark is not stored.
MARK_DROP_REASONS = ('non_finite', 'fewer_than_three_cameras')


def screen_marks(pixels):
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


def _check_observations_path(path):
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


class TriangulationNode(Node):
    """Triangulate matched keypoint pairs of a normal stereo rig by solution (18)."""

    def __init__(self, *, warm_up_kernel=True, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declared = list(_PARAMETERS)
        declare_parameters(self, _PARAMETERS.items())
        self._camera_names = tuple(self._value('camera_names') or ())
        for camera in self._camera_names:
            names = []
            for key, (default, text) in _CAMERA_PARAMETERS.items():
                names.append((f'cameras.{camera}.{key}',
                              (default, _descriptor(text.format(name=camera)))))
            declare_parameters(self, names)
            self._declared.extend(name for name, _ in names)
        values = self._parameter_values()
        self._config = config_from_parameters(values)
        self._track_config = track_config_from_parameters(values)

        self._models = dict.fromkeys(self._camera_names)
        self._rejected_info = {}
        self._pair = None
        self._rig_status = 'waiting for camera info of ' + ' and '.join(
            self._config.triangulation_pair)
        self._rig_level = DiagnosticStatus.WARN
        self._counts = collections.Counter()
        self._tracks = TrackHandler(self._camera_names, self._counts)
        self._last_warned = {}
        self._marks_topic = []
        self._marks_file = np.empty((0, len(self._camera_names), 2))
        self._marks_file_path = ''
        self._file_status = ''
        self._pending_config = None
        self._pending_marks = None
        self._jobs = {}
        self._posted = collections.deque()
        # The keypoint clouds arrive and the points leave serialized (ros/cdr.py):
        # no Python message objects on the hot path.
        self._cloud_reader = CloudReader()
        self._output = CloudRecordWriter(POINT_FIELDS)
        self._output_covariance = CloudRecordWriter(POINT_FIELDS + COVARIANCE_FIELDS)
        self._valid = np.empty(0, dtype=np.bool_)
        self._kernel = None
        self._backend = None    # the default: numba where it imports

        depth = int(self._value('keypoint_qos_depth'))
        reliable = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        # No QoS event handlers: each is a waitable the executor would poll on
        # every spin. A reliable reader that a best-effort writer cannot match is
        # found from the graph instead, once per diagnostics period.
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._points_pub = self.create_publisher(PointCloud2, 'points', reliable,
                                                 event_callbacks=quiet_pub)
        self._track_points_pub = self.create_publisher(PointCloud2, 'track_points', reliable,
                                                       event_callbacks=quiet_pub)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10,
                                                      event_callbacks=quiet_pub)
        for camera in self._camera_names:
            self.create_subscription(
                CameraInfo, f'{camera}/camera_info',
                lambda msg, camera=camera: self._guarded(self._on_camera_info, msg, camera),
                qos_profile_sensor_data, event_callbacks=quiet)
        self._drain_limit = depth
        self._keypoints_sub = self.create_subscription(
            PointCloud2, 'keypoint_pairs', self._on_keypoint_stream, reliable,
            event_callbacks=quiet, raw=True)
        self._reliable_inputs = [
            self._keypoints_sub,
            self.create_subscription(
                PointCloud2, 'keypoint_tracks', lambda msg: self._guarded(self._on_tracks, msg),
                reliable, event_callbacks=quiet),
            self.create_subscription(
                PointCloud2, 'reference_observations',
                lambda msg: self._guarded(self._on_observations, msg),
                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=quiet)]
        # The correction awaits its worker: in a group of its own, so that
        # while it waits every other callback (of the default group) runs.
        self.create_service(Trigger, '~/correct_principal_points', self._on_correct,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, '~/clear_observations', self._on_clear)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._take_over_set_parameters_service()
        self.create_timer(float(self._value('diagnostics_period_s')), self._publish_diagnostics)
        if self._config.reference_observations_file:
            self._load_file_at_start(self._config.reference_observations_file)
        self.get_logger().info(
            f'triangulating {"/".join(self._config.triangulation_pair)} into '
            f'{self._config.base_frame}; cameras: {", ".join(self._camera_names)}')
        if warm_up_kernel:
            self.warm_up_kernel()

    def warm_up_kernel(self):
        """Compile the kernels, or load them from numba's cache, before the first pair."""
        if NUMBA_UNAVAILABLE:
            # One line for both kernels: each falls back to its numpy reference.
            self.get_logger().warn(NUMBA_UNAVAILABLE)
            return
        self.warm_up_tracks_kernel()
        try:
            report = warm_up()
        except Exception as exc:    # noqa: B902 - the numpy kernel gives the same bytes
            self._backend = 'numpy'
            self.get_logger().warn(f'the numba kernel failed ({exc!r}); using the numpy kernel')
            return
        self.get_logger().info(
            f'triangulation kernel: numba {report["version"]}, '
            f'{"loaded from cache" if report["loaded_from_cache"] else "compiled"} in '
            f'{report["seconds"]:.2f} s')

    def warm_up_tracks_kernel(self):
        """Compile the tracks kernel, or load it from numba's cache, before the first track."""
        warning, line = self._tracks.prepare_kernel()
        # Two call sites: rclpy refuses two severities from one.
        if warning:
            self.get_logger().warn(line)
        else:
            self.get_logger().info(line)

    # -- parameters -------------------------------------------------------

    def _value(self, name):
        return parameter_value(self, name)

    def _parameter_values(self, changes=()):
        return parameter_values(self, self._declared, changes)

    def _take_over_set_parameters_service(self):
        """
        Serve ``~/set_parameters`` so that one request is judged as one change.

        rclpy sets the parameters of a request one by one, each checked
        against the others' old values, so moving a camera with ``ros2 param
        load`` (several parameters that are only consistent together) would
        fail. This handler first tries the whole request at once, atomically;
        if that is rejected, it falls back to one by one, as rclpy does. It
        also accepts an integer where a float is declared and an empty list
        for any list parameter (``ros2 param set ... []``).
        """
        # rclpy names it '<node name>/set_parameters' (relative to the namespace).
        name = f'{self.get_name()}/set_parameters'
        for service in self.services:
            if service.srv_name.lstrip('/').endswith(name):
                service.callback = self._serve_set_parameters
                return
        raise RuntimeError(f'the node has no {name} service to serve')

    def _serve_set_parameters(self, request, response):
        parameters = []
        for message in request.parameters:
            parameter = Parameter.from_parameter_msg(message)
            if self.has_parameter(parameter.name):
                declared = Parameter.Type(self.describe_parameter(parameter.name).type)
                parameter = coerced(parameter, declared)
            parameters.append(parameter)
        if len(parameters) > 1 and all(self.has_parameter(p.name) for p in parameters):
            together = self.set_parameters_atomically(parameters)
            if together.successful:
                response.results = [together] * len(parameters)
                return response
        for parameter in parameters:
            try:
                result = self.set_parameters_atomically([parameter])
            except ParameterNotDeclaredException as exc:
                result = SetParametersResult(successful=False, reason=str(exc))
            response.results.append(result)
        return response

    def _on_set_parameters(self, parameters):
        try:
            values = self._parameter_values(parameters)
            config = config_from_parameters(values)
            track_config = track_config_from_parameters(values)
            self._check_pair_against_camera_info(config)
            marks = self._stage_observations_file(config.reference_observations_file)
        except (ValueError, TypeError) as exc:
            self.get_logger().warn(f'parameter update rejected: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending_config = config, track_config
        self._pending_marks = marks
        return SetParametersResult(successful=True)

    def _check_pair_against_camera_info(self, config):
        """Raise if ``config`` breaks a pair that camera info and the current config make."""
        left, right = config.triangulation_pair
        if self._models[left] is None or self._models[right] is None:
            return
        try:
            build_pair(config, self._models[left], self._models[right])
        except ValueError:
            # Only a veto when the change broke it: a pair that camera info
            # alone makes invalid is reported on /diagnostics, not held
            # against unrelated parameters.
            try:
                build_pair(self._config, self._models[left], self._models[right])
            except ValueError:
                return
            raise

    def _stage_observations_file(self, path):
        """
        Check a new ``reference_observations_file``; return its marks if read now.

        Returns None when nothing is to change, ``'clear'`` for '', an array
        of marks for a small file (read and checked here), or ``'load'`` for a
        large file, which a worker reads after the update. Raises ValueError
        for a file that cannot be used.
        """
        if path == self._marks_file_path and not self._jobs.get('load_observations'):
            return None
        if not path:
            return 'clear'
        size = _check_observations_path(path)
        if size > SYNC_OBSERVATIONS_FILE_BYTES:
            return 'load'
        try:
            return load_observations_job(path, self._camera_names)
        except (ValueError, OSError) as exc:
            raise ValueError(f'reference_observations_file: {exc}') from None
        except (RecursionError, MemoryError, OverflowError) as exc:
            raise ValueError(f'reference_observations_file: {path}: cannot be read '
                             f'({type(exc).__name__})') from None

    def _after_set_parameters(self, parameters):
        pending, self._pending_config = self._pending_config, None
        marks, self._pending_marks = self._pending_marks, None
        if pending is None:
            return
        config, self._track_config = pending
        previous = self._config
        self._config = config
        self._rebuild()
        if isinstance(marks, np.ndarray):
            self._cancel_job('load_observations')
            self._set_file_marks(config.reference_observations_file, marks)
        elif isinstance(marks, str) and marks == 'clear':
            self._cancel_job('load_observations')
            self._set_file_marks('', np.empty((0, len(self._camera_names), 2)))
        elif isinstance(marks, str) and marks == 'load':
            self._start_file_load(config.reference_observations_file,
                                  previous.reference_observations_file)

    # -- observation files ----------------------------------------------------

    def _load_file_at_start(self, path):
        try:
            marks = self._stage_observations_file(path)
        except ValueError as exc:
            self._file_failed(path, str(exc), revert_to='')
            return
        if isinstance(marks, np.ndarray):
            self._set_file_marks(path, marks)
        else:
            self._start_file_load(path, '')

    def _start_file_load(self, path, previous):
        self._cancel_job('load_observations')
        self._file_status = f'loading {path}'
        self.get_logger().info(f'reference_observations_file: loading {path} in a worker')

        def done(outcome):
            self._post(lambda: self._file_loaded(path, previous, outcome))
        self._jobs['load_observations'] = WorkerJob(
            'load_observations', {'path': path, 'camera_names': list(self._camera_names)},
            done)

    def _file_loaded(self, path, previous, outcome):
        self._jobs.pop('load_observations', None)
        if self._config.reference_observations_file != path:
            return      # superseded while it loaded
        if outcome.ok:
            self._set_file_marks(path, outcome.value)
        else:
            self._file_failed(path, f'reference_observations_file: {outcome.error}',
                              revert_to=previous)

    def _file_failed(self, path, reason, revert_to):
        """Report a file that could not be loaded and set the parameter back."""
        self._counts['observation_files_rejected'] += 1
        self._file_status = f'{reason}; kept {revert_to or "no file"}'
        self.get_logger().error(f'{reason}; reference_observations_file set back to '
                                f'{revert_to!r}')
        self.set_parameters_atomically([Parameter(
            'reference_observations_file', Parameter.Type.STRING, revert_to)])

    def _set_file_marks(self, path, pixels):
        kept = self._screened(pixels, path or 'file')
        self._marks_file = kept
        self._marks_file_path = path
        self._file_status = f'{kept.shape[0]} marks from {path}' if path else ''
        if path:
            self.get_logger().info(f'loaded {kept.shape[0]} reference marks from {path}')

    def _screened(self, pixels, source):
        kept, dropped = screen_marks(pixels)
        for reason, count in dropped.items():
            if count:
                self._counts[f'marks_dropped.{reason}'] += count
                self._warn_throttled(f'marks_dropped.{reason}',
                                     f'{source}: dropped {count} reference marks ({reason})')
        return kept

    # -- worker results -------------------------------------------------------

    def _post(self, function):
        """Run ``function`` in the executor's thread soon (from any thread)."""
        self._posted.append(function)
        executor = self.executor
        if executor is None:
            return      # not spinning (yet): the next _run_posted picks it up
        try:
            # Thread-safe in every rclpy executor; wakes it up.
            executor.create_task(self._run_posted)
        except Exception:   # noqa: B902 - the node is going down; nothing to run it
            pass

    def _run_posted(self):
        while self._posted:
            self._posted.popleft()()

    def _cancel_job(self, name):
        job = self._jobs.pop(name, None)
        if job is not None:
            job.cancel()

    # -- rig --------------------------------------------------------------

    def _rebuild(self):
        error = self._tracks.rebuild(self._config, self._models)
        if error:
            self._warn_throttled('tracks_rig', f'keypoint_tracks: {error}')
        left, right = self._config.triangulation_pair
        if self._models[left] is None or self._models[right] is None:
            self._pair = None
            missing = [c for c in (left, right) if self._models[c] is None]
            self._rig_status = 'waiting for camera info of ' + ' and '.join(missing)
            self._rig_level = DiagnosticStatus.WARN
            return
        try:
            pair = build_pair(self._config, self._models[left], self._models[right])
        except ValueError as exc:
            self._pair = None
            self._rig_status = f'rig invalid: {exc}'
            self._rig_level = DiagnosticStatus.ERROR
            self._warn_throttled('rig_invalid', self._rig_status, error=True)
        else:
            for warning in pair.warnings:
                self._warn_throttled('rig_warning', warning)
            config = self._config
            left_model, right_model = self._models[left], self._models[right]
            self._kernel = SignedPairKernel.from_rig(
                pair.rig, pair.principal_point_left, pair.principal_point_right,
                max_epipolar_error_px=config.max_epipolar_error_px,
                min_disparity_px=config.min_disparity_px, min_range=config.min_range_m,
                max_range=config.max_range_m,
                image_bounds_1=_image_bounds(left_model, config.image_margin_px),
                image_bounds_2=_image_bounds(right_model, config.image_margin_px))
            self._pair = pair
            self._rig_status = (f'ready: base {pair.rig.baseline:.4f} m, fx '
                                f'{pair.rig.focal_length:.2f} px')
            self._rig_level = DiagnosticStatus.OK
        self._publish_diagnostics()

    # -- callbacks --------------------------------------------------------

    def _guarded(self, callback, *args):
        """Run a subscription callback; count and log what goes wrong, never raise."""
        try:
            callback(*args)
        except Exception as exc:    # noqa: B902 - a message must never kill the node
            self._counts['dropped.internal_error'] += 1
            self._warn_throttled(f'internal_error.{callback.__name__}',
                                 f'{callback.__name__} failed: {exc!r}', error=True)

    def _warn_throttled(self, key, text, *, error=False):
        """Log ``text`` at most once per throttle period per ``key``."""
        now = time.monotonic()
        if now - self._last_warned.get(key, -math.inf) < _LOG_THROTTLE_S:
            return
        self._last_warned[key] = now
        # Two call sites: rclpy refuses two severities from one.
        if error:
            self.get_logger().error(text)
        else:
            self.get_logger().warn(text)

    def _drop(self, reason, text):
        self._counts[f'dropped.{reason}'] += 1
        self._warn_throttled(f'dropped.{reason}', f'dropped a message ({reason}): {text}')

    def _on_camera_info(self, msg, camera):
        self._counts['camera_info_received'] += 1
        try:
            model = camera_model_from_info(msg)
        except ValueError as exc:
            self._counts['dropped.bad_camera_info'] += 1
            self._rejected_info[camera] = str(exc)
            self._warn_throttled(f'bad_camera_info.{camera}',
                                 f'rejected {camera}/camera_info: {exc}')
            return
        self._rejected_info.pop(camera, None)
        if model != self._models[camera]:
            self._models[camera] = model
            if camera in self._config.triangulation_pair:
                self._rebuild()
            else:
                self._tracks.rebuild(self._config, self._models)

    def _on_keypoint_stream(self, msg):
        """
        Answer a keypoint cloud, then those that arrived meanwhile (up to the depth).

        Each executor round costs more than a cloud of a thousand pairs (it
        rebuilds and scans the wait set of every entity). When clouds queue
        up (a bag replayed faster than real time, a burst) they are taken
        here, in order, as rclpy's own ``wait_for_message`` takes a message;
        at most ``keypoint_qos_depth`` per round, so the other callbacks
        still run between rounds.
        """
        self._guarded(self._on_keypoints, msg)
        subscription = self._keypoints_sub
        for _ in range(self._drain_limit - 1):
            try:
                with subscription.handle:
                    taken = subscription.handle.take_message(PointCloud2, True)
            except Exception:   # noqa: B902 - destroyed at shutdown: the executor stops too
                return
            if taken is None:
                return
            self._guarded(self._on_keypoints, taken[0])

    def _on_keypoints(self, msg):
        """Answer one keypoint cloud: serialized bytes, or a PointCloud2."""
        self._counts['messages_received'] += 1
        if self._pair is None:
            self._drop('no_rig', self._rig_status)
            return
        # One object for the whole message: the kernel carries its rig too.
        kernel = self._kernel
        try:
            if isinstance(msg, bytes):
                msg = self._cloud_reader.read(msg)
            pairs = read_keypoint_block(msg)
        except CloudFormatError as exc:
            self._drop(exc.reason, str(exc))
            return
        except ValueError as exc:   # bytes that are no PointCloud2
            self._drop('undecodable', str(exc))
            return
        config = self._config
        if not config.keypoints_rectified:
            left, right = config.triangulation_pair
            pairs = pair_array(rectify_points(pairs[:, 0:2], self._models[left]),
                               rectify_points(pairs[:, 2:4], self._models[right]))
        n = pairs.shape[0]
        self._counts['pairs_received'] += n
        count, dense = self._fill(kernel, pairs, n)
        self._points_pub.publish(self._writer().serialized(msg.header.stamp, count, dense))
        self._counts['messages_published'] += 1

    def _fill(self, kernel, pairs, n):
        """Triangulate into the output message's buffer; return (points kept, dense)."""
        columns = self._writer().columns(self._config.base_frame, n)
        drop = self._config.drop_invalid
        if drop and self._valid.shape[0] < n:
            self._valid = np.empty(n, dtype=np.bool_)
        valid = self._valid[:n] if drop else None
        covariance = self._track_config.publish_covariance
        # The kernel writes packed 20-byte records: straight into the message,
        # or (with covariance fields after them) into a block copied in.
        records = np.empty((n, len(POINT_FIELDS)), dtype=np.float32) if covariance \
            else columns
        # One kernel pass: the records, NaN x, y, z where invalid, counts by reason.
        counts = triangulate_records(kernel, pairs, records, valid_out=valid,
                                     backend=self._backend)
        if covariance:
            columns[:, :len(POINT_FIELDS)] = records
        kept, dense = n, True
        if counts.valid != n:
            for reason, count in counts.invalid().items():
                if count:
                    self._counts[f'invalid_pairs.{reason}'] += count
            if drop:
                kept = counts.valid
                columns[:kept] = columns[valid]
            else:
                dense = False
        if covariance:
            add_pair_covariance(columns[:kept], kernel.rig, self._track_config.pixel_noise_px)
        return kept, dense

    def _writer(self):
        """Return the output cloud: with covariance fields or without."""
        return self._output_covariance if self._track_config.publish_covariance \
            else self._output

    def _on_tracks(self, msg):
        self._counts['track_messages_received'] += 1
        if self._tracks.geometry is None:
            self._drop('no_rig', f'keypoint_tracks: {self._tracks.status}')
            return
        try:
            cloud = self._tracks.process(msg, self._config, self._track_config, self._models)
        except CloudFormatError as exc:
            self._drop(exc.reason, f'keypoint_tracks: {exc}')
            return
        self._track_points_pub.publish(cloud)
        self._counts['track_messages_published'] += 1

    def _on_observations(self, msg):
        try:
            observations = read_reference_observations(msg, self._camera_names)
        except CloudFormatError as exc:
            self._drop(exc.reason, f'reference_observations: {exc}')
            return
        self._counts['observation_messages_received'] += 1
        kept = self._screened(observations, 'reference_observations')
        if kept.shape[0]:
            self._marks_topic.append(kept)

    # -- services ---------------------------------------------------------

    def _stored_count(self):
        """Return how many marks are stored, without joining them."""
        return self._marks_file.shape[0] + sum(marks.shape[0] for marks in self._marks_topic)

    def _stored_observations(self):
        return np.concatenate([self._marks_file] + self._marks_topic)

    def _on_clear(self, request, response):
        count = self._stored_count()
        self._marks_topic = []
        self._marks_file = self._marks_file[:0]
        tracks = self._tracks.clear()
        response.success = True
        response.message = f'cleared {count} reference marks' + (
            f' and {tracks} tracks' if tracks else '')
        return response

    async def _on_correct(self, request, response):
        if self._jobs.get('correction') is not None:
            response.success = False
            response.message = 'correction failed: a correction is already running'
            return response
        try:
            job, snapshot = self._correction_inputs()
        except ValueError as exc:
            response.success = False
            response.message = f'correction failed: {exc}'
            self.get_logger().warn(response.message)
            return response
        future = Future()
        self._jobs['correction'] = WorkerJob(
            'correction', job, lambda outcome: self._post(lambda: future.set_result(outcome)))
        try:
            outcome = await future
        finally:
            self._jobs.pop('correction', None)
        try:
            summary, report = self._apply_correction(outcome, snapshot)
        except ValueError as exc:
            response.success = False
            response.message = f'correction failed: {exc}'
            self.get_logger().warn(response.message)
            return response
        response.success = True
        response.message = summary + '\n' + json.dumps(report)
        self.get_logger().info(summary)
        return response

    def _correction_inputs(self):
        """Return the worker job's arguments and what the result must be applied to."""
        config = self._config
        names = self._camera_names
        if len(names) < 3:
            raise ValueError(f'the correction needs three or more cameras, the rig has '
                             f'{len(names)} ({", ".join(names)})')
        source = self._track_config.correction_source
        observations = self._stored_observations()
        if source == 'tracks':
            observations = observations[:0]
        tracks = self._tracks.correction_tracks(self._track_config) if source != 'marks' \
            else observations[:0]
        if observations.shape[0] == 0 and tracks.shape[0] == 0:
            raise ValueError({
                'marks': 'no reference observations stored (publish them on '
                         'reference_observations or set reference_observations_file)',
                'tracks': 'no tracks seen by three or more cameras stored (publish them on '
                          'keypoint_tracks)',
                'both': 'no reference observations and no tracks seen by three or more '
                        'cameras stored'}[source])
        centres = np.stack([principal_point(config, name, self._models[name])
                            for name in names])
        offsets = observations.copy()
        if not config.keypoints_rectified:
            for index, name in enumerate(names):
                if self._models[name] is None:
                    raise ValueError(f'no camera info received yet for camera {name!r}')
                offsets[:, index] = rectify_points(offsets[:, index], self._models[name])
        # Stored tracks are rectified already.
        offsets = np.concatenate([offsets, tracks]) - centres[None]
        pair = tuple(names.index(name) for name in config.triangulation_pair)
        job = {'offsets': offsets, 'centres': centres, 'anchors': config.anchors(),
               'iterations': config.correction_iterations, 'camera_names': list(names),
               'pair': pair, 'report_file': str(self._value('correction_report_file') or ''),
               # Noisy feature tracks: each determinant weighted by its gradient.
               'weighting': 'gradient' if tracks.shape[0] else 'none'}
        # The drift monitor's estimate on the same tracks, in the same gauge.
        drift = self._tracks.drift(self._track_config).estimate if tracks.shape[0] else None
        snapshot = {name: config.principal_point_corrections[name].copy() for name in names}
        return job, (snapshot, int(observations.shape[0]), int(tracks.shape[0]), drift)

    def _apply_correction(self, outcome, snapshot):
        """Set the corrected principal points in one atomic update; return the answer."""
        if not outcome.ok:
            raise ValueError(outcome.error)
        before, marks, tracks, drift = snapshot
        config = self._config
        names = self._camera_names
        if any(not np.array_equal(before[name], config.principal_point_corrections[name])
               for name in names):
            raise ValueError('the principal-point corrections changed while it ran; '
                             'run it again')
        increments = outcome.value['increments']
        totals = {name: before[name] + increments[index] for index, name in enumerate(names)}
        result = self.set_parameters_atomically([
            Parameter(f'cameras.{name}.principal_point_correction',
                      Parameter.Type.DOUBLE_ARRAY, [float(v) for v in totals[name]])
            for name in names])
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
        report_file = str(self._value('correction_report_file') or '')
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

    # -- diagnostics --------------------------------------------------------

    def counts(self):
        """Return a copy of the message and drop counters."""
        return dict(self._counts)

    def _status(self, drift=''):
        """Return the diagnostic level and message of the node's state."""
        level, parts = self._rig_level, [self._rig_status]
        if drift:
            level = max(level, DiagnosticStatus.WARN)
            parts.append(drift)
        pair = self._config.triangulation_pair
        for camera in self._camera_names:
            reason = self._rejected_info.get(camera)
            if reason is None:
                continue
            if camera in pair:
                level = max(level, DiagnosticStatus.WARN)
            kept = 'using its last good one' if self._models[camera] is not None else \
                'none accepted yet'
            parts.append(f'{camera}/camera_info rejected ({reason}); {kept}')
        for topic, writers in self._unmatched_writers().items():
            level = max(level, DiagnosticStatus.WARN)
            parts.append(f'{topic}: {", ".join(writers)} publish(es) best effort, which this '
                         'reliable subscription cannot receive (replaying a bag: give ros2 bag '
                         'play a reliable QoS override)')
        if self._file_status.startswith('reference_observations_file:'):
            level = max(level, DiagnosticStatus.WARN)
            parts.append(self._file_status)
        counts = self._counts
        info = counts['dropped.bad_camera_info']
        keypoints = sum(v for k, v in counts.items()
                        if k.startswith('dropped.') and k != 'dropped.bad_camera_info')
        if keypoints:
            parts.append(f'{keypoints} keypoint/observation messages dropped')
        if info:
            parts.append(f'{info} camera-info messages rejected')
        return level, '; '.join(parts)

    def _unmatched_writers(self):
        """Return {topic: [node names]} of best-effort publishers of the reliable inputs."""
        found = {}
        for subscription in self._reliable_inputs:
            topic = subscription.topic_name
            try:
                writers = self.get_publishers_info_by_topic(topic)
            except Exception:   # noqa: B902 - the graph is gone at shutdown
                continue
            best_effort = sorted({w.node_name or '(unnamed)' for w in writers
                                  if w.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT})
            if best_effort:
                found[topic] = best_effort
        return found

    def _publish_diagnostics(self):
        counts = self._counts
        drift, track_values = self._tracks.diagnostic_values(self._track_config)
        level, message = self._status(drift)
        status = DiagnosticStatus(name=NODE_NAME, hardware_id='stereo_normal_ros',
                                  level=level, message=message)
        values = {
            'rig_ready': 'true' if self._pair is not None else 'false',
            'messages_received': counts['messages_received'],
            'messages_published': counts['messages_published'],
            'pairs_received': counts['pairs_received'],
            'observations_stored': self._stored_count(),
            'correction_running': 'true' if self._jobs.get('correction') else 'false',
        }
        values.update(track_values)
        values.update(sorted((k, v) for k, v in counts.items() if k not in values))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def destroy_node(self):
        """Stop the workers, log the counters, then destroy the node."""
        for name in list(self._jobs):
            self._cancel_job(name)
        summary = ', '.join(f'{k} {v}' for k, v in sorted(self._counts.items())) or 'nothing'
        text = f'shutting down; counts: {summary}'
        if self.context.ok():
            self.get_logger().info(text)
        else:   # after a signal the context is gone, and /rosout with it
            print(f'[{NODE_NAME}] {text}', file=sys.stderr)
        super().destroy_node()


def _image_bounds(model, margin):
    """Return (u_low, u_high, v_low, v_high) a keypoint must lie within, px (inf: unknown)."""
    if model is None or model.width <= 0 or model.height <= 0:
        return (-math.inf, math.inf, -math.inf, math.inf)
    # Pixel centres at integers: the image spans -0.5 .. size - 0.5.
    return (-0.5 - margin, model.width - 0.5 + margin,
            -0.5 - margin, model.height - 0.5 + margin)


def main(args=None):
    """Run the node until shutdown (``ros2 run stereo_normal_ros triangulation_node``)."""
    def make_node():
        return TriangulationNode(warm_up_kernel=False)
    # The kernel is warmed up once the node exists: a signal during a first
    # compilation (seconds) is then a clean shutdown of a node that exists.
    return run_node(make_node, NODE_NAME, args=args,
                    prepare=lambda node: node.warm_up_kernel())


if __name__ == '__main__':
    sys.exit(main())
