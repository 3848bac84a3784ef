"""Pure rosbag2 writing core of the recorder (no rclpy).

:class:`BagRecorder` writes serialized (CDR) messages into a rosbag2 bag, format version 9, with
the ``mcap`` storage (default, as ``ros2 bag record`` in Jazzy) or ``sqlite3``, through
``rosbags.rosbag2.Writer``.  Every topic is added with its message definition and its RIHS01 type
hash taken from the ROS 2 Jazzy type store (the same hash rclpy reports for the topic on the ROS
graph, checked in ``test/test_recorder.py``), so ``ros2 bag info`` and ``ros2 bag play`` accept the
bag.

Crash safety.  ``rosbags`` keeps the current mcap chunk in memory and writes the index, the
summary and ``metadata.yaml`` only in :meth:`BagRecorder.close`.  So that a recording killed with
SIGKILL (or a power cut) loses at most ``flush_period_s`` of data, :meth:`BagRecorder.flush` ends
the pending chunk and flushes it to the file (mcap), or commits the pending transaction
(sqlite3); the node calls it periodically.  Such a bag has no ``metadata.yaml`` and (mcap) no
footer or index: :func:`knee_bringup.bagutil.check_bag` reports it as incomplete and
:func:`knee_bringup.bagutil.recover_bag` rebuilds a complete bag from what was flushed.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

#: rosbag2 metadata version written (the version ``ros2 bag`` of Jazzy writes).
BAG_VERSION: Literal[9] = 9
#: storage identifiers accepted by :class:`BagRecorder` (``ros2 bag record -s``).
STORAGE_IDS: dict[str, StoragePlugin] = {'mcap': StoragePlugin.MCAP,
                                         'sqlite3': StoragePlugin.SQLITE3}
#: default storage, as in ROS 2 Jazzy.
DEFAULT_STORAGE_ID = 'mcap'

_ZERO = QosTime(0, 0)
#: QoS offered by the contract's publishers (RELIABLE, KEEP_LAST 10, VOLATILE), stored per topic
#: so that ``ros2 bag play`` re-publishes with the same profile.
CONTRACT_QOS = Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
                   _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)


#: how a message's bag time stamp is chosen (``timestamps`` of :class:`BagRecorder`):
#: ``header`` -- the message's own time (its ``header.stamp``, a Clock's ``clock``), else the
#: later of the arrival time and the latest time written (so the bag stays in order);
#: ``receive`` -- the arrival time on the node clock (as ``ros2 bag record``).
TIMESTAMP_MODES: tuple[str, ...] = ('header', 'receive')


class RecorderError(ValueError):
    """The recorder was asked for something it cannot do (bad path, topic or type)."""


def jazzy_typestore() -> Typestore:
    """The ROS 2 Jazzy message type store (definitions and RIHS01 hashes)."""
    return get_typestore(Stores.ROS2_JAZZY)


def has_leading_stamp(msgtype: str, typestore: Typestore) -> bool:
    """Whether ``msgtype``'s first field is a ``std_msgs/Header`` or a ``builtin_interfaces/Time``.

    Its time then sits right after the 4-byte CDR encapsulation header (see :func:`cdr_stamp_ns`).
    """
    fields = typestore.fielddefs[msgtype][1]
    stamps = ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')
    return bool(fields) and fields[0][1][1] in stamps


def cdr_stamp_ns(data: bytes | memoryview) -> int:
    """The leading ``builtin_interfaces/Time`` (sec int32, nanosec uint32) of a CDR message, ns."""
    raw = bytes(data[:12])
    if len(raw) < 12:
        raise RecorderError(f'CDR message of {len(raw)} bytes holds no time stamp')
    order: Literal['little', 'big'] = 'little' if raw[1] & 1 else 'big'  # encapsulation kind: CDR_LE = 1, CDR_BE = 0
    sec = int.from_bytes(raw[4:8], order, signed=True)
    nanosec = int.from_bytes(raw[8:12], order)
    return sec * 1_000_000_000 + nanosec


@dataclass
class BagRecorder:
    """Write serialized messages of known topics to a new rosbag2 bag at ``path``.

    ``topics`` maps topic name -> ROS 2 type name (``'sensor_msgs/msg/JointState'``).  Use as a
    context manager or call :meth:`open` / :meth:`close`.  ``path`` must not exist (bags are never
    overwritten).
    """

    path: Path
    topics: Mapping[str, str]
    storage_id: str = DEFAULT_STORAGE_ID
    typestore: Typestore = field(default_factory=jazzy_typestore)
    fsync: bool = True
    timestamps: str = 'header'
    #: written to ``metadata.yaml`` ``custom_data`` (e.g. the run's ROS domain and discovery range)
    custom_data: Mapping[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict, init=False)
    last_ns: int = field(default=0, init=False)
    _stamped: dict[str, bool] = field(default_factory=dict, init=False, repr=False)
    _writer: Writer | None = field(default=None, init=False, repr=False)
    _connections: dict[str, Connection] = field(default_factory=dict, init=False, repr=False)
    _dirty: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.storage_id not in STORAGE_IDS:
            raise RecorderError(
                f"storage_id {self.storage_id!r}: expected one of {', '.join(STORAGE_IDS)}")
        if self.timestamps not in TIMESTAMP_MODES:
            raise RecorderError(
                f"timestamps {self.timestamps!r}: expected one of {', '.join(TIMESTAMP_MODES)}")
        for topic, msgtype in self.topics.items():
            if not topic.startswith('/'):
                raise RecorderError(f'topic {topic!r}: expected an absolute name (/...)')
            if msgtype not in self.typestore.types:
                raise RecorderError(f'topic {topic}: unknown message type {msgtype!r}')
            self._stamped[topic] = has_leading_stamp(msgtype, self.typestore)

    # -- life cycle ---------------------------------------------------------------------------
    def open(self) -> BagRecorder:
        """Create the bag directory and register every topic (definition + type hash)."""
        if self.path.exists():
            raise FileExistsError(f'{self.path}: bag exists already, not overwriting')
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f'{self.path.parent}: directory for the bag does not exist')
        writer = Writer(self.path, version=BAG_VERSION,
                        storage_plugin=STORAGE_IDS[self.storage_id])
        try:
            writer.open()
        except WriterError as exc:
            raise OSError(f'{self.path}: {exc}') from None
        self._writer = writer
        for key, value in self.custom_data.items():
            writer.set_custom_data(str(key), str(value))
        for topic, msgtype in self.topics.items():
            self._connections[topic] = writer.add_connection(
                topic, msgtype, typestore=self.typestore, offered_qos_profiles=[CONTRACT_QOS])
            self.counts[topic] = 0
        return self

    @property
    def is_open(self) -> bool:
        """Whether the bag is open for writing."""
        return self._writer is not None

    def stamp(self, topic: str, data: bytes | memoryview, receive_ns: int) -> int:
        """The bag time of a message of ``topic`` arrived at ``receive_ns`` (see ``timestamps``)."""
        if self.timestamps == 'header' and self._stamped.get(topic):
            own = cdr_stamp_ns(data)
            if own > 0:
                return own
        if self.timestamps == 'receive':
            return receive_ns
        return max(receive_ns, self.last_ns)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized CDR message of ``topic`` received at ``timestamp_ns``."""
        if self._writer is None:
            raise RecorderError(f'{self.path}: bag is not open')
        try:
            conn = self._connections[topic]
        except KeyError:
            raise RecorderError(f'topic {topic}: not recorded in {self.path}') from None
        self._writer.write(conn, int(timestamp_ns), data)
        self.last_ns = max(self.last_ns, int(timestamp_ns))
        self.counts[topic] += 1
        self._dirty = True

    def flush(self) -> None:
        """Make everything written so far durable (see the module docstring).

        Reaches into the rosbags storage writer: ``McapWriter.close_chunk`` and its file object,
        ``Sqlite3Writer.conn.commit``; ``rosbags`` has no public flush.
        """
        writer = self._writer
        if writer is None or not self._dirty or writer.storage is None:
            return
        storage = writer.storage
        if self.storage_id == 'mcap':
            # a chunk is closed only once it holds messages (the first one also carries the
            # schemas and channels): no chunk with an empty time range is written.
            if storage.chunk.msgs:  # type: ignore[attr-defined]
                storage.close_chunk()  # type: ignore[attr-defined]
            bio = storage.bio  # type: ignore[attr-defined]
            bio.flush()
            if self.fsync:
                os.fsync(bio.fileno())
        else:
            storage.conn.commit()  # type: ignore[attr-defined]
        self._dirty = False

    def close(self) -> None:
        """Write the index, the summary and ``metadata.yaml``: the bag is complete."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()

    def abort(self) -> None:
        """Close without index and metadata (what a crash leaves, minus the last flush)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self.counts.values())

    def __enter__(self) -> BagRecorder:
        return self.open()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        # close (index + metadata) even after an error: what was written stays readable.
        try:
            self.close()
        except Exception:
            self.abort()
            if exc_type is None:
                raise
