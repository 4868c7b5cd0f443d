"""Write a rosbag2 bag (version 9, mcap or sqlite3) that survives its writer being killed.

BagWriter wraps rosbags' Writer (the same files `ros2 bag record` writes: metadata.yaml with
`rosbag2_bagfile_information` version 9, the type description hash and the offered QoS profiles
of every topic) and adds what rosbag2 stores and rosbags 0.11 leaves out, plus durability:

- mcap: the channel's metadata carries `topic_type_hash` next to `offered_qos_profiles`, as
  rosbag2_storage_mcap writes it (rosbag2_storage_mcap/src/mcap_storage.cpp reads both keys).
- `flush()` makes everything written so far survive a SIGKILL: for mcap it closes the pending
  chunk (a Chunk record and its Message Index records) and flushes the file; for sqlite3 it
  commits the transaction (the database runs in WAL mode, so a commit is one append to the
  `-wal` file). The caller flushes every flush interval, so a killed recorder loses at most the
  messages of the last interval; vmpc_ros.bags.reader recovers the rest.
- `close()` writes the mcap summary and footer (or the sqlite3 metadata row) and metadata.yaml.

Pure: no rclpy. QoS profiles come in as plain fields (QosFields) from the rclpy tool.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

from vmpc_ros.bags.reader import BagError
from vmpc_ros.bags.topics import absolute
from vmpc_ros.conventions import stamp_parts

INFINITE_NS = 9223372036854775807  # RMW_DURATION_INFINITE (rmw/time.h), as rclpy reports it


@dataclass(frozen=True)
class QosFields:
    """One offered QoS profile, policy names as rmw's *_to_str give them (rosbag2 v9 YAML)."""
    history: str = "keep_last"        # keep_last | keep_all | system_default | unknown
    depth: int = 10
    reliability: str = "reliable"     # reliable | best_effort | system_default | unknown
    durability: str = "volatile"      # volatile | transient_local | system_default | unknown
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = "automatic"     # automatic | manual_by_topic | system_default | unknown
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False

    def to_rosbags(self):
        from rosbags.interfaces import (
            Qos,
            QosDurability,
            QosHistory,
            QosLiveliness,
            QosReliability,
            QosTime,
        )

        def enum(cls, name: str):
            return cls.__members__.get(name.upper(), cls.UNKNOWN)

        def t(ns: int) -> QosTime:
            return QosTime(*stamp_parts(ns))

        return Qos(enum(QosHistory, self.history), int(self.depth),
                   enum(QosReliability, self.reliability), enum(QosDurability, self.durability),
                   t(self.deadline_ns), t(self.lifespan_ns), enum(QosLiveliness, self.liveliness),
                   t(self.liveliness_lease_duration_ns), bool(self.avoid_ros_namespace_conventions))


def _mcap_writer_class():
    from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string

    class McapWriterWithTypeHash(McapWriter):
        """rosbags' mcap writer, whose channels also carry rosbag2's `topic_type_hash`."""

        def add_connection(self, connection, offered_qos_profiles: str) -> None:
            metadata = BytesIO()
            write_string(metadata, "offered_qos_profiles")
            write_string(metadata, offered_qos_profiles)
            write_string(metadata, "topic_type_hash")
            write_string(metadata, connection.digest)
            self.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                         connection.ext.serialization_format,
                                         metadata.getvalue()))
            self.channel_stats[connection.id] = 0
            write_channel(self.chunk.bio, self.channels[-1], self.schemas)

        def flush(self) -> None:
            if self.chunk.msgs:
                self.close_chunk()
            self.bio.flush()

    return McapWriterWithTypeHash


class BagWriter:
    """A new bag directory at `path` (must not exist); add_topic, write, flush, close."""

    def __init__(self, path: str | os.PathLike, storage: str = "mcap"):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.errors import WriterError
        from rosbags.typesys import Stores, get_typestore
        if storage not in ("mcap", "sqlite3"):
            raise BagError(f"unknown storage {storage!r} (mcap or sqlite3)")
        self.path = Path(path)
        self.storage = storage
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        except WriterError as exc:
            raise BagError(str(exc)) from None
        if storage == "mcap":
            self._writer.STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS,
                                            StoragePlugin.MCAP: _mcap_writer_class()}
        self._writer.set_custom_data("recorder", "vmpc-record")
        self._store = get_typestore(Stores.ROS2_JAZZY)
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f"cannot create the bag {self.path}: {exc}") from None
        if storage == "sqlite3":
            conn = self._writer.storage.conn
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, type_hash: str = "",
                  qos: list[QosFields] | tuple[QosFields, ...] = ()) -> None:
        """Register a topic (absolute name) once, before its first message. The message
        definition comes from ROS 2 Jazzy's types (empty for a type outside them); the hash is
        the publisher's (RIHS01_...), else computed from the definition."""
        topic = absolute(topic)
        if topic in self._connections:
            return
        msgdef, rihs01 = "", type_hash
        if msgtype in self._store.fielddefs:
            msgdef, _ = self._store.generate_msgdef(msgtype, ros_version=2)
            rihs01 = rihs01 or self._store.hash_rihs01(msgtype)
        if not rihs01:
            raise BagError(f"{topic}: type {msgtype!r} has no type hash and is not a ROS 2 "
                           "Jazzy type")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, msgdef=msgdef, rihs01=rihs01,
            offered_qos_profiles=[q.to_rosbags() for q in qos])
        self.counts[topic] = 0

    def write(self, topic: str, log_time: int, data: bytes) -> None:
        self._writer.write(self._connections[absolute(topic)], int(log_time), data)
        self.counts[absolute(topic)] += 1

    def flush(self) -> None:
        """Make everything written so far survive a kill of this process."""
        storage = self._writer.storage
        if self.storage == "mcap":
            storage.flush()
        else:
            storage.conn.commit()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.storage == "sqlite3":
                # leave the file as rosbag2 does: no -wal / -shm files next to it
                conn = self._writer.storage.conn
                conn.commit()
                conn.execute("PRAGMA journal_mode=DELETE")
            self._writer.close()
            # rosbags names itself as the distribution; rosbag2 writes the ROS one
            meta = self.path / "metadata.yaml"
            if meta.is_file():
                text = meta.read_text()
                distro = os.environ.get("ROS_DISTRO", "jazzy")
                meta.write_text(text.replace("ros_distro: rosbags", f"ros_distro: {distro}"))

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
