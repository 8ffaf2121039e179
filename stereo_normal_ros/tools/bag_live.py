# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Play a bag and record one over rclpy, like ``ros2 bag play`` and ``ros2 bag record``.

- :class:`BagPlayer`: publishes a bag's serialized messages with rclpy the
  way ``ros2 bag play`` does, at the recorded timing (scaled) or as fast as
  possible.
- :class:`BagRecorder`: subscribes to topics with ``raw=True`` and writes
  what arrives, with its receive time, like ``ros2 bag record``.

The bags themselves (records, writer, reader) are
:mod:`stereo_normal_ros.tools.bag`.
"""

import functools
import queue
import threading
import time
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Tuple, Union

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from stereo_normal_ros.tools.bag import BagPath, BagRecord, BagWriter, message_class
from stereo_normal_ros.tools.bag import message_type_name

__all__ = ['BagPlayer', 'BagRecorder', 'QoSChoice']

# Default QoS of the player's publishers and the recorder's subscriptions:
# reliable, volatile, deep enough that a burst replayed as fast as possible
# is not overwritten before it is delivered.
_DEFAULT_DEPTH = 1000
_NS_PER_S = 1_000_000_000

#: One QoS profile for every topic, or topic -> profile (None: the default).
QoSChoice = Union[None, QoSProfile, Dict[str, QoSProfile]]


def _default_qos() -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=_DEFAULT_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _qos_for(qos_profile: QoSChoice, topic: str) -> QoSProfile:
    if qos_profile is None:
        return _default_qos()
    if isinstance(qos_profile, dict):
        return qos_profile.get(topic) or _default_qos()
    return qos_profile


class BagPlayer:
    """
    Publish a bag's serialized messages with rclpy, like ``ros2 bag play``.

    The publishers are created at construction, so that the caller can wait
    for subscribers (:meth:`wait_for_subscribers`) before :meth:`play`.
    Publishing raw CDR bytes sends them unchanged.

    Parameters
    ----------
    node : rclpy.node.Node
        Node that owns the publishers.
    records : iterable of BagRecord
        Messages to play, sorted by time stamp here (stable).
    qos_profile : rclpy.qos.QoSProfile or dict, optional
        One profile for every topic, or topic -> profile; default reliable,
        volatile, keep last 1000.

    Raises
    ------
    ValueError
        If a message type is not installed or a topic has two types.

    """

    def __init__(self, node: Node, records: Iterable[BagRecord], *,
                 qos_profile: QoSChoice = None) -> None:
        self.records = sorted(records, key=lambda record: record.timestamp_ns)
        self.publishers: Dict[str, Any] = {}
        types: Dict[str, str] = {}
        for record in self.records:
            if types.setdefault(record.topic, record.msgtype) != record.msgtype:
                raise ValueError(f'topic {record.topic} has two types: '
                                 f'{types[record.topic]} and {record.msgtype}')
        for topic, msgtype in types.items():
            self.publishers[topic] = node.create_publisher(
                message_class(msgtype), topic, _qos_for(qos_profile, topic))
        self._node = node

    def wait_for_subscribers(self, count: int = 1, timeout_s: float = 10.0, *,
                             sleep: Callable[[float], Any] = time.sleep) -> bool:
        """
        Wait until every publisher is matched by at least `count` subscriptions.

        Parameters
        ----------
        count : int, optional
            Subscriptions needed per topic.
        timeout_s : float, optional
            How long to wait, seconds.
        sleep : callable, optional
            Called with a duration in seconds while waiting (e.g. a function
            that spins an executor).

        Returns
        -------
        bool
            True if matched in time.

        """
        deadline = time.monotonic() + float(timeout_s)
        while True:
            if all(p.get_subscription_count() >= count for p in self.publishers.values()):
                return True
            if time.monotonic() >= deadline:
                return False
            sleep(0.01)

    def play(self, *, rate: Optional[float] = 1.0,
             sleep: Callable[[float], Any] = time.sleep) -> int:
        """
        Publish every record, in time-stamp order.

        Parameters
        ----------
        rate : float or None, optional
            Playback speed relative to the recorded timing (1.0: real time);
            None publishes as fast as possible.
        sleep : callable, optional
            Called with a duration in seconds to wait for the next message;
            it may return early (it is called again).

        Returns
        -------
        int
            Number of messages published.

        Raises
        ------
        ValueError
            If `rate` is not positive.

        """
        if rate is not None and not rate > 0.0:
            raise ValueError(f'rate must be > 0 or None, got {rate!r}')
        if not self.records:
            return 0
        first_ns = self.records[0].timestamp_ns
        start = time.monotonic()
        for record in self.records:
            if rate is not None:
                due = start + (record.timestamp_ns - first_ns) / (_NS_PER_S * rate)
                while (remaining := due - time.monotonic()) > 0.0:
                    sleep(remaining)
            self.publishers[record.topic].publish(record.data)
        return len(self.records)

    def destroy(self) -> None:
        """Destroy the publishers."""
        for publisher in self.publishers.values():
            self._node.destroy_publisher(publisher)
        self.publishers = {}


class BagRecorder:
    """
    Subscribe to topics with ``raw=True`` and write what arrives to a new bag.

    Like ``ros2 bag record``: the bag time stamp is the receive time (the
    node's clock), and a topic's offered QoS (from its publishers at its
    first message) is stored in the metadata. Callbacks may run on any
    executor thread. Close it (or use it as a context manager) to finish
    the bag.

    Parameters
    ----------
    node : rclpy.node.Node
        Node that owns the subscriptions.
    path : str or pathlib.Path
        Bag directory to create; must not exist.
    topics : dict
        Topic -> message class or ROS type name.
    storage : {'mcap', 'sqlite3'}, optional
        Storage plugin.
    qos_profile : rclpy.qos.QoSProfile or dict, optional
        One profile for every subscription, or topic -> profile; default
        reliable, volatile, keep last 1000.

    Attributes
    ----------
    counts : dict
        Topic -> messages written so far.

    Raises
    ------
    FileExistsError
        If `path` exists.
    ValueError
        On an unknown storage or message type.

    """

    def __init__(self, node: Node, path: BagPath, topics: Mapping[str, Union[type, str]], *,
                 storage: str = 'mcap', qos_profile: QoSChoice = None) -> None:
        self._node = node
        self._lock = threading.Lock()
        self._types: Dict[str, str] = {}
        for topic, kind in topics.items():
            self._types[node.resolve_topic_name(topic)] = (
                kind if isinstance(kind, str) else message_type_name(kind))
        classes = {topic: message_class(msgtype) for topic, msgtype in self._types.items()}
        # One thread owns the writer from open to close: storage back ends
        # such as sqlite3 refuse to be used from another thread, and the
        # executor may run the callbacks on any.
        self._queue: 'queue.SimpleQueue[Optional[Tuple[str, Any]]]' = queue.SimpleQueue()
        self._opened = threading.Event()
        self._error: Optional[Exception] = None
        self._closed = False
        self._thread = threading.Thread(target=self._write_loop, args=(path, storage),
                                        name='bag-recorder', daemon=True)
        self._thread.start()
        self._opened.wait()
        if self._error is not None:
            self._thread.join()
            raise self._error
        self.counts = dict.fromkeys(self._types, 0)
        self._subscriptions = [
            node.create_subscription(
                classes[topic], topic, functools.partial(self._on_message, topic),
                _qos_for(qos_profile, topic), raw=True)
            for topic in self._types]

    def _write_loop(self, path: BagPath, storage: str) -> None:
        try:
            writer = BagWriter(path, storage=storage)
        except (OSError, ValueError) as exc:
            self._error = exc
            self._opened.set()
            return
        self.path = writer.path
        self._opened.set()
        try:
            for kind, argument in iter(self._queue.get, None):
                if kind == 'topic':
                    writer.add_topic(*argument)
                elif self._error is None:
                    writer.write(argument)
        except Exception as exc:    # noqa: B902 - reported by close()
            self._error = exc
        finally:
            writer.close()

    def _offered_qos(self, topic: str) -> List[QoSProfile]:
        return [info.qos_profile for info in self._node.get_publishers_info_by_topic(topic)]

    def _on_message(self, topic: str, data: bytes) -> None:
        stamp = self._node.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            if self.counts[topic] == 0:
                self._queue.put(('topic', (topic, self._types[topic],
                                           self._offered_qos(topic))))
            self._queue.put(('record', BagRecord(topic, self._types[topic], stamp, data)))
            self.counts[topic] += 1

    def matched_topic_count(self) -> int:
        """Return how many of the recorded topics have at least one matched publisher."""
        return sum(1 for s in self._subscriptions if s.get_publisher_count() > 0)

    def close(self) -> None:
        """
        Stop recording and finish the bag (idempotent); topics never seen are listed.

        Raises
        ------
        OSError, ValueError
            If writing the bag failed.

        """
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions = []
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for topic, msgtype in self._types.items():
                if self.counts[topic] == 0:
                    self._queue.put(('topic', (topic, msgtype)))
            self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error

    def __enter__(self) -> 'BagRecorder':
        """Return the recorder."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the recorder."""
        self.close()
