"""Write rosbag2 bags in MCAP storage, with chunks bounded in time.

The layout is the one ``ros2 bag record -s mcap`` produces::

    <bag>/metadata.yaml          # rosbag2 metadata, version 9 (or 8)
    <bag>/<name>_0.mcap          # MCAP, profile ``ros2``, CDR messages, ``ros2msg`` schemas

What rosbag2's MCAP storage plugin writes, and what this writer writes alike:

- schema: name ``pkg/msg/Type``, encoding ``ros2msg``, data the full definition with every
  dependency appended after a line of 80 ``=`` and ``MSG: pkg/Type``;
- channel: message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML text) and
  ``topic_type_hash`` (``RIHS01_...``);
- a metadata record ``rosbag2`` with key ``serialized_metadata`` (the YAML of the bag
  metadata), written at close;
- message ``log_time`` = receive time, ``publish_time`` = send time when known.

rosbags' own MCAP writer differs in ways that matter here: it names the file ``<name>.mcap``
(not ``<name>_0.mcap``), writes no ``topic_type_hash`` channel metadata, closes a chunk only
when it reaches 1 MiB (a slow topic can then keep minutes of data in memory), and keeps the
unfinished chunk in memory with nothing on disk. Hence this module builds on the ``mcap``
library's writer (whose ``flush()`` ends the chunk in progress) and adds the time bound:
a chunk is closed, written and ``fsync``-ed at the latest ``max_chunk_interval_s`` after its
first message (and :meth:`BagWriter.poll` closes it when no further message arrives).
A SIGKILL or power loss therefore loses at most that interval (plus the caller's poll period).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from . import BagError, BagExistsError, BagTypeError, BagWriteError

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable, Mapping, Sequence

    from rosbags.typesys.store import Typestore

__all__ = [
    "BagWriter",
    "TopicRecord",
    "TypeRegistry",
    "StorageFile",
    "default_qos_dict",
    "is_open_for_writing",
    "mcap_file_name",
    "normalize_qos_dict",
    "qos_yaml",
]

#: Separator between the main definition and each dependency in a ``ros2msg`` schema.
SCHEMA_SEPARATOR = "=" * 80

#: Infinite QoS duration as rclpy reports it (``Duration(nanoseconds=2**63 - 1)``).
QOS_TIME_INFINITE = {"sec": 9223372036, "nsec": 854775807}

_QOS_ENUMS = {
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown", "best_available"],
}


def mcap_file_name(name: str, index: int = 0) -> str:
    """Return the storage file name rosbag2 uses for split ``index`` of bag ``name``.

    Parameters
    ----------
    name : str
        Bag (directory) name.
    index : int, optional
        Split index, 0 for the first file.

    Returns
    -------
    str
        ``<name>_<index>.mcap``.
    """
    return f"{name}_{index}.mcap"


def default_qos_dict(depth: int = 0) -> dict[str, Any]:
    """Return a QoS profile dict for a topic whose offered QoS is unknown.

    Parameters
    ----------
    depth : int, optional
        History depth.

    Returns
    -------
    dict
        rosbag2 v9 QoS dict: reliable, volatile, infinite deadline/lifespan/lease.
    """
    return {
        "history": "keep_last" if depth else "unknown",
        "depth": depth,
        "reliability": "reliable",
        "durability": "volatile",
        "deadline": dict(QOS_TIME_INFINITE),
        "lifespan": dict(QOS_TIME_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(QOS_TIME_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


def normalize_qos_dict(qos: Mapping[str, Any]) -> dict[str, Any]:
    """Normalise a QoS dict to rosbag2 v9 form (enum names as lower-case strings).

    Parameters
    ----------
    qos : Mapping
        QoS dict as found in v8 (integer enums) or v9 (string enums) metadata.

    Returns
    -------
    dict
        A complete v9 QoS dict; missing keys take the values of :func:`default_qos_dict`.
    """
    out = default_qos_dict(int(qos.get("depth", 0) or 0))
    for key, value in qos.items():
        if key in _QOS_ENUMS:
            names = _QOS_ENUMS[key]
            if isinstance(value, int) and not isinstance(value, bool):
                value = names[value] if 0 <= value < len(names) else "unknown"
            value = str(value).lower()
        out[key] = value
    return out


def qos_yaml(profiles: Sequence[Mapping[str, Any]], version: int = 9) -> str:
    """Serialise QoS profiles as rosbag2 writes them into the channel metadata.

    Parameters
    ----------
    profiles : sequence of Mapping
        v9 QoS dicts.
    version : int, optional
        rosbag2 metadata version: 9 writes enum names, 8 writes the integers.

    Returns
    -------
    str
        YAML text (a block sequence), ``''`` for no profiles.
    """
    if not profiles:
        return "[]"
    items = [normalize_qos_dict(p) for p in profiles]
    if version < 9:
        for item in items:
            for key, names in _QOS_ENUMS.items():
                item[key] = names.index(item[key]) if item[key] in names else 3
    return yaml.safe_dump(items, default_flow_style=False, sort_keys=False).strip()


def _split_schema(name: str, text: str) -> list[tuple[str, str]]:
    """Split a ``ros2msg`` schema into (type name, definition text) pairs.

    Parameters
    ----------
    name : str
        Name of the main type (``pkg/msg/Type``).
    text : str
        Schema text: main definition, then each dependency after the separator line.

    Returns
    -------
    list of tuple
        ``(pkg/msg/Type, text)`` for the main type and every dependency.
    """
    parts: list[tuple[str, str]] = []
    current_name = name
    current: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.strip() == SCHEMA_SEPARATOR and i + 1 < len(lines) and lines[i + 1].startswith("MSG:"):
            parts.append((current_name, "\n".join(current)))
            dep = lines[i + 1][4:].strip()
            pkg, _, typ = dep.rpartition("/")
            if "/msg/" not in dep:
                dep = f"{pkg}/msg/{typ}"
            current_name, current = dep, []
            i += 2
            continue
        current.append(line)
        i += 1
    parts.append((current_name, "\n".join(current)))
    return parts


class TypeRegistry:
    """Message definitions for the bag tools, from rosbags' store plus installed ``.msg`` files.

    Types not in rosbags' Kilted store (such as ``gear_rattle_msgs``) are looked up as
    ``<prefix>/share/<pkg>/msg/<Type>.msg`` for each prefix of ``AMENT_PREFIX_PATH``, then as
    ``<dir>/<pkg>/msg/<Type>.msg`` for each of ``source_dirs`` (a source tree: without ROS
    installed, ``TypeRegistry(source_dirs=[REPO])`` takes the repository's
    ``gear_rattle_msgs/msg/*.msg``), parsed with :func:`rosbags.typesys.get_types_from_msg`, and
    registered with their dependencies.

    Parameters
    ----------
    typestore : rosbags.typesys.store.Typestore, optional
        Store to extend; default a fresh ``Stores.ROS2_KILTED`` store.
    prefixes : iterable of path-like, optional
        Install prefixes to search; default ``AMENT_PREFIX_PATH``.
    source_dirs : iterable of path-like, optional
        Directories holding message packages as sources (``<dir>/<pkg>/msg/<Type>.msg``),
        searched after the prefixes.
    """

    def __init__(self, typestore: Typestore | None = None, prefixes: Iterable[os.PathLike | str] | None = None,
                 source_dirs: Iterable[os.PathLike | str] = ()):
        from rosbags.typesys import Stores, get_typestore

        self.typestore = typestore if typestore is not None else get_typestore(Stores.ROS2_KILTED)
        if prefixes is None:
            prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
        self.prefixes = [Path(p) for p in prefixes]
        self.source_dirs = [Path(p) for p in source_dirs]

    def find_msg_file(self, msgtype: str) -> Path | None:
        """Return the installed ``.msg`` file of ``msgtype`` or None.

        Parameters
        ----------
        msgtype : str
            ``pkg/msg/Type``.

        Returns
        -------
        pathlib.Path or None
            First match along the prefixes, then the source directories.
        """
        pkg, kind, name = self._parts(msgtype)
        candidates = [prefix / "share" / pkg / kind for prefix in self.prefixes]
        candidates += [source / pkg / kind for source in self.source_dirs]
        for folder in candidates:
            if (folder / f"{name}.msg").is_file():
                return folder / f"{name}.msg"
        return None

    @staticmethod
    def _parts(msgtype: str) -> tuple[str, str, str]:
        parts = msgtype.split("/")
        if len(parts) == 2:
            return parts[0], "msg", parts[1]
        if len(parts) != 3 or not all(parts):
            raise BagTypeError("<types>", f"malformed message type name {msgtype!r} (expected pkg/msg/Type)")
        return parts[0], parts[1], parts[2]

    def knows(self, msgtype: str) -> bool:
        """Return whether ``msgtype`` is registered (without searching files).

        Parameters
        ----------
        msgtype : str
            ``pkg/msg/Type``.

        Returns
        -------
        bool
            True when the store holds the type.
        """
        return msgtype in self.typestore.fielddefs

    def ensure(self, msgtype: str) -> None:
        """Make ``msgtype`` and all its dependencies known, from installed ``.msg`` files.

        Parameters
        ----------
        msgtype : str
            ``pkg/msg/Type``.

        Raises
        ------
        BagTypeError
            The type is neither in the store nor installed, or its file does not parse.
        """
        from rosbags.interfaces import Nodetype
        from rosbags.typesys import TypesysError, get_types_from_msg

        pending = [msgtype]
        found: dict[str, Any] = {}
        while pending:
            typ = pending.pop()
            if typ in found or self.knows(typ):
                continue
            path = self.find_msg_file(typ)
            if path is None:
                searched = ", ".join(str(p) for p in [*self.prefixes, *self.source_dirs]) or "AMENT_PREFIX_PATH is empty"
                raise BagTypeError("<types>", f"message type {typ} is not installed (searched {searched})")
            try:
                types = get_types_from_msg(path.read_text(encoding="utf-8"), typ)
            except (TypesysError, OSError, UnicodeDecodeError) as exc:
                raise BagTypeError(path, f"cannot parse definition of {typ}: {exc}") from None
            found.update(types)
            for _, desc in types[typ][1]:
                inner = desc[1][0] if desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE) else desc
                if inner[0] == Nodetype.NAME:
                    pending.append(inner[1])
        if found:
            self._register(found, msgtype)

    def _register(self, types: dict[str, Any], what: str) -> None:
        from rosbags.typesys import TypesysError

        try:
            self.typestore.register(types)
        except TypesysError as exc:
            raise BagTypeError("<types>", f"cannot register {what}: {exc}") from None

    def register_schema(self, name: str, encoding: str, text: str) -> None:
        """Register the types of a bag schema (main type and embedded dependencies).

        Parameters
        ----------
        name : str
            Schema name (``pkg/msg/Type``).
        encoding : str
            ``ros2msg`` or ``ros2idl``.
        text : str
            Schema data.

        Raises
        ------
        BagTypeError
            Encoding unsupported or the text does not parse.
        """
        from rosbags.typesys import TypesysError, get_types_from_idl, get_types_from_msg

        if self.knows(name):
            return
        types: dict[str, Any] = {}
        try:
            if encoding == "ros2msg":
                for typ, part in _split_schema(name, text):
                    if not self.knows(typ):
                        types.update(get_types_from_msg(part, typ))
            elif encoding == "ros2idl":
                sections: list[list[str]] = [[]]
                for line in text.splitlines():
                    if line.strip() == SCHEMA_SEPARATOR:
                        sections.append([])
                    elif not line.startswith("IDL: "):
                        sections[-1].append(line)
                for section in sections:
                    body = "\n".join(section)
                    if body.strip():
                        types.update(get_types_from_idl(body))
            else:
                raise BagTypeError("<schema>", f"schema of {name} has unsupported encoding {encoding!r}")
        except TypesysError as exc:
            raise BagTypeError("<schema>", f"cannot parse schema of {name}: {exc}") from None
        types = {k: v for k, v in types.items() if not self.knows(k)}
        if types:
            self._register(types, name)

    def definition(self, msgtype: str) -> str:
        """Return the ``ros2msg`` schema text of ``msgtype`` with all dependencies.

        Parameters
        ----------
        msgtype : str
            ``pkg/msg/Type``.

        Returns
        -------
        str
            Definition as rosbag2 embeds it in MCAP schemas.
        """
        self.ensure(msgtype)
        text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
        return text

    def type_hash(self, msgtype: str) -> str:
        """Return the REP-2011 type hash (``RIHS01_...``) of ``msgtype``.

        Parameters
        ----------
        msgtype : str
            ``pkg/msg/Type``.

        Returns
        -------
        str
            Type description hash.
        """
        self.ensure(msgtype)
        return self.typestore.hash_rihs01(msgtype)

    def serialize(self, message: object, msgtype: str) -> bytes:
        """Serialise a rosbags message object to CDR (little endian).

        Parameters
        ----------
        message : object
            Instance of ``typestore.types[msgtype]``.
        msgtype : str
            ``pkg/msg/Type``.

        Returns
        -------
        bytes
            CDR bytes with encapsulation header.
        """
        self.ensure(msgtype)
        return bytes(self.typestore.serialize_cdr(message, msgtype))

    def deserialize(self, data: bytes | memoryview, msgtype: str) -> object:
        """Deserialise CDR bytes into a rosbags message object.

        Parameters
        ----------
        data : bytes or memoryview
            CDR bytes with encapsulation header.
        msgtype : str
            ``pkg/msg/Type``.

        Returns
        -------
        object
            Message object.
        """
        self.ensure(msgtype)
        return self.typestore.deserialize_cdr(data, msgtype)


@dataclass
class TopicRecord:
    """Bookkeeping of one topic (MCAP channel) in a bag being written."""

    topic: str
    msgtype: str
    channel_id: int
    type_hash: str
    qos: list[dict[str, Any]]
    serialization_format: str = "cdr"
    count: int = 0
    flushed: int = 0


@dataclass
class _Times:
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class BagWriter:
    """Write one rosbag2 bag (MCAP storage) with time-bounded chunks.

    Parameters
    ----------
    path : path-like
        Bag directory to create; must not exist.
    name : str, optional
        Bag name used for the storage file ``<name>_0.mcap`` and metadata; default the
        directory name (``bag recover`` builds under a temporary directory and renames).
    version : {9, 8}, optional
        rosbag2 metadata version.
    compression : {'zstd', 'lz4', 'none'}, optional
        Chunk compression (rosbag2 calls this storage compression).
    chunk_size : int, optional
        Close a chunk when it holds this many bytes.
    max_chunk_interval_s : float or None, optional
        Close (write and fsync) a chunk at the latest this long after its first message;
        None for size-only chunking (offline tools).
    fsync : bool, optional
        ``os.fsync`` after each chunk so that it survives power loss, not only SIGKILL.
    registry : TypeRegistry, optional
        Source of definitions and hashes for :meth:`add_topic`.
    custom_data : Mapping[str, str], optional
        rosbag2 ``custom_data`` for metadata.yaml.
    ros_distro : str, optional
        ``ros_distro`` entry of metadata.yaml.
    clock : callable, optional
        Monotonic clock in seconds for the chunk interval (tests inject one).
    """

    def __init__(
        self,
        path: os.PathLike | str,
        *,
        name: str | None = None,
        version: int = 9,
        compression: str = "zstd",
        chunk_size: int = 4 * 2**20,
        max_chunk_interval_s: float | None = 0.5,
        fsync: bool = True,
        registry: TypeRegistry | None = None,
        custom_data: Mapping[str, str] | None = None,
        ros_distro: str = "kilted",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if version not in (8, 9):
            raise BagError(path, f"unsupported rosbag2 metadata version {version} (8 or 9)")
        if compression not in ("zstd", "lz4", "none"):
            raise BagError(path, f"unsupported compression {compression!r} (zstd, lz4 or none)")
        self.path = Path(path)
        self.name = name or self.path.name
        self.version = version
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.max_chunk_interval_s = max_chunk_interval_s
        self.fsync = fsync
        self._registry = registry
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro
        self._clock = clock
        self.file_path = self.path / mcap_file_name(self.name)
        self.metadata_path = self.path / "metadata.yaml"
        self.topics: dict[str, TopicRecord] = {}
        self._by_channel: dict[int, TopicRecord] = {}
        self._schemas: dict[str, int] = {}
        self._times = _Times()
        self._writer: Any = None
        self._stream: Any = None
        self._chunk_opened_at: float | None = None
        self.chunks_written = 0
        self.durable_offset = 0
        self.closed = False
        self.failed: BagWriteError | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def registry(self) -> TypeRegistry:
        """TypeRegistry: the registry for definitions (created on first use)."""
        if self._registry is None:
            self._registry = TypeRegistry()
        return self._registry

    def open(self) -> BagWriter:
        """Create the bag directory and the MCAP file and write the MCAP header.

        Returns
        -------
        BagWriter
            self, for chaining.

        Raises
        ------
        BagExistsError
            The directory exists already.
        BagWriteError
            The directory or file cannot be created.
        """
        from mcap.writer import CompressionType, Writer

        if self.path.exists():
            raise BagExistsError(self.path, "exists already; bags are never overwritten")
        try:
            self.path.mkdir(parents=True)
            self._stream = StorageFile(self.file_path)
        except OSError as exc:
            raise BagWriteError(self.path, f"cannot create bag: {exc.strerror or exc}") from None
        ctype = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        self._writer = Writer(self._stream, chunk_size=self.chunk_size, compression=ctype[self.compression])
        self._guard(lambda: self._writer.start(profile="ros2", library="gear_rattle_analysis.bag (mcap-python)"))
        if self.fsync:  # the new directory entries must survive a power loss too
            self._guard(lambda: self._fsync_dir(self.path))
            self._guard(lambda: self._fsync_dir(self.path.parent))
        return self

    @staticmethod
    def _fsync_dir(path: Path) -> None:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def __enter__(self) -> BagWriter:
        """Open when entering a ``with`` block."""
        return self.open()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        """Close (or abort after an exception) when leaving a ``with`` block."""
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _require_open(self) -> None:
        if self._writer is None or self.closed:
            raise BagError(self.path, "bag is not open")

    def _guard(self, func: Callable[[], Any]) -> Any:
        if self.failed is not None:
            raise self.failed
        try:
            return func()
        except OSError as exc:
            self.failed = BagWriteError(self.file_path, f"write failed: {exc.strerror or exc}")
            raise self.failed from None

    # -- topics and messages -----------------------------------------------------------------
    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        definition: str | bytes | None = None,
        type_hash: str | None = None,
        qos: Sequence[Mapping[str, Any]] = (),
        serialization_format: str = "cdr",
        schema_encoding: str = "ros2msg",
        channel_metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register a topic (MCAP schema if new, and channel) and return its channel id.

        Parameters
        ----------
        topic : str
            Topic name.
        msgtype : str
            ``pkg/msg/Type``; ``''`` for a channel without schema (schema id 0, as MCAP files
            of other tools may hold: ``bag recover`` copies them so).
        definition : str or bytes, optional
            Schema data (text, or bytes copied as they are); default from the registry (with
            dependencies). An empty definition is a type without fields, not a missing one.
        type_hash : str, optional
            ``RIHS01_...``; default from the registry (prefer the one the graph reports).
        qos : sequence of Mapping, optional
            Offered QoS profiles of the publishers (v9 dicts).
        serialization_format : str, optional
            Message encoding, ``cdr``.
        schema_encoding : str, optional
            ``ros2msg`` (or ``ros2idl`` when ``definition`` is IDL).
        channel_metadata : Mapping[str, str], optional
            The channel's metadata as it is to be written (``bag recover`` copies the source's);
            default rosbag2's ``offered_qos_profiles`` (from ``qos``) and ``topic_type_hash``.

        Returns
        -------
        int
            Channel id to pass to :meth:`write`.

        Raises
        ------
        BagError
            Bag not open, topic already added with another type, or type unknown.
        """
        self._require_open()
        if (have := self.topics.get(topic)) is not None:
            if have.msgtype != msgtype:
                raise BagTypeError(self.path, f"already recorded as {have.msgtype}, not {msgtype}", topic)
            return have.channel_id
        if definition is None and msgtype:
            definition = self.registry.definition(msgtype)
        if type_hash is None and msgtype:
            try:
                type_hash = self.registry.type_hash(msgtype)
            except BagError:
                type_hash = ""
        type_hash = type_hash or ""
        qos_list = [normalize_qos_dict(q) for q in qos]
        if msgtype and msgtype not in self._schemas:
            data = definition.encode() if isinstance(definition, str) else bytes(definition or b"")
            self._schemas[msgtype] = self._guard(lambda: self._writer.register_schema(msgtype, schema_encoding, data))
        meta = (dict(channel_metadata) if channel_metadata is not None
                else {"offered_qos_profiles": qos_yaml(qos_list, self.version), "topic_type_hash": type_hash})
        schema_id = self._schemas[msgtype] if msgtype else 0
        cid = self._guard(lambda: self._writer.register_channel(topic, serialization_format, schema_id, meta))
        rec = TopicRecord(topic, msgtype, cid, type_hash, qos_list, serialization_format)
        self.topics[topic] = rec
        self._by_channel[cid] = rec
        return cid

    def write(
        self,
        channel_id: int,
        log_time_ns: int,
        data: bytes | bytearray | memoryview,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one serialised message.

        Parameters
        ----------
        channel_id : int
            From :meth:`add_topic`.
        log_time_ns : int
            Receive time [ns] (rosbag2's ``recv_timestamp``).
        data : bytes-like
            CDR bytes.
        publish_time_ns : int, optional
            Send time [ns]; default ``log_time_ns``.
        sequence : int, optional
            Message sequence number (MCAP ``sequence``, uint32).

        Raises
        ------
        BagWriteError
            The disk refused the data (full, I/O error); the bag stays torn, use ``bag recover``.
        """
        rec = self._by_channel[channel_id]
        writer = self._writer
        if self._chunk_opened_at is None:
            self._chunk_opened_at = self._clock()
        elif (
            self.max_chunk_interval_s is not None and self._clock() - self._chunk_opened_at >= self.max_chunk_interval_s
        ):
            self.flush()  # the chunk in progress is old enough: write it before starting the next
            self._chunk_opened_at = self._clock()
        pub = log_time_ns if publish_time_ns is None else publish_time_ns
        self._guard(lambda: writer.add_message(channel_id, log_time_ns, bytes(data), pub, sequence & 0xFFFFFFFF))
        rec.count += 1
        times = self._times
        if log_time_ns < times.start_ns:
            times.start_ns = log_time_ns
        if log_time_ns > times.end_ns:
            times.end_ns = log_time_ns

    def add_attachment(self, name: str, data: bytes, *, media_type: str = "application/octet-stream",
                       log_time_ns: int = 0, create_time_ns: int = 0) -> None:
        """Write an MCAP Attachment record (outside chunks; indexed in the summary).

        Parameters
        ----------
        name : str
            Attachment name (e.g. a file name).
        data : bytes
            Its content.
        media_type : str, optional
            Media type.
        log_time_ns, create_time_ns : int, optional
            When it was recorded and created [ns] (0: unknown).

        Raises
        ------
        BagWriteError
            The disk refused the data.
        """
        self._require_open()
        self._guard(lambda: self._writer.add_attachment(create_time_ns, log_time_ns, name, media_type, bytes(data)))

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write an MCAP Metadata record (``rosbag2`` is written by :meth:`close` itself).

        Parameters
        ----------
        name : str
            Record name.
        values : Mapping[str, str]
            Its key-value pairs.

        Raises
        ------
        BagWriteError
            The disk refused the data.
        """
        self._require_open()
        self._guard(lambda: self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()}))

    def poll(self) -> bool:
        """Close the chunk in progress if it is older than ``max_chunk_interval_s``.

        Call this periodically when no messages arrive (the recorder's writer thread does).

        Returns
        -------
        bool
            True when a chunk was written.
        """
        if (
            self._chunk_opened_at is not None
            and self.max_chunk_interval_s is not None
            and self._clock() - self._chunk_opened_at >= self.max_chunk_interval_s
        ):
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the chunk in progress, write it (and its message indexes) and fsync the file."""
        if self._writer is None or self.closed:
            return

        def _do() -> None:
            self._writer.flush()
            if self.fsync:
                os.fsync(self._stream.fileno())

        had_chunk = self._chunk_opened_at is not None
        self._guard(_do)
        self._chunk_opened_at = None
        self._mark_durable()
        if had_chunk:
            self.chunks_written += 1

    def _mark_durable(self) -> None:
        """Everything written so far is on disk (fsync-ed, or handed to the OS with ``fsync=False``)."""
        for rec in self.topics.values():
            rec.flushed = rec.count
        self.durable_offset = self._stream.tell()

    @property
    def durable_message_count(self) -> int:
        """int: messages in chunks written and fsync-ed (with ``fsync=False``: handed to the OS,
        which survives a SIGKILL, not a power loss); what a recovery finds after a crash. The
        messages of the chunk in progress (:attr:`message_count` minus this) are not counted."""
        return sum(t.flushed for t in self.topics.values())

    # -- metadata ----------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """int: messages handed to :meth:`write` so far (the chunk in progress included; see
        :attr:`durable_message_count`)."""
        return sum(t.count for t in self.topics.values())

    def metadata(self) -> dict[str, Any]:
        """Return the rosbag2 metadata (the ``rosbag2_bagfile_information`` mapping).

        Returns
        -------
        dict
            Version 9 (or 8) metadata as rosbag2 writes it to ``metadata.yaml``.
        """
        count = self.message_count
        start = self._times.start_ns if count else 0
        duration = max(0, self._times.end_ns - self._times.start_ns) if count else 0
        fname = self.file_path.name
        topics = []
        for t in self.topics.values():
            qos: Any = [normalize_qos_dict(q) for q in t.qos]
            if self.version < 9:
                qos = qos_yaml(qos, 8)
            topics.append(
                {
                    "topic_metadata": {
                        "name": t.topic,
                        "type": t.msgtype,
                        "serialization_format": t.serialization_format,
                        "offered_qos_profiles": qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
            )
        return {
            "version": self.version,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [fname],
            "files": [
                {
                    "path": fname,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(self.custom_data),
            "ros_distro": self.ros_distro,
        }

    def close(self) -> None:
        """Finish the MCAP file (summary, indexes, footer) and write ``metadata.yaml``.

        ``metadata.yaml`` is written last, through a temporary file and a rename, so that a
        bag with a ``metadata.yaml`` is a complete bag.

        Raises
        ------
        BagWriteError
            Writing failed; the MCAP file stays torn (``bag recover`` rebuilds it).
        """
        if self.closed or self._writer is None:
            return
        meta = self.metadata()
        inner = yaml.safe_dump(meta, default_flow_style=False, sort_keys=False)

        def _finish() -> None:
            self._writer.flush()
            self._writer.add_metadata("rosbag2", {"serialized_metadata": inner})
            self._writer.finish()
            if self.fsync:
                os.fsync(self._stream.fileno())
            self._mark_durable()
            text = yaml.safe_dump({"rosbag2_bagfile_information": meta}, default_flow_style=False, sort_keys=False)
            tmp = self.metadata_path.with_suffix(".yaml.tmp")
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
                fh.flush()
                if self.fsync:
                    os.fsync(fh.fileno())
            os.replace(tmp, self.metadata_path)
            if self.fsync:
                self._fsync_dir(self.path)
            self._stream.close()  # the lock goes with it, once the bag is complete

        self._guard(_finish)
        self.closed = True

    def abort(self, *, cut_to_durable: bool = False) -> None:
        """Close the file without summary or metadata (the bag stays torn; ``bag recover`` rebuilds it).

        Parameters
        ----------
        cut_to_durable : bool, optional
            Truncate the file to the end of the last chunk written completely (what a failed
            write left behind it goes, and its space is given back: after a disk-full error).
        """
        self.closed = True
        if self._stream is not None:
            if cut_to_durable and self.durable_offset:
                try:
                    self._stream.truncate(self.durable_offset)
                    if self.fsync:
                        os.fsync(self._stream.fileno())
                except OSError:
                    pass
            self._stream.close()


class StorageFile:
    """The MCAP file being written: whole buffers through ``os.write`` (no user-space buffer, so
    what a failed write leaves can be cut back exactly), held under an exclusive ``flock`` while
    open so that ``bag recover`` can tell a bag still being recorded (:func:`is_open_for_writing`).

    Parameters
    ----------
    path : pathlib.Path
        File to create; must not exist.
    """

    def __init__(self, path: Path) -> None:
        import fcntl

        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o644)
        self.pos = 0
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            raise

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Write all of ``data`` (looping over short writes); OSError on a refused write."""
        view = memoryview(data).cast("B")
        total = len(view)
        while view:
            n = os.write(self.fd, view)
            self.pos += n
            view = view[n:]
        return total

    def tell(self) -> int:
        """Bytes written so far."""
        return self.pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def fileno(self) -> int:
        """The file descriptor."""
        return self.fd

    def truncate(self, size: int) -> None:
        """Cut the file to ``size`` bytes and continue writing there."""
        os.ftruncate(self.fd, size)
        os.lseek(self.fd, size, os.SEEK_SET)
        self.pos = size

    def close(self) -> None:
        """Close the file (and release the lock); idempotent."""
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


def is_open_for_writing(path: os.PathLike | str) -> bool:
    """Return whether a :class:`BagWriter` (of any process) holds ``path`` open for writing.

    Parameters
    ----------
    path : path-like
        An ``.mcap`` storage file.

    Returns
    -------
    bool
        True while a writer holds the file's lock (a recording in progress); False after it
        closed it or died (the lock goes with the process).
    """
    import errno
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
    finally:
        os.close(fd)
    return False
