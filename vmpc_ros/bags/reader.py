"""Read rosbag2 bags (version <= 9, storage mcap or sqlite3), including bags cut short.

A bag is a directory with `metadata.yaml` and its storage files, as `ros2 bag record` writes
it (rosbag2_storage/yaml.hpp: `rosbag2_bagfile_information` with `version`,
`storage_identifier`, `relative_file_paths`, `topics_with_message_count`, ...); a single `.mcap`
or `.db3` file is read too. A cleanly closed bag is read with rosbags' reader.

Recovery. rosbag2 (and vmpc-record) write `metadata.yaml` only when the bag is closed, and an
mcap file gets its summary and footer only then. A recorder that was killed leaves a directory
without `metadata.yaml` and an mcap file that ends after its last written record (vmpc-record
writes a complete chunk every flush interval), or an sqlite3 file whose last transactions may
be uncommitted. Such a bag is read from its storage file alone:

- mcap: the records are scanned from the start (MCAP specification, foxglove/mcap
  docs/specification: magic, Header, then Schema 0x03, Channel 0x04, Message 0x05 and Chunk
  0x06 records, each `opcode u8, length u64, content`); schemas and channels (topic, type,
  `offered_qos_profiles` and `topic_type_hash` in the channel's metadata, as
  rosbag2_storage_mcap writes them) give the topic list; the scan stops at the first record
  that does not fit in the file (or a chunk whose CRC fails), and every message before it is
  read.
- sqlite3: the file (with its `-journal` / `-wal` file) is copied to a temporary directory and
  opened there, so that SQLite itself rolls back an uncommitted transaction and applies a
  write-ahead log; the `topics` table gives the topic list, `messages` every committed message.

`recovered` is then True and `lost` says in one line what could not be read.

A cleanly closed bag's `metadata.yaml` is checked against its storage (the topics, types and
message counts in the mcap channels and statistics, or the sqlite3 `topics` and `messages`
tables): a metadata file that names other topics, types or counts than the storage holds is a
BagError naming the first difference (a player trusting it would publish nothing).
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import struct
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import yaml

from vmpc_ros.bags.topics import absolute, absolute_all
from vmpc_ros.errors import VmpcError

_MCAP_MAGIC = b"\x89MCAP0\r\n"
STORAGES = ("mcap", "sqlite3")
_SUFFIX = {".mcap": "mcap", ".db3": "sqlite3"}


class BagError(VmpcError):
    """One-line message naming the problem (path, topic, type...)."""


class MetadataMismatch(BagError):
    """metadata.yaml disagrees with the storage (not a damaged storage file: no recovery)."""


@dataclass(frozen=True)
class TopicInfo:
    name: str                   # "/odom" (as stored in the bag, absolute)
    msgtype: str                # "nav_msgs/msg/Odometry"
    count: int                  # messages readable
    offered_qos_profiles: str   # YAML list of QoS profiles (rosbag2 v9 form); "" if unknown
    type_description_hash: str  # "RIHS01_..." or "" if unknown


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    log_time: int               # ns, the recorder's receive time (rosbag2 "timestamp")
    data: bytes                 # CDR-serialized, exactly as stored


def qos_profiles_yaml(profiles) -> str:
    """rosbags Qos objects as the YAML list rosbag2 v9 writes (rosbag2_storage/qos.cpp:
    history/reliability/durability/liveliness as lower-case names, durations as sec/nsec)."""
    from rosbags.rosbag2.metadata import dump_qos_v9
    if not profiles:
        return ""
    return yaml.safe_dump(dump_qos_v9(list(profiles)), default_flow_style=False,
                          sort_keys=False).strip()


def _normalized_qos(text: str) -> str:
    """Any stored QoS text (v8 integers or v9 names) in the v9 form; "" if unparsable."""
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.metadata import parse_qos
    if not text or not text.strip():
        return ""
    try:
        return qos_profiles_yaml(parse_qos(text))
    except (ReaderError, KeyError, TypeError, ValueError, AttributeError):
        return ""


class _Storage:
    """What BagReader reads a bag through: one backend per case (_CleanBag, _McapScanBag,
    _SqliteCopyBag). Each fills the fields below when it opens and yields the messages."""

    recovered = False

    def __init__(self) -> None:
        self.topics: dict[str, TopicInfo] = {}
        self.msgdefs: dict[str, str] = {}     # type -> ros2msg definition stored in the bag
        self.start_time = 0
        self.end_time = 0
        self.lost = ""

    def messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        """The messages of the topics `wanted` (all if None) in log-time order."""
        raise NotImplementedError

    def close(self) -> None:
        pass


class _CleanBag(_Storage):
    """A cleanly closed bag (metadata.yaml and intact storage files), read by rosbags' Reader."""

    def __init__(self, path: Path):
        super().__init__()
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError
        self.path = path
        try:
            reader = Reader(path)
            reader.open()
        except (ReaderError, OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise BagError(f"{path}: unreadable storage: {_one_line(exc)}") from None
        self._reader = reader
        self._connections = list(reader.connections)
        counts: dict[str, int] = {}
        first: dict[str, object] = {}
        for c in self._connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
            first.setdefault(c.topic, c)
            if c.msgdef.data and c.msgtype not in self.msgdefs:
                self.msgdefs[c.msgtype] = c.msgdef.data
        for topic, c in first.items():
            self.topics[topic] = TopicInfo(topic, c.msgtype, counts[topic],
                                           qos_profiles_yaml(c.ext.offered_qos_profiles),
                                           c.digest or "")
        if reader.message_count:
            self.start_time, self.end_time = reader.start_time, reader.end_time - 1

    def messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        conns = [c for c in self._connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        try:
            for c, t, d in self._reader.messages(connections=conns):
                yield BagMessage(c.topic, c.msgtype, t, bytes(d))
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds here
            raise BagError(f"{self.path}: unreadable message: {_one_line(exc)}") from None

    def close(self) -> None:
        try:
            self._reader.close()
        except Exception:  # noqa: BLE001 - closing a half-open reader
            pass


class _McapScanBag(_Storage):
    """An mcap file read by scanning its records (module docstring: recovery), every message
    before the first record that does not fit held in memory."""

    recovered = True

    def __init__(self, file: Path, why: str):
        super().__init__()
        data = file.read_bytes()
        if len(data) < 8 or data[:8] != _MCAP_MAGIC:
            raise BagError(f"{file}: not an mcap file (bad magic)")
        scan = _McapScan(file, data).run()
        if not scan.channels:
            raise BagError(f"{file}: no topics readable "
                           f"({why}; {scan.stop_reason or 'no channel records'})")
        scan.messages.sort()
        counts: dict[int, int] = {}
        for _t, _o, cid, _d in scan.messages:
            counts[cid] = counts.get(cid, 0) + 1
        for cid, (topic, msgtype, meta) in scan.channels.items():
            if topic in self.topics:  # a second channel of the topic adds its messages
                old = self.topics[topic]
                self.topics[topic] = TopicInfo(topic, old.msgtype, old.count + counts.get(cid, 0),
                                               old.offered_qos_profiles, old.type_description_hash)
                continue
            self.topics[topic] = TopicInfo(topic, msgtype, counts.get(cid, 0),
                                           _normalized_qos(meta.get("offered_qos_profiles", "")),
                                           meta.get("topic_type_hash", ""))
        for name, enc, text in scan.schemas.values():
            if enc == "ros2msg" and text:
                self.msgdefs.setdefault(name, text)
        self._messages = [(t, scan.channels[c][0], scan.channels[c][1], d)
                          for t, _o, c, d in scan.messages if c in scan.channels]
        if scan.messages:
            self.start_time, self.end_time = scan.messages[0][0], scan.messages[-1][0]
        self.lost = f"{why}: {scan.tail()}; read {len(scan.messages)} messages before it"

    def messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        for t, topic, msgtype, d in self._messages:
            if wanted is None or topic in wanted:
                yield BagMessage(topic, msgtype, t, d)


class _SqliteCopyBag(_Storage):
    """An sqlite3 file read from a copy (module docstring: recovery): SQLite rolls back an
    unfinished transaction and applies a write-ahead log there; the committed messages are
    read from the copy's `messages` table."""

    recovered = True

    def __init__(self, file: Path, why: str):
        super().__init__()
        self._tmpdir = tempfile.TemporaryDirectory(prefix="vmpc_bag_")
        self._conn: sqlite3.Connection | None = None
        try:
            self._open(file, why)
        except BaseException:
            self.close()
            raise

    def _open(self, file: Path, why: str) -> None:
        copy = Path(self._tmpdir.name) / file.name
        shutil.copyfile(file, copy)
        side = [s for s in ("-journal", "-wal") if Path(str(file) + s).exists()]
        for s in side:
            shutil.copyfile(str(file) + s, str(copy) + s)
        try:
            conn = self._conn = sqlite3.connect(str(copy))
            rows = conn.execute("SELECT * FROM topics ORDER BY id").fetchall()
            cols = [d[0] for d in conn.execute("SELECT * FROM topics LIMIT 0").description]
            counts = dict(conn.execute(
                "SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
            t0, t1 = conn.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
            if "message_definitions" in {r[0] for r in conn.execute(
                    "SELECT name FROM sqlite_master WHERE type='table'")}:
                for name, enc, text in conn.execute(
                        "SELECT topic_type, encoding, encoded_message_definition "
                        "FROM message_definitions"):
                    if enc == "ros2msg" and text:
                        self.msgdefs.setdefault(name, text)
        except sqlite3.Error as exc:
            raise BagError(
                f"{file}: unreadable sqlite3 storage ({why}): {_one_line(exc)}") from None
        self._topic_ids: dict[int, tuple[str, str]] = {}
        for row in rows:
            r = dict(zip(cols, row))
            topic, msgtype = r["name"], r["type"]
            self._topic_ids[r["id"]] = (topic, msgtype)
            n = counts.get(r["id"], 0)
            if topic in self.topics:  # a second row of the topic adds its messages
                old = self.topics[topic]
                self.topics[topic] = TopicInfo(topic, old.msgtype, old.count + n,
                                               old.offered_qos_profiles, old.type_description_hash)
            else:
                self.topics[topic] = TopicInfo(
                    topic, msgtype, n, _normalized_qos(r.get("offered_qos_profiles") or ""),
                    r.get("type_description_hash") or "")
        total = sum(counts.values())
        if t0 is not None:
            self.start_time, self.end_time = int(t0), int(t1)
        journal = (f"; an unfinished transaction in {file.name}{side[0]} was rolled back"
                   if "-journal" in side else "")
        self.lost = (f"{why}: read the {total} committed messages of {file.name}; messages after "
                     f"the last commit are lost{journal}")

    def messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        ids = [i for i, (topic, _) in self._topic_ids.items()
               if wanted is None or topic in wanted]
        if not ids:
            return
        marks = ",".join("?" * len(ids))
        cur = self._conn.execute(
            f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) "
            "ORDER BY timestamp, id", ids)
        for tid, t, d in cur:
            topic, msgtype = self._topic_ids[tid]
            yield BagMessage(topic, msgtype, int(t), bytes(d))

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None


class BagReader:
    """A rosbag2 bag opened for reading; a context manager (closes on exit). The bag is read
    through the backend its case needs (a clean bag, an mcap scan, an sqlite3 copy), chosen
    when it opens; `topics`, `start_time`, `end_time`, `recovered` and `lost` are that
    backend's."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.storage = ""
        self._backend: _Storage | None = None
        self._typestore = None
        self._closed = False
        if not self.path.exists():
            raise BagError(f"bag not found: {self.path}")
        try:
            self._backend = self._open()
        except BaseException:
            self.close()
            raise

    topics = property(lambda self: self._backend.topics,
                      doc="topic name -> TopicInfo of every topic readable")
    start_time = property(lambda self: self._backend.start_time,
                          doc="log time of the first message [ns] (0 without messages)")
    end_time = property(lambda self: self._backend.end_time,
                        doc="log time of the last message [ns] (0 without messages)")
    recovered = property(lambda self: self._backend.recovered,
                         doc="read from the storage file alone (module docstring)")
    lost = property(lambda self: self._backend.lost,
                    doc="what could not be read, in one line ('' for a clean bag)")

    # -- opening ---------------------------------------------------------------------------

    def _open(self) -> _Storage:
        if self.path.is_file():
            storage = _SUFFIX.get(self.path.suffix)
            if storage is None:
                raise BagError(f"not a rosbag2 bag: {self.path} (expected a bag directory, "
                               "an .mcap or a .db3 file)")
            self.storage = storage
            return self._recover(self.path, has_metadata=False)
        meta_path = self.path / "metadata.yaml"
        if meta_path.is_file():
            info = _read_metadata(meta_path)
            self.storage = info["storage_identifier"]
            files = [self.path / Path(str(f)).name for f in info["relative_file_paths"]]
            missing = [str(f) for f in files if not f.exists()]
            if missing:
                raise BagError(f"{meta_path}: storage file missing: {missing[0]}")
            try:
                clean = _CleanBag(self.path)
            except BagError as exc:
                # metadata.yaml is there but a storage file is damaged: read what is intact
                if len(files) != 1:
                    raise
                return self._recover(files[0], has_metadata=True, reason=str(exc))
            try:
                _check_storage(meta_path, files, self.storage, clean.topics)
            except BagError as exc:
                clean.close()
                if isinstance(exc, MetadataMismatch) or len(files) != 1:
                    raise
                return self._recover(files[0], has_metadata=True, reason=str(exc))
            return clean
        candidates = sorted(p for p in self.path.iterdir() if p.suffix in _SUFFIX)
        if not candidates:
            raise BagError(f"not a rosbag2 bag: {self.path} has no metadata.yaml and no "
                           ".mcap or .db3 file")
        if len(candidates) > 1:
            raise BagError(f"{self.path}: no metadata.yaml and {len(candidates)} storage files; "
                           "cannot tell their order")
        self.storage = _SUFFIX[candidates[0].suffix]
        return self._recover(candidates[0], has_metadata=False)

    def _recover(self, file: Path, has_metadata: bool, reason: str = "") -> _Storage:
        why = (f"storage damaged ({reason})" if has_metadata
               else "no metadata.yaml (the recorder did not close the bag)")
        if self.storage == "mcap":
            return _McapScanBag(file, why)
        return _SqliteCopyBag(file, why)

    # -- the contract ---------------------------------------------------------------------------

    def require(self, topics: Iterable[str]) -> None:
        missing = [t for t in absolute_all(topics) if t not in self.topics]
        if missing:
            raise BagError(f"{self.path}: topic{'s' if len(missing) > 1 else ''} not in the bag: "
                           f"{', '.join(missing)} "
                           f"(it has {', '.join(sorted(self.topics)) or 'none'})")

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """The messages of `topics` (all if None) in log-time order."""
        if self._closed:
            raise BagError(f"{self.path}: bag is closed")
        wanted = None if topics is None else set(absolute_all(topics))
        yield from self._backend.messages(wanted)

    def deserialize(self, message: BagMessage):
        """The message as a rosbags object (typestore ROS2_JAZZY; a type that store lacks is
        taken from the definition stored in the bag)."""
        store = self._store()
        if message.msgtype not in store.fielddefs:
            text = self._backend.msgdefs.get(message.msgtype, "")
            if not text:
                raise BagError(f"unknown message type {message.msgtype!r} on {message.topic} "
                               "(not in ROS 2 Jazzy's types and no definition in the bag)")
            from rosbags.typesys import get_types_from_msg
            try:
                store.register(get_types_from_msg(text, message.msgtype))
            except Exception as exc:  # noqa: BLE001 - a bad definition text
                raise BagError(f"message type {message.msgtype!r}: bad definition in the bag: "
                               f"{_one_line(exc)}") from None
        try:
            return store.deserialize_cdr(message.data, message.msgtype)
        except Exception as exc:  # noqa: BLE001 - corrupt bytes raise various errors
            raise BagError(f"cannot deserialize a {message.msgtype} on {message.topic} at "
                           f"{message.log_time} ns: {_one_line(exc)}") from None

    def _store(self):
        if self._typestore is None:
            from rosbags.typesys import Stores, get_typestore
            self._typestore = get_typestore(Stores.ROS2_JAZZY)
        return self._typestore

    def close(self) -> None:
        self._closed = True
        if self._backend is not None:
            self._backend.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_metadata(meta_path: Path) -> dict:
    """The `rosbag2_bagfile_information` of a metadata.yaml, its keys checked (BagError)."""
    try:
        doc = yaml.safe_load(meta_path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta_path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise BagError(f"{meta_path}: corrupt metadata: not valid YAML{at}") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta_path}: corrupt metadata: no rosbag2_bagfile_information")
    for key in ("version", "storage_identifier", "relative_file_paths",
                "topics_with_message_count"):
        if key not in info:
            raise BagError(f"{meta_path}: corrupt metadata: {key} missing")
    version = info["version"]
    if not isinstance(version, int) or not 1 <= version <= 9:
        raise BagError(f"{meta_path}: unsupported rosbag2 version {version!r} (1..9 read)")
    if info["storage_identifier"] not in STORAGES:
        raise BagError(f"{meta_path}: unknown storage id {info['storage_identifier']!r} "
                       f"(known: {', '.join(STORAGES)})")
    if not isinstance(info["relative_file_paths"], list) or not info["relative_file_paths"]:
        raise BagError(f"{meta_path}: corrupt metadata: relative_file_paths is empty")
    return info


def _check_storage(meta_path: Path, files: list[Path], storage: str,
                   topics: dict[str, TopicInfo]) -> None:
    """MetadataMismatch naming the first topic whose name, type or count in metadata.yaml
    (`topics`, as rosbags read them from it) is not what the storage files hold."""
    stored: dict[str, tuple[str, int]] = {}
    for f in files:
        for topic, msgtype, count in _storage_topics(f, storage):
            known = stored.get(topic)
            stored[topic] = (msgtype, count + (known[1] if known else 0))
    meta = {t: (i.msgtype, i.count) for t, i in topics.items()}
    if stored == meta:
        return
    for topic in sorted(set(meta) | set(stored)):
        if topic not in stored:
            problem = f"names {topic} ({meta[topic][0]}), which the storage does not hold"
        elif topic not in meta:
            problem = f"leaves out {topic} ({stored[topic][0]}), which the storage holds"
        elif meta[topic][0] != stored[topic][0]:
            problem = f"says {topic} is {meta[topic][0]}, the storage holds {stored[topic][0]}"
        elif meta[topic][1] != stored[topic][1]:
            problem = (f"says {topic} has {meta[topic][1]} messages, the storage holds "
                       f"{stored[topic][1]}")
        else:
            continue
        raise MetadataMismatch(f"{meta_path}: metadata does not match the storage: it "
                               f"{problem} (stored: {_topic_list(stored)})")


class _McapScan:
    """The records of a (possibly truncated or damaged) mcap file, read in file order: schemas,
    channels and messages, at the top level and inside chunks, up to the first record that does
    not fit or chunk that cannot be decompressed (`stop_reason`), or the data end / footer
    (`complete`)."""

    def __init__(self, file: Path, data: bytes):
        self.file, self.data, self.size = file, data, len(data)
        self.schemas: dict[int, tuple[str, str, str]] = {}   # id -> (name, encoding, definition)
        self.channels: dict[int, tuple[str, str, dict[str, str]]] = {}  # id -> (topic, type, meta)
        self.messages: list[tuple[int, int, int, bytes]] = []  # (log_time, order, channel, data)
        self.stop_reason = ""
        self.complete = False
        self.last_chunk_end = 0

    def run(self) -> _McapScan:
        data, size = self.data, self.size
        try:
            if size < 9 or data[8] != 0x01:
                raise BagError(f"{self.file}: not an mcap file (no header record)")
            for op, b, e in self._records(data, 8, size, True):
                if op == 0x06:
                    if not self._chunk(b, e):
                        break
                elif op in (0x0F, 0x02):      # data end / footer: the rest is the summary
                    self.complete = True
                    break
                else:
                    self._handle(data, op, b, e)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            self.stop_reason = self.stop_reason or f"malformed record ({_one_line(exc)})"
        return self

    def tail(self) -> str:
        """Where and why the scan ended."""
        stop, last = self.stop_reason, self.last_chunk_end
        if stop:
            return f"{stop}, after the last complete chunk (ending at byte {last})" if last \
                else stop
        if self.complete:
            return "file complete"
        return (f"no summary or footer; the last complete chunk ends at byte {last} of "
                f"{self.size}" if last else "no summary or footer")

    def _records(self, buf: bytes, pos: int, end: int, top: bool):
        """Yield (opcode, body start, body end); stops (sets stop_reason) at a record that does
        not fit."""
        while pos < end:
            if end - pos < 9:
                if top:
                    self.stop_reason = f"truncated at byte {pos} of {self.size}"
                return
            op = buf[pos]
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            body = pos + 9
            if body + length > end:
                if top:
                    self.stop_reason = (f"truncated at byte {pos} of {self.size} "
                                        f"(a record of {length} bytes does not fit)")
                return
            yield op, body, body + length
            pos = body + length

    def _chunk(self, b: int, e: int) -> bool:
        """The records of the chunk with body [b, e); False (stop_reason set) when it cannot be
        decompressed."""
        from rosbags.rosbag2.errors import ReaderError
        from rosbags.rosbag2.storage_mcap import decompress
        data = self.data
        _t0, _t1, usize, crc = struct.unpack_from("<QQQI", data, b)
        comp, p = _mcap_str(data, b + 28)
        csize, = struct.unpack_from("<Q", data, p)
        try:
            inner = decompress(data[p + 8:p + 8 + csize], comp, usize, crc)
        except (ReaderError, Exception) as exc:  # noqa: BLE001 - any codec error
            self.stop_reason = f"chunk at byte {b - 9} unreadable ({_one_line(exc)})"
            return False
        for iop, ib, ie in self._records(inner, 0, len(inner), False):
            self._handle(inner, iop, ib, ie)
        self.last_chunk_end = e
        return True

    def _handle(self, buf: bytes, op: int, b: int, e: int) -> None:
        """A schema (0x03), channel (0x04) or message (0x05) record; others are skipped."""
        if op == 0x03:
            sid, = struct.unpack_from("<H", buf, b)
            name, p = _mcap_str(buf, b + 2)
            enc, p = _mcap_str(buf, p)
            n, = struct.unpack_from("<I", buf, p)
            self.schemas[sid] = (name, enc,
                                 bytes(buf[p + 4:p + 4 + n]).decode(errors="replace"))
        elif op == 0x04:
            cid, sid = struct.unpack_from("<HH", buf, b)
            topic, p = _mcap_str(buf, b + 4)
            _enc, p = _mcap_str(buf, p)
            n, = struct.unpack_from("<I", buf, p)
            meta, q, stop = {}, p + 4, p + 4 + n
            while q < stop:
                k, q = _mcap_str(buf, q)
                v, q = _mcap_str(buf, q)
                meta[k] = v
            self.channels[cid] = (topic, self.schemas.get(sid, ("", "", ""))[0], meta)
        elif op == 0x05:
            cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", buf, b)
            self.messages.append((log_time, len(self.messages), cid, bytes(buf[b + 22:e])))


def _storage_topics(file: Path, storage: str) -> list[tuple[str, str, int]]:
    """(topic, type, message count) of every topic a storage file holds, read from the file
    itself: an mcap file's channels and statistics (rosbags' McapReader), an sqlite3 file's
    topics and messages tables (opened read-only)."""
    if storage == "mcap":
        from rosbags.rosbag2.errors import ReaderError
        from rosbags.rosbag2.storage_mcap import McapReader
        reader = McapReader(file)
        try:
            reader.open()
            return [(c.topic, c.msgtype, c.msgcount) for c in reader.connections]
        except (ReaderError, OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise BagError(f"{file}: unreadable storage: {_one_line(exc)}") from None
        finally:
            reader.close()
    try:
        conn = sqlite3.connect(f"file:{file}?mode=ro", uri=True)
        try:
            return [(str(n), str(t), int(c)) for n, t, c in conn.execute(
                "SELECT t.name, t.type, COUNT(m.id) FROM topics t "
                "LEFT JOIN messages m ON m.topic_id = t.id GROUP BY t.id")]
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise BagError(f"{file}: unreadable sqlite3 storage: {_one_line(exc)}") from None


def _topic_list(topics: dict[str, tuple[str, int]]) -> str:
    return ", ".join(f"{t} {m} x{n}" for t, (m, n) in sorted(topics.items())) or "nothing"


def _mcap_str(buf: bytes, pos: int) -> tuple[str, int]:
    n, = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise IndexError(f"string of {n} bytes past the record end")
    return bytes(buf[pos + 4:end]).decode(), end


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


__all__ = ["BagError", "BagMessage", "MetadataMismatch", "BagReader", "TopicInfo", "absolute",
           "qos_profiles_yaml"]
