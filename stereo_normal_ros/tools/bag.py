# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Write and read rosbag2 bags without the rosbag2 C++ stack.

Bags are real rosbag2 bags (metadata.yaml plus an mcap or sqlite3 file,
format version 9 as Jazzy writes it), written and read with ``rosbags``
and the Jazzy type store, so ``ros2 bag info`` / ``ros2 bag play`` on a
Jazzy install read them. Message payloads are CDR bytes exactly as rclpy
serialises them (:func:`rclpy.serialization.serialize_message`) and as a
subscription with ``raw=True`` receives them.

- :func:`write_bag` / :func:`read_bag` / :func:`bag_topics`: whole bags of
  :class:`BagRecord` (topic, type, time stamp, bytes).
- :class:`BagWriter`: incremental writer (used by the recorder).

Playing a bag and recording one over rclpy (``ros2 bag play`` /
``ros2 bag record``) is :mod:`stereo_normal_ros.tools.bag_live`.

Note that rclpy's serialiser leaves CDR alignment padding uninitialised, so
two serialisations of equal messages in different processes can differ in
those bytes: compare bags by content (deserialised), not by file hash.
"""

from dataclasses import dataclass
import functools
import importlib
import pathlib
from typing import Any, Dict, Final, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness
from rosbags.interfaces import QosReliability, QosTime
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.typesys import get_typestore, Stores

__all__ = [
    'BAG_VERSION',
    'BagPath',
    'BagRecord',
    'BagWriter',
    'STORAGES',
    'bag_topics',
    'deserialize_record',
    'message_class',
    'message_type_name',
    'read_bag',
    'serialize_record',
    'write_bag',
]

#: rosbag2 metadata version written (Jazzy's).
BAG_VERSION: Final = 9
#: Storage names accepted by the writers.
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}

_NS_PER_S = 1_000_000_000

#: A path of a bag directory.
BagPath = Union[str, pathlib.Path]


@functools.lru_cache(maxsize=1)
def _typestore():
    return get_typestore(Stores.ROS2_JAZZY)


@dataclass(frozen=True)
class BagRecord:
    """
    One serialized message of a bag.

    Attributes
    ----------
    topic : str
        Fully qualified topic name, e.g. ``/keypoint_pairs``.
    msgtype : str
        ROS type name, e.g. ``sensor_msgs/msg/PointCloud2``.
    timestamp_ns : int
        Bag time stamp (record time), nanoseconds since the epoch.
    data : bytes
        CDR-serialized message (with its 4-byte encapsulation header).

    """

    topic: str
    msgtype: str
    timestamp_ns: int
    data: bytes


def message_type_name(msg_class: Any) -> str:
    """
    Return the ROS type name of a message class or instance.

    Parameters
    ----------
    msg_class : type or message
        E.g. ``sensor_msgs.msg.PointCloud2``.

    Returns
    -------
    str
        E.g. ``'sensor_msgs/msg/PointCloud2'``.

    """
    cls = msg_class if isinstance(msg_class, type) else type(msg_class)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'


def message_class(msgtype: str) -> type:
    """
    Return the rclpy message class of a ROS type name.

    Parameters
    ----------
    msgtype : str
        ``package/msg/Name``.

    Returns
    -------
    type

    Raises
    ------
    ValueError
        If the name is malformed or the message package is not installed.

    """
    parts = str(msgtype).split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ValueError(f'message type must look like package/msg/Name, got {msgtype!r}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError):
        raise ValueError(f'message type {msgtype!r} is not installed') from None


def serialize_record(topic: str, msg: Any, timestamp_ns: int) -> BagRecord:
    """
    Serialize a message with rclpy into a :class:`BagRecord`.

    Parameters
    ----------
    topic : str
        Topic name.
    msg : message
        Any rclpy message.
    timestamp_ns : int
        Bag time stamp, nanoseconds.

    Returns
    -------
    BagRecord

    """
    return BagRecord(topic=str(topic), msgtype=message_type_name(msg),
                     timestamp_ns=int(timestamp_ns), data=serialize_message(msg))


def deserialize_record(record: BagRecord) -> Any:
    """Return the rclpy message of a :class:`BagRecord`."""
    return deserialize_message(record.data, message_class(record.msgtype))


def _duration_to_qos_time(duration: Duration) -> QosTime:
    nanoseconds = int(duration.nanoseconds)
    return QosTime(sec=nanoseconds // _NS_PER_S, nsec=nanoseconds % _NS_PER_S)


def _to_bag_qos(profile: QoSProfile) -> Qos:
    """Convert an rclpy QoSProfile into the rosbags ``Qos`` stored in metadata."""
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_duration_to_qos_time(profile.deadline),
        lifespan=_duration_to_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_duration_to_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _storage_plugin(storage: str) -> StoragePlugin:
    try:
        return STORAGES[storage]
    except KeyError:
        raise ValueError(f'storage must be one of {sorted(STORAGES)}, got {storage!r}') from None


class BagWriter:
    """
    Write serialized messages into a new rosbag2 bag, topic by topic.

    Use it as a context manager (or call :meth:`close`); the bag's
    metadata.yaml is written on close. A topic is registered on its first
    message, or by :meth:`add_topic`.

    Parameters
    ----------
    path : str or pathlib.Path
        The bag directory to create; it must not exist.
    storage : {'mcap', 'sqlite3'}, optional
        Storage plugin.

    Raises
    ------
    FileExistsError
        If `path` exists.
    ValueError
        On an unknown storage.

    """

    def __init__(self, path: BagPath, *, storage: str = 'mcap') -> None:
        self.path = pathlib.Path(path)
        plugin = _storage_plugin(storage)
        if self.path.exists():
            raise FileExistsError(f'{self.path} exists; a bag is written into a new directory')
        self._writer: Optional[Writer] = Writer(self.path, version=BAG_VERSION,
                                                storage_plugin=plugin)
        self._writer.open()
        self._connections: Dict[str, Any] = {}
        self.counts: Dict[str, int] = {}

    def _open_writer(self) -> Writer:
        if self._writer is None:
            raise ValueError(f'the bag {self.path} is closed')
        return self._writer

    def add_topic(self, topic: str, msgtype: str,
                  qos_profiles: Sequence[QoSProfile] = ()) -> None:
        """
        Register a topic (once); return nothing.

        Parameters
        ----------
        topic : str
            Topic name.
        msgtype : str
            ROS type name, e.g. ``sensor_msgs/msg/CameraInfo``.
        qos_profiles : sequence of rclpy.qos.QoSProfile, optional
            The publishers' offered QoS, stored in the metadata for
            ``ros2 bag play``.

        Raises
        ------
        ValueError
            If the topic was registered with another type, or the type is
            not in the Jazzy type store.

        """
        known = self._connections.get(topic)
        if known is not None:
            if known.msgtype != msgtype:
                raise ValueError(f'topic {topic} has type {known.msgtype}, not {msgtype}')
            return
        try:
            connection = self._open_writer().add_connection(
                topic, msgtype, typestore=_typestore(), serialization_format='cdr',
                offered_qos_profiles=[_to_bag_qos(profile) for profile in qos_profiles])
        except (KeyError, WriterError) as exc:
            raise ValueError(f'cannot add topic {topic} of type {msgtype}: {exc}') from None
        self._connections[topic] = connection
        self.counts[topic] = 0

    def write(self, record: BagRecord) -> None:
        """Write one :class:`BagRecord`, registering its topic if new."""
        self.add_topic(record.topic, record.msgtype)
        self._open_writer().write(self._connections[record.topic], int(record.timestamp_ns),
                                  record.data)
        self.counts[record.topic] += 1

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()

    def __enter__(self) -> 'BagWriter':
        """Return the writer."""
        return self

    def __exit__(self, *exc_info: object) -> None:
        """Close the bag."""
        self.close()


def write_bag(path: BagPath, records: Iterable[BagRecord], *, storage: str = 'mcap',
              qos_profiles: Optional[Mapping[str, Sequence[QoSProfile]]] = None
              ) -> pathlib.Path:
    """
    Write records into a new rosbag2 bag.

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory to create; must not exist.
    records : iterable of BagRecord
        Messages in any order (readers return them by time stamp).
    storage : {'mcap', 'sqlite3'}, optional
        Storage plugin.
    qos_profiles : dict, optional
        Topic -> sequence of rclpy QoSProfile offered by its publishers.

    Returns
    -------
    pathlib.Path
        The bag directory.

    Raises
    ------
    FileExistsError
        If `path` exists.
    ValueError
        On an unknown storage or message type, or a topic with two types.

    """
    records = list(records)
    types: Dict[str, str] = {}
    for record in records:
        types.setdefault(record.topic, record.msgtype)
    with BagWriter(path, storage=storage) as writer:
        for topic, profiles in (qos_profiles or {}).items():
            if topic in types:
                writer.add_topic(topic, types[topic], profiles)
        for record in records:
            writer.write(record)
    return writer.path


def _open_reader(path: BagPath) -> Reader:
    path = pathlib.Path(path)
    if not (path / 'metadata.yaml').is_file():
        raise FileNotFoundError(f'{path} is not a rosbag2 bag (no metadata.yaml)')
    reader = Reader(path)
    try:
        reader.open()
    except ReaderError as exc:
        raise ValueError(f'cannot read bag {path}: {exc}') from None
    return reader


def read_bag(path: BagPath, topics: Optional[Iterable[str]] = None) -> List[BagRecord]:
    """
    Read a rosbag2 bag's messages.

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory.
    topics : iterable of str, optional
        Only these topics (default: all).

    Returns
    -------
    list of BagRecord
        In time-stamp order, the bytes as stored.

    Raises
    ------
    FileNotFoundError
        If `path` is not a bag directory.
    ValueError
        If the bag cannot be read.

    """
    reader = _open_reader(path)
    try:
        wanted = None if topics is None else set(topics)
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return []
        return [BagRecord(topic=connection.topic, msgtype=connection.msgtype,
                          timestamp_ns=int(timestamp), data=bytes(data))
                for connection, timestamp, data in reader.messages(connections=connections)]
    finally:
        reader.close()


def bag_topics(path: BagPath) -> Dict[str, Tuple[str, int]]:
    """
    Return a bag's topics with their type and message count.

    Parameters
    ----------
    path : str or pathlib.Path
        Bag directory.

    Returns
    -------
    dict
        Topic -> (msgtype, count).

    Raises
    ------
    FileNotFoundError, ValueError
        As :func:`read_bag`.

    """
    reader = _open_reader(path)
    try:
        return {topic: (str(info.msgtype), int(info.msgcount))
                for topic, info in reader.topics.items()}
    finally:
        reader.close()
