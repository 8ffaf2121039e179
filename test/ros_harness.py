# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Run the real node and a test client over real rclpy (localhost DDS)."""

import pathlib
import threading
import time

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import InvalidHandle
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, ShutdownException
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from stereo_normal_ros.ros.parameter_file import flat_parameters, load_node_parameters
from stereo_normal_ros.ros.pointcloud import make_point_cloud
from stereo_normal_ros.ros.triangulation_node import NODE_NAME, TriangulationNode
from waiting import HANG_GUARD_S

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'stereo_normal.yaml'
FOCAL_PX = 700.0
CENTRE_PX = (640.0, 360.0)
# The default config's cameras, base frame.
LEFT = np.array([0.30, 0.06, 0.80])
RIGHT = np.array([0.30, -0.06, 0.80])
TOP = np.array([0.30, 0.0, 0.92])


def scene(count=200, seed=0):
    """
    Return points 2-15 m ahead that every default camera sees (inside its 1280x720 image).

    ``seed``: an int, or a numpy Generator to draw from.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    depth = rng.uniform(2.0, 15.0, count)
    return np.stack([depth, rng.uniform(-0.8, 0.8, count) * (depth - 0.3),
                     rng.uniform(0.0, 1.0, count)], axis=1)


def config_parameters(overrides=None):
    """Return the default config's parameters as rclpy Parameters, with overrides."""
    flat = flat_parameters(load_node_parameters(CONFIG, NODE_NAME))
    flat.update(overrides or {})
    return [Parameter(k, value=v) for k, v in flat.items()]


def camera_info(tx_m=0.0, focal=FOCAL_PX, centre=CENTRE_PX):
    """Return a rectified CameraInfo (1280x720); ``tx_m`` is the baseline term."""
    msg = CameraInfo(width=1280, height=720, distortion_model='plumb_bob')
    msg.header.frame_id = 'camera'
    msg.k = [focal, 0.0, centre[0], 0.0, focal, centre[1], 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [focal, 0.0, centre[0], -focal * tx_m, 0.0, focal, centre[1], 0.0,
             0.0, 0.0, 1.0, 0.0]
    msg.d = [0.0] * 5
    return msg


def pixels(points, position, centre=CENTRE_PX, focal=FOCAL_PX):
    """Project base_link points into a default-config camera at ``position`` (u, v)."""
    # Default config: camera z = +x, camera x = -y, camera y = -z of base_link.
    rel = np.asarray(points, dtype=np.float64) - position
    u = centre[0] + focal * (-rel[:, 1]) / rel[:, 0]
    v = centre[1] + focal * (-rel[:, 2]) / rel[:, 0]
    return np.stack([u, v], axis=1)


def keypoint_cloud(uv_left, uv_right, stamp_ns=0, dtype=np.float32):
    """Return a keypoint-pair PointCloud2."""
    header = Header(frame_id='camera')
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    return make_point_cloud(header, np.hstack([uv_left, uv_right]),
                            ('u_left', 'v_left', 'u_right', 'v_right'), dtype=dtype)


class SpunNodes:
    """Nodes of ``self.context`` spun by a MultiThreadedExecutor in a background thread."""

    def _spin(self, nodes, threads):
        self._spun = list(nodes)
        self.executor = MultiThreadedExecutor(num_threads=threads, context=self.context)
        for node in self._spun:
            self.executor.add_node(node)
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._spin_until_closed, daemon=True)
        self._thread.start()

    def _spin_until_closed(self):
        """
        Spin the executor until :meth:`close`.

        rclpy's MultiThreadedExecutor builds its wait set in this thread while
        callbacks run in the others. A callback that destroys entities (a
        lifecycle transition destroys what configure built) can leave one in
        the list being gone through, already being destroyed: InvalidHandle.
        It is gone from the next round, so the round starts again; otherwise
        the thread would die and nothing (the client's answers either) be spun.
        Whatever a round raises while :meth:`close` shuts the executor down
        ends the loop.
        """
        while not self._closing.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except InvalidHandle:
                continue
            except (ShutdownException, ExternalShutdownException):
                break
            except Exception:   # noqa: B902 - re-raised unless close() is tearing it down
                if self._closing.is_set():
                    break
                raise

    def wait_for(self, predicate, timeout=HANG_GUARD_S):
        """
        Wait until ``predicate()`` is true; return whether it became true.

        The default timeout is a hang guard (see ``waiting``); a test that
        expects nothing to happen passes a short one.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()

    def wait_for_subscribers(self, publisher, timeout=HANG_GUARD_S):
        """Wait until ``publisher`` is matched."""
        assert self.wait_for(lambda: publisher.get_subscription_count() > 0, timeout), \
            f'timed out after {timeout:g} s waiting for a subscriber of {publisher.topic_name}'

    def publish_until(self, messages, ready, timeout=HANG_GUARD_S):
        """
        Publish ``(publisher, message)`` pairs until ``ready()`` or timeout; return ``ready()``.

        Each publisher first waits for a subscriber; then all publish again
        every 0.1 s, for a subscriber that missed a message.
        """
        for publisher, _ in messages:
            self.wait_for_subscribers(publisher)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for publisher, message in messages:
                publisher.publish(message)
            if self.wait_for(ready, 0.1):
                return True
        return ready()

    def close(self):
        """Stop spinning and shut everything down."""
        self._closing.set()
        self.executor.shutdown()
        self._thread.join(timeout=HANG_GUARD_S)
        for node in self._spun:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class Harness(SpunNodes):
    """The node under test plus a client node, spun in a background thread."""

    def __init__(self, overrides=None):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = TriangulationNode(context=self.context,
                                      parameter_overrides=config_parameters(overrides))
        self.client = rclpy.create_node('test_client', context=self.context)
        self.received = []
        self._lock = threading.Condition()
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.client.create_subscription(PointCloud2, 'points', self._on_points, reliable)
        self.pairs_pub = self.client.create_publisher(PointCloud2, 'keypoint_pairs', reliable)
        self.observations_pub = self.client.create_publisher(
            PointCloud2, 'reference_observations', reliable)
        self.info_pubs = {name: self.client.create_publisher(
            CameraInfo, f'{name}/camera_info', 10) for name in ('left', 'right', 'top')}
        self._spin([self.node, self.client], threads=2)

    def _on_points(self, msg):
        with self._lock:
            self.received.append(msg)
            self._lock.notify_all()

    def send_camera_info(self, infos=None, timeout=HANG_GUARD_S):
        """Publish camera info until the node has a rig (or ``timeout``); return whether it has."""
        infos = infos or {'left': camera_info(), 'right': camera_info(0.12),
                          'top': camera_info()}
        return self.publish_until(
            [(self.info_pubs[name], info) for name, info in infos.items()],
            lambda: all(self.node.pairs.models.get(n) is not None for n in infos), timeout)

    def send_pairs(self, msg, expect=1, timeout=HANG_GUARD_S):
        """
        Publish one keypoint message; return the outputs that arrived after it.

        Waits for ``expect`` outputs, at most ``timeout`` s (a short one when
        none is expected).
        """
        self.wait_for_subscribers(self.pairs_pub)
        with self._lock:
            before = len(self.received)
        self.pairs_pub.publish(msg)
        with self._lock:
            self._lock.wait_for(lambda: len(self.received) >= before + expect, timeout)
            return self.received[before:]

    def call(self, service, timeout=HANG_GUARD_S):
        """Call a Trigger service of the node; return the response."""
        client = self.client.create_client(Trigger, f'/{NODE_NAME}/{service}')
        assert client.wait_for_service(timeout_sec=timeout), \
            f'timed out after {timeout:g} s waiting for the service {service}'
        future = client.call_async(Trigger.Request())
        assert self.wait_for(future.done, timeout), \
            f'timed out after {timeout:g} s waiting for the answer of {service}'
        return future.result()
