# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The transport alone: both images to a bare rclpy relay and its answer back, for ``bench-matcher``.

What the pipelines' latency cannot go below on this machine: the images of
a frame published as the pipelines get them (reliable, serialized once and
restamped, the same Fast DDS profile) to a subprocess that takes them as
serialized bytes (``raw=True``, as the matcher) and, once both of a stamp
are in, publishes an empty ``points`` cloud with that stamp; timed from the
first publish to that cloud's arrival. No matching, no triangulation: the
image transport, one executor round per image, and a small message back.

With ``--first-image`` the relay answers as soon as the left image of a
stamp is in (it still takes the right one), and the frame is timed to the
moment that image's callback began, which every answer carries in its
``frame_id`` (``time.perf_counter``: on Linux the one monotonic clock of
every process), not to the answer's arrival: the bench publishes the right
image before it can take an answer. That is the part of the transport no
pipeline can hide behind its work, since none of the work can start before
the first image is in: a pipeline's median is at least the compute's plus
this one's.

The relay runs as ``python -m stereo_normal_ros.tools.bench_transport
[--first-image]``.
"""

import pathlib
import struct
import sys
import time
from typing import Any, Callable, Iterator, Mapping, Sequence

__all__ = ['AnswerGate', 'FIRST_IMAGE', 'RELAY_NAME', 'SLOWEST', 'TRANSPORT', 'at_rate',
           'main', 'slowest_frames', 'timed_frames', 'transport_floor']

RELAY_NAME = 'bench_image_relay'
#: The rows' names: the relay answers once both images are in, or once the first is.
TRANSPORT = 'transport only'
FIRST_IMAGE = 'first image only'
#: How many of a pipeline's slowest frames its row describes.
SLOWEST = 3
_CAMERAS = ('left', 'right')
_READY_TIMEOUT_S = 30.0
_DRAIN_TIMEOUT_S = 10.0
_WARM_UP_FRAMES = 3
_STOP_TIMEOUT_S = 5.0
_STAMP = struct.Struct('<iI')


def timed_frames(spin_once: Callable[[float], object], publishers: Mapping[str, Any],
                 serialized: Mapping[str, bytes], arrived: Mapping[tuple, float],
                 frames: int, rate_hz: float, drain: Callable[[Callable[[], bool]], object],
                 already_sent: int = 0) -> dict:
    """
    Publish ``frames`` frames at ``rate_hz``; return ``{(sec, nanosec): first publish time}``.

    ``serialized``: ``{camera: serialized Image}``, restamped per frame
    (:func:`stereo_normal_ros.tools.bench_pipeline.restamped`) before the
    clock starts; ``arrived``: ``{(sec, nanosec): perf_counter time}`` the
    caller's subscription fills while ``spin_once(timeout_s)`` spins;
    ``drain(predicate)`` spins until every frame is in or gives up. ``already_sent``:
    the frames sent before these (their stamps come first).
    """
    from stereo_normal_ros.tools.bench_pipeline import restamped
    sent = {}
    # Spinning returns at each callback: the answers are taken as they come.
    for frame in at_rate(frames, rate_hz, spin_once):
        key = divmod((already_sent + frame + 1) * 10 ** 7 + 10 ** 9, 10 ** 9)
        frame_bytes = {name: restamped(data, key) for name, data in serialized.items()}
        sent[key] = time.perf_counter()
        for name, data in frame_bytes.items():
            publishers[name].publish(data)
    drain(lambda: all(key in arrived for key in sent))
    return sent


def at_rate(frames: int, rate_hz: float, spin_once: Callable[[float], object]) -> Iterator[int]:
    """
    Yield 0 .. ``frames`` - 1, each at its due time at ``rate_hz``, the first a period from now.

    Until then ``spin_once(timeout_s)`` waits (an executor's: it sleeps in
    the wait set, or returns early at a callback and is called again).
    """
    period = 1.0 / rate_hz
    first = time.perf_counter() + period
    for frame in range(frames):
        due = first + frame * period
        while (now := time.perf_counter()) < due:
            spin_once(due - now)
        yield frame


def slowest_frames(sent: Mapping[Any, float], points: Mapping[Any, float],
                   pairs: Mapping[Any, float], count: int = SLOWEST) -> tuple[list, list]:
    """
    Describe a pipeline's ``count`` slowest frames, and the frames it lost.

    ``sent``, ``points`` and ``pairs``: ``{frame key: perf_counter time}`` of
    each frame's first publish, of its ``points``' arrival and of its
    ``keypoint_pairs``' arrival. Returns the slowest frames, slowest first,
    each ``{'frame': its number in the order sent (from 0), 'sent_s': when
    it was sent, seconds after the first frame, 'ms': to its points,
    'to_pairs_ms': to its pairs (None if they did not arrive)}``, and the
    numbers of the frames whose points never arrived. Whether a late frame
    was late before its pairs (the images' way and the matching) or after
    them (the triangulation and the points' way) tells where to look.
    """
    order = sorted(sent, key=sent.__getitem__)
    if not order:
        return [], []
    first = sent[order[0]]
    arrived = [(number, key) for number, key in enumerate(order) if key in points]
    arrived.sort(key=lambda frame: points[frame[1]] - sent[frame[1]], reverse=True)
    slowest = [{'frame': number, 'sent_s': sent[key] - first,
                'ms': 1e3 * (points[key] - sent[key]),
                'to_pairs_ms': 1e3 * (pairs[key] - sent[key]) if key in pairs else None}
               for number, key in arrived[:count]]
    return slowest, [number for number, key in enumerate(order) if key not in points]


def transport_floor(log_folder: pathlib.Path, messages: Mapping[str, Any], frames: int,
                    rate_hz: float, first_image: bool = False) -> dict:
    """
    Time ``frames`` image pairs at ``rate_hz`` through the bare relay; return the latencies.

    ``first_image``: the relay answers each frame at its left image (both
    are still published and taken), not once both are in.

    Returns
    -------
    dict
        ``pipeline`` (:data:`TRANSPORT` or :data:`FIRST_IMAGE`), ``frames``,
        ``received``, ``rate_hz``, the seconds of every received frame
        (``seconds``), and ``slowest_frames`` and ``lost_frames`` of
        :func:`slowest_frames` (no pairs).

    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Image, PointCloud2
    from stereo_normal_ros.tools.bench_pipeline import restamped
    from stereo_normal_ros.tools.ros_env import (
        log_tail, shut_down_client, start_logged, stop_process)

    serialized = {name: serialize_message(messages[name]) for name in _CAMERAS}
    log = log_folder / f'{RELAY_NAME}.log'
    context = rclpy.Context()
    node = executor = None
    process = start_logged(['-m', 'stereo_normal_ros.tools.bench_transport']
                           + (['--first-image'] if first_image else []), log)
    try:
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node('bench_transport_client', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        publishers = {name: node.create_publisher(Image, f'/{name}/image_rect', reliable)
                      for name in _CAMERAS}
        arrived: dict = {}

        def on_points(msg: Any) -> None:
            # The first image's relay says when it took that image.
            arrived[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = (
                float(msg.header.frame_id) if first_image else time.perf_counter())
        subscription = node.create_subscription(
            PointCloud2, '/points', on_points,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

        def spin_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> bool:
            end = time.monotonic() + timeout_s
            while not predicate():
                if process.poll() is not None:
                    raise OSError(f'the image relay exited with code {process.returncode}:\n'
                                  + log_tail(log))
                if time.monotonic() > end:
                    if what:
                        raise OSError(f'timed out after {timeout_s:g} s waiting for {what}')
                    return False
                executor.spin_once(timeout_sec=0.01)
            return True
        spin_until(lambda: all(p.get_subscription_count() >= 1 for p in publishers.values())
                   and subscription.get_publisher_count() >= 1, _READY_TIMEOUT_S,
                   'the image relay to subscribe the images')
        # Discovery may still be completing: frames until one comes back.
        for attempt in range(1, 10 * _WARM_UP_FRAMES + 1):
            key = (0, attempt)
            for name, data in serialized.items():
                publishers[name].publish(restamped(data, key))
            spin_until(lambda: key in arrived, 2.0, '')
            if sum(1 for k in arrived if k[0] == 0) >= _WARM_UP_FRAMES:
                break
        sent = timed_frames(lambda timeout: executor.spin_once(timeout_sec=timeout),
                            publishers, serialized, arrived, frames, rate_hz,
                            lambda done: spin_until(done, _DRAIN_TIMEOUT_S, ''))
        seconds = [arrived[key] - start for key, start in sent.items() if key in arrived]
        slowest, lost = slowest_frames(sent, arrived, {})
    finally:
        shut_down_client(executor, node, context)
        problem = stop_process(process, _STOP_TIMEOUT_S)
    if problem:
        raise OSError(f'the image relay {problem}:\n' + log_tail(log))
    return {'pipeline': FIRST_IMAGE if first_image else TRANSPORT, 'frames': frames,
            'received': len(seconds), 'rate_hz': rate_hz, 'seconds': seconds,
            'slowest_frames': slowest, 'lost_frames': lost}


class AnswerGate:
    """When the relay answers: once every camera of ``answer_at`` is in for a stamp, and once."""

    def __init__(self, answer_at: frozenset):
        self._answer_at = answer_at
        self._waiting: dict = {}
        self._answered: tuple = ()

    def image_in(self, key: tuple, camera: str) -> bool:
        """Note ``camera``'s image of stamp ``key``; return whether to answer that stamp now."""
        if self._answered and key <= self._answered:
            return False            # answered already (or older than an answered one)
        cameras = self._waiting.setdefault(key, set())
        cameras.add(camera)
        if not self._answer_at <= cameras:
            return False
        for older in [k for k in self._waiting if k <= key]:
            del self._waiting[older]
        self._answered = key
        return True


def _relay_node(first_image: bool) -> Any:
    """Return the bare relay (rclpy initialised): a stamp out once its images are in."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, PointCloud2

    node = Node(RELAY_NAME)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    publisher = node.create_publisher(PointCloud2, '/points', reliable)
    gate = AnswerGate(frozenset(_CAMERAS[:1] if first_image else _CAMERAS))

    def on_image(data: bytes, camera: str) -> None:
        taken = time.perf_counter()
        # The stamp straight from the bytes (after the 4-byte encapsulation).
        key = _STAMP.unpack_from(data, 4)
        if gate.image_in(key, camera):
            cloud = PointCloud2()
            cloud.header.frame_id = repr(taken)
            cloud.header.stamp.sec, cloud.header.stamp.nanosec = key
            publisher.publish(cloud)
    for camera in _CAMERAS:
        node.create_subscription(Image, f'/{camera}/image_rect',
                                 lambda data, camera=camera:  # type: ignore[misc]  # rclpy
                                 on_image(data, camera), reliable, raw=True)
    return node


def main(argv: Sequence[str] | None = None) -> int:
    """Run the relay until SIGINT (as a subprocess of :func:`transport_floor`)."""
    from stereo_normal_ros.tools.ros_env import spin_until_interrupted
    args = list(sys.argv[1:] if argv is None else argv)
    if args not in ([], ['--first-image']):
        print('usage: python -m stereo_normal_ros.tools.bench_transport [--first-image]',
              file=sys.stderr)
        return 2
    return spin_until_interrupted(lambda: _relay_node(first_image=bool(args)))


if __name__ == '__main__':
    sys.exit(main())
