# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Traffic for a node started as its console script: camera info, inputs, answers.

Used by ``bench-node --startup`` (time to the first answer, messages lost)
and ``sigint-probe`` (Ctrl-C at random instants with traffic flowing). A
:class:`NodeProcess` starts a node the way its console script does
(``stereo_normal_ros.ros.executables``), in a namespace of its own; a
:class:`Traffic` is an rclpy context of this process, spun in a thread,
that publishes the node's camera info (10 Hz) and inputs (keypoint clouds
for the triangulation node, synthetic textured images for the matcher; 20
Hz, reliable, depth 10) from the moment the node's input subscription
matches, and records every answer's stamp and arrival time.
"""

import pathlib
import threading
import time
from typing import Dict, List, Optional

import numpy as np

from stereo_normal_ros.tools.ros_env import default_config_file, node_command, start_logged

__all__ = ['INPUT_PERIOD_S', 'NODES', 'NodeProcess', 'Traffic']

#: The input stream's period (20 Hz) and the camera info's (10 Hz).
INPUT_PERIOD_S = 0.05
CAMERA_INFO_PERIOD_S = 0.1
#: The node's input and output topics, and its executable, by node.
NODES = {
    'triangulation': ('keypoint_pairs', 'points', 'triangulation_node'),
    'matcher': ('left/image_rect', 'keypoint_pairs', 'stereo_matcher_node'),
}
_DEPTH = 10
_IMAGE_SIZE = (240, 320)
_DISPARITY_PX = 12
_STAMP_ORIGIN_S = 1_767_225_600


class NodeProcess:
    """
    A node started as its console script, in namespace ``namespace``, output to a log.

    Parameters
    ----------
    node : {'triangulation', 'matcher'}
        Which node.
    namespace : str
        Its namespace (``/probe3``): topics of parallel runs never meet.
    log_path : path
        Its stdout and stderr.
    environment : dict, optional
        Extra environment variables (``NUMBA_CACHE_DIR``).

    """

    def __init__(self, node: str, namespace: str, log_path: pathlib.Path,
                 environment: Optional[Dict[str, str]] = None) -> None:
        self.log_path = pathlib.Path(log_path)
        self.started = time.monotonic()
        self.process = start_logged(
            [*node_command(NODES[node][2]), '--ros-args', '--params-file',
             str(default_config_file()), '-r', f'__ns:={namespace}'],
            self.log_path, environment)

    def output(self) -> str:
        """Return what the process wrote so far."""
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def kill(self) -> None:
        """Kill it if it still runs."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


def _textured_images(camera_names, pair) -> Dict[str, np.ndarray]:
    """Return a mono8 image per camera: one random texture, shifted by the rig's disparity."""
    rng = np.random.default_rng(7)
    height, width = _IMAGE_SIZE
    texture = rng.integers(0, 256, (height, width + 4 * _DISPARITY_PX), dtype=np.uint8)
    left = texture[:, 2 * _DISPARITY_PX:2 * _DISPARITY_PX + width]
    images = {}
    for name in camera_names:
        if name == pair[1]:
            # u_right = u_left - disparity: a point in front of the rig.
            images[name] = np.ascontiguousarray(
                texture[:, 3 * _DISPARITY_PX:3 * _DISPARITY_PX + width])
        elif name == pair[0]:
            images[name] = np.ascontiguousarray(left)
        else:
            images[name] = np.ascontiguousarray(np.roll(left, _DISPARITY_PX, axis=0))
    return images


class Traffic:
    """
    Camera info and inputs to one node, answers recorded; spun in a thread of its own.

    Parameters
    ----------
    node : {'triangulation', 'matcher'}
        Which node's inputs.
    namespace : str
        The node's namespace.
    pairs : int, optional
        Pairs per keypoint cloud (triangulation node).

    Attributes
    ----------
    matched_at : float or None
        ``time.monotonic()`` when the node's input subscription matched.
    sent : list of (int, float)
        Stamp (ns) and send time of every input.
    answers : dict
        Stamp (ns) to arrival time of every answer.

    """

    def __init__(self, node: str, namespace: str, *, pairs: int = 1000) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        from stereo_normal_ros.tools.scene import RoverScene

        self.node_kind = node
        self.scene = RoverScene.from_config_file(default_config_file(),
                                                 np.random.default_rng(0))
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('node_traffic', namespace=namespace,
                                      context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        reliable = QoSProfile(depth=_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        names = self.scene.camera_names
        self._info_pubs = {name: self.node.create_publisher(
            CameraInfo, f'{name}/camera_info', reliable) for name in names}
        input_topic, output_topic, _ = NODES[node]
        if node == 'triangulation':
            from stereo_normal_ros.tools.bench_client import Stream
            self._stream = Stream(self.scene, pairs)
            self._input_pubs = {'': self.node.create_publisher(PointCloud2, input_topic,
                                                               reliable)}
        else:
            self._images = _textured_images(names, self.scene.triangulation_pair)
            self._input_pubs = {name: self.node.create_publisher(
                Image, f'{name}/image_rect', reliable) for name in names}
        self._first_input = self._input_pubs[next(iter(self._input_pubs))]
        self.node.create_subscription(PointCloud2, output_topic, self._on_answer, reliable,
                                      raw=True)
        self.matched_at: Optional[float] = None
        self.sent: List[tuple] = []
        self.answers: Dict[int, float] = {}
        self._sequence = 0
        self._inputs_on = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name='node traffic')
        self._thread.start()

    # -- the thread ---------------------------------------------------------

    def _run(self) -> None:
        next_info = next_input = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                if self.matched_at is None and self._matched():
                    self.matched_at = now
                    next_info = now
                    # The camera info goes first: the first input follows it.
                    next_input = now + 2 * INPUT_PERIOD_S
                if self.matched_at is not None:
                    if now >= next_info:
                        self._publish_camera_info()
                        next_info += CAMERA_INFO_PERIOD_S
                    if now >= next_input and self._inputs_on:
                        self._publish_input()
                        next_input += INPUT_PERIOD_S
                self.executor.spin_once(timeout_sec=0.005)
            except Exception:   # noqa: B902 - our context is being shut down
                if self._stop.is_set():
                    return
                raise

    def _matched(self) -> bool:
        return (self._first_input.get_subscription_count() >= 1
                and all(p.get_subscription_count() >= 1 for p in self._info_pubs.values()))

    def _header(self, stamp_ns: int):
        from std_msgs.msg import Header
        header = Header()
        header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, 10 ** 9)
        return header

    def _publish_camera_info(self) -> None:
        from stereo_normal_ros.tools.scene_messages import camera_info_message
        header = self._header(_STAMP_ORIGIN_S * 10 ** 9)
        for name, publisher in self._info_pubs.items():
            publisher.publish(camera_info_message(self.scene, name, header))

    def _publish_input(self) -> None:
        if self.node_kind == 'triangulation':
            stamp, data = self._stream.next_message()
            self.sent.append((stamp, time.monotonic()))
            self._input_pubs[''].publish(data)
            return
        from sensor_msgs.msg import Image
        stamp = _STAMP_ORIGIN_S * 10 ** 9 + self._sequence * 50_000_000
        self._sequence += 1
        self.sent.append((stamp, time.monotonic()))
        for name, publisher in self._input_pubs.items():
            image = self._images[name]
            msg = Image(header=self._header(stamp), height=image.shape[0],
                        width=image.shape[1], encoding='mono8', step=image.shape[1])
            msg.data = image.tobytes()
            publisher.publish(msg)

    def _on_answer(self, data: bytes) -> None:
        from stereo_normal_ros.tools.bench_client import read_stamp_ns
        self.answers.setdefault(read_stamp_ns(data), time.monotonic())

    # -- results ------------------------------------------------------------

    def first_answer_s(self) -> Optional[float]:
        """Return the seconds from the match to the first answer, None without one."""
        if self.matched_at is None or not self.answers:
            return None
        return min(self.answers.values()) - self.matched_at

    def lost(self, settle_s: float = 0.0) -> int:
        """Return how many inputs sent more than ``settle_s`` ago have no answer."""
        limit = time.monotonic() - settle_s
        return sum(1 for stamp, at in self.sent if at <= limit and stamp not in self.answers)

    def stop_inputs(self) -> None:
        """Stop publishing (answers are still recorded)."""
        self._inputs_on = False

    def close(self) -> None:
        """Stop the thread and shut our context down."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()
