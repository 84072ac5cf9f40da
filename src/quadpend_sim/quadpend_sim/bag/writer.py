"""Write quadpend runs as rosbag2 bags with MCAP storage (rosbags; no rclpy).

A bag is a directory ``<name>/`` holding ``<name>.mcap`` and, once closed, ``metadata.yaml`` (rosbag2
format version 9), so ``ros2 bag info/play`` on a full ROS 2 install, Foxglove and any MCAP tool read it.

What this module adds to rosbags' :class:`~rosbags.rosbag2.Writer`:

- the message definitions: quadpend_msgs from their ``.msg`` text (installed share directory, else the
  source tree) on top of rosbags' ROS 2 Kilted typestore; where the installed interface packages carry their
  type-description JSON, the RIHS01 hash rosbags computes is checked against it, so a bag never carries a
  schema that differs from the one the graph uses;
- the run information (resolved configuration YAML and software version) twice: as the first message of
  ``/quadpend/run_info`` (std_msgs/String, so it survives a killed recorder) and as rosbag2 ``custom_data``
  (written at close into metadata.yaml and the MCAP ``rosbag2`` metadata record). rosbags' writer has no API
  for MCAP attachments or free MCAP metadata records, hence the topic;
- flushing: rosbags' MCAP writer collects messages in an in-memory chunk and writes it out when it exceeds
  1 MiB (``McapWriter.write``: ``chunk.bio.tell() > 2**20``), into a buffered file. :meth:`BagWriter.flush`
  closes the pending chunk and flushes the file buffer to the OS, so after a SIGKILL the ``.mcap`` is readable
  by a sequential reader up to the last flushed chunk; every size-triggered chunk is flushed too.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from quadpend_sim.errors import BagError, ConfigError
from quadpend_sim.ros.qos import TABLE, QosSpec

#: Topic of the run information (one std_msgs/String with :func:`run_info_document` text).
RUN_INFO_TOPIC = "/quadpend/run_info"
RUN_INFO_TYPE = "std_msgs/msg/String"
#: rosbag2 custom_data keys.
CUSTOM_DATA_RUN_INFO = "quadpend.run_info"
CUSTOM_DATA_VERSION = "quadpend.software_version"
#: Format version of the run-info document.
RUN_INFO_FORMAT = 1

#: The profiles of the graph (quadpend_sim.ros.qos.TABLE), by name; QosSpec is re-exported for the readers.
OFFERED_QOS: dict[str, QosSpec] = TABLE


@dataclass(frozen=True)
class TopicSpec:
    """A topic of a run: name relative to the run's namespace (``/clock`` is absolute), type, QoS profile."""

    name: str
    msgtype: str
    qos_profile: str


CLOCK_TOPIC = "/clock"

#: Every topic of a run (docs/recording.md), in the order of the recorder's "all".
RUN_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("state", "quadpend_msgs/msg/VehicleState", "stream"),
    TopicSpec("measurement", "quadpend_msgs/msg/VehicleState", "stream"),
    TopicSpec("reference", "quadpend_msgs/msg/TrajectoryReference", "stream"),
    TopicSpec("reference_horizon", "quadpend_msgs/msg/ReferenceHorizon", "stream"),
    TopicSpec("attitude_setpoint", "quadpend_msgs/msg/AttitudeSetpoint", "stream"),
    TopicSpec("control_inputs", "quadpend_msgs/msg/ControlInputs", "stream"),
    TopicSpec("mpc/diagnostics", "quadpend_msgs/msg/MpcDiagnostics", "stream"),
    TopicSpec("mpc/predicted_path", "nav_msgs/msg/Path", "vis"),
    TopicSpec("planned_path", "nav_msgs/msg/Path", "latched"),
    TopicSpec("flown_path", "nav_msgs/msg/Path", "vis"),
    TopicSpec("pose", "geometry_msgs/msg/PoseStamped", "vis"),
    TopicSpec("markers", "visualization_msgs/msg/MarkerArray", "vis"),
    TopicSpec("diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "vis"),
    TopicSpec(CLOCK_TOPIC, "rosgraph_msgs/msg/Clock", "clock"),
)
_BY_NAME = {spec.name: spec for spec in RUN_TOPICS}


def select_topics(names) -> tuple[TopicSpec, ...]:
    """The TopicSpecs of ``names`` (``["all"]`` = :data:`RUN_TOPICS`); ConfigError names an unknown topic."""
    names = list(names)
    if not names:
        raise ConfigError("topics must name at least one topic (or 'all')")
    if names == ["all"]:
        return RUN_TOPICS
    if "all" in names:
        raise ConfigError(f"topics: 'all' stands alone (every run topic), got {names}")
    selected = []
    for name in names:
        spec = _BY_NAME.get(name) or _BY_NAME.get(str(name).lstrip("/"))
        if spec is None:
            raise ConfigError(
                f"topics: unknown topic {name!r}; known: all, " + ", ".join(s.name for s in RUN_TOPICS)
            )
        if spec not in selected:
            selected.append(spec)
    return tuple(selected)


#: Where the stamp sits in a message's CDR body (after the 4-byte encapsulation header), for the stamped
#: run types: those that start with a std_msgs/Header (its stamp comes first) or with a builtin_interfaces/Time
#: (rosgraph Clock) at 0; a MarkerArray at 4, its first marker's header after the uint32 sequence length.
_STAMP_OFFSET: dict[str, int] = {
    **{spec.msgtype: 0 for spec in RUN_TOPICS if spec.msgtype.startswith("quadpend_msgs/")},
    "nav_msgs/msg/Path": 0,
    "geometry_msgs/msg/PoseStamped": 0,
    "diagnostic_msgs/msg/DiagnosticArray": 0,
    "rosgraph_msgs/msg/Clock": 0,
    "visualization_msgs/msg/MarkerArray": 4,
}
_SEQUENCE_FIRST = {"visualization_msgs/msg/MarkerArray"}


def is_stamped(msgtype: str) -> bool:
    """Whether :func:`cdr_stamp_ns` reads a stamp from messages of ``msgtype``."""
    return msgtype in _STAMP_OFFSET


def cdr_stamp_ns(data: bytes, msgtype: str) -> int | None:
    """The header stamp (builtin_interfaces/Time: int32 sec, uint32 nanosec) of serialized ``data``, in ns,
    read without deserialising; None for an unstamped type or a message without one (an empty MarkerArray)."""
    offset = _STAMP_OFFSET.get(msgtype)
    if offset is None or len(data) < 12 + offset:
        return None
    order = "little" if data[1] & 1 else "big"  # encapsulation kind: CDR_LE = 0x0001, CDR_BE = 0x0000
    if msgtype in _SEQUENCE_FIRST and int.from_bytes(data[4:8], order) == 0:
        return None
    start = 4 + offset
    sec = int.from_bytes(data[start:start + 4], order, signed=True)
    return sec * 1_000_000_000 + int.from_bytes(data[start + 4:start + 8], order)


# ------------------------------------------------------------------------------------------- types


def _share_dir(package: str) -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(package))
    except (LookupError, ValueError, OSError):
        return None


def quadpend_msg_dir() -> Path:
    """Directory of quadpend_msgs' ``.msg`` files: the installed share directory, else the source tree."""
    share = _share_dir("quadpend_msgs")
    candidates = [share / "msg"] if share is not None else []
    candidates.append(Path(__file__).resolve().parents[3] / "quadpend_msgs" / "msg")
    for candidate in candidates:
        if candidate.is_dir() and any(candidate.glob("*.msg")):
            return candidate
    raise BagError("quadpend_msgs .msg files not found; looked in: " + ", ".join(map(str, candidates)))


def _installed_hash(msgtype: str) -> str | None:
    """RIHS01 hash from the installed ``share/<pkg>/msg/<Name>.json`` (rosidl type description), if any."""
    package, _, name = msgtype.split("/")
    share = _share_dir(package)
    if share is None:
        return None
    try:
        description = json.loads((share / "msg" / f"{name}.json").read_text())
        return description["type_hashes"][0]["hash_string"]
    except (OSError, ValueError, KeyError, IndexError):
        return None


@functools.lru_cache(maxsize=1)
def make_typestore():
    """rosbags typestore: ROS 2 Kilted (the wheels' distribution; the newest store if rosbags lacks it) plus
    quadpend_msgs, with every run type's hash checked against the installed type description.

    Raises
    ------
    BagError
        A run type's definition here differs from the installed one (hash mismatch), or quadpend_msgs'
        ``.msg`` files cannot be found.
    """
    store = getattr(Stores, "ROS2_KILTED", Stores.LATEST)
    typestore = get_typestore(store)
    types = {}
    for path in sorted(quadpend_msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"quadpend_msgs/msg/{path.stem}"))
    typestore.register(types)
    for msgtype in sorted({spec.msgtype for spec in RUN_TOPICS} | {RUN_INFO_TYPE}):
        installed = _installed_hash(msgtype)
        ours = typestore.hash_rihs01(msgtype)
        if installed is not None and installed != ours:
            raise BagError(
                f"{msgtype}: rosbags' definition ({store.name}) hashes to {ours}, the installed one "
                f"to {installed}; the bag would carry a wrong schema"
            )
    return typestore


# ---------------------------------------------------------------------------------------- run info


def software_version() -> str:
    """``quadpend_sim <version> (git <rev>[, modified]); rosbags <version>`` (git part only in a checkout)."""
    from importlib.metadata import PackageNotFoundError, version

    from quadpend_sim import __version__
    from quadpend_sim.provenance import source_revision

    text = f"quadpend_sim {__version__}"
    revision = source_revision()
    if revision is not None:
        text += f" (git {revision.commit}{', modified' if revision.modified else ''})"
    try:
        text += f"; rosbags {version('rosbags')}"
    except PackageNotFoundError:
        pass
    return text


class _BlockStringDumper(yaml.SafeDumper):
    """Multi-line strings as literal blocks: the default double-quoted style escapes their line breaks, and
    rosbags' metadata.yaml emitter (ruamel) folds such an escape apart ("\\n" read back as " n")."""


_BlockStringDumper.add_representer(
    str, lambda dumper, text: dumper.represent_scalar(
        "tag:yaml.org,2002:str", text, style="|" if "\n" in text else None))


def run_info_document(config_yaml: str, software_version_text: str, config_source: str) -> str:
    """The run-info YAML: ``quadpend_run_info`` (format), ``software_version``, ``config_source``,
    ``config_yaml`` (the resolved configuration, verbatim)."""
    return yaml.dump(
        {
            "quadpend_run_info": RUN_INFO_FORMAT,
            "software_version": software_version_text,
            "config_source": config_source,
            "config_yaml": config_yaml,
        },
        Dumper=_BlockStringDumper,
        sort_keys=False,
        allow_unicode=True,
    )


# ------------------------------------------------------------------------------------------ writer


class BagWriter:
    """A new rosbag2/MCAP bag: topics, raw CDR messages with their log times, run info, flushing.

    Parameters
    ----------
    path : path-like
        Bag directory to create; it must not exist (its parent is created if needed).
    config_yaml : str
        The run's resolved configuration (YAML text), stored verbatim.
    software_version_text : str, optional
        Default :func:`software_version`.
    config_source : str
        Where ``config_yaml`` came from (a file path, "parameter", ...), stored alongside.
    start_time_ns : int, optional
        Timestamp of the run-info message (ns; default: now, wall clock).

    Raises
    ------
    BagError
        ``path`` exists, or the bag cannot be created.

    Notes
    -----
    The run-info message is written and flushed in the constructor: a bag killed later holds at least it,
    the schemas and the channels of every topic added before the next flush.
    """

    def __init__(
        self,
        path,
        *,
        config_yaml: str,
        software_version_text: str | None = None,
        config_source: str = "",
        start_time_ns: int | None = None,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f"{self.path} already exists; refusing to overwrite (choose a new bag directory)")
        self.typestore = make_typestore()
        version_text = software_version() if software_version_text is None else software_version_text
        self.run_info_yaml = run_info_document(config_yaml, version_text, config_source)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
        except (WriterError, OSError) as error:
            raise BagError(f"{self.path}: cannot create the bag: {error}") from None
        self._storage = self._writer.storage
        # rosbags internals the flush relies on (pinned rosbags 0.11.9): fail loudly if they change
        if not all(hasattr(self._storage, name) for name in ("close_chunk", "chunk", "chunks", "bio")):
            self._writer.abort()
            raise BagError(
                "this rosbags version's MCAP writer lacks close_chunk/chunk/chunks/bio; "
                "bag_writer needs rosbags 0.11.x"
            )
        self._connections: dict[str, object] = {}
        self._chunks_flushed = 0
        self.closed = False
        self._writer.set_custom_data(CUSTOM_DATA_RUN_INFO, self.run_info_yaml)
        self._writer.set_custom_data(CUSTOM_DATA_VERSION, version_text)
        info = self._add(RUN_INFO_TOPIC, RUN_INFO_TYPE, OFFERED_QOS["latched"])
        message = self.typestore.types[RUN_INFO_TYPE](data=self.run_info_yaml)
        stamp = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self._write(info, stamp, bytes(self.typestore.serialize_cdr(message, RUN_INFO_TYPE)))
        self.flush()

    def _add(self, topic: str, msgtype: str, qos: QosSpec):
        if self.closed:
            raise BagError(f"{self.path}: bag is closed")
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic} added twice")
        if msgtype not in self.typestore.types:
            raise BagError(f"{self.path}: unknown message type {msgtype} for {topic}")
        try:
            connection = self._writer.add_connection(
                topic, msgtype, typestore=self.typestore, offered_qos_profiles=[qos.to_rosbags()]
            )
        except WriterError as error:
            raise BagError(f"{self.path}: cannot add {topic}: {error}") from None
        self._connections[topic] = connection
        return connection

    def add_topic(self, topic: str, msgtype: str, qos: QosSpec):
        """Register ``topic`` (fully qualified) of ``msgtype`` with its publishers' QoS; returns the handle
        :meth:`write` takes."""
        if topic == RUN_INFO_TOPIC:
            raise BagError(f"{self.path}: {RUN_INFO_TOPIC} is reserved for the run information")
        return self._add(topic, msgtype, qos)

    def _write(self, connection, timestamp_ns: int, data: bytes) -> None:
        self._writer.write(connection, timestamp_ns, data)
        if len(self._storage.chunks) != self._chunks_flushed:
            # rosbags closed a full chunk: push it to the OS now, not when the file buffer fills
            self._storage.bio.flush()
            self._chunks_flushed = len(self._storage.chunks)

    def write(self, connection, timestamp_ns: int, data: bytes) -> None:
        """Append one serialized (CDR) message received at ``timestamp_ns`` (the hot path: no decoding)."""
        if self.closed:
            raise BagError(f"{self.path}: bag is closed")
        self._write(connection, timestamp_ns, data)

    def flush(self) -> None:
        """Close the pending chunk (if it holds messages) and hand the file's buffer to the OS.

        After a flush, a killed process leaves a ``.mcap`` readable up to here (no fsync: the data survives a
        process kill, not a power cut).
        """
        if self.closed:
            return
        if self._storage.chunk.msgs:
            self._storage.close_chunk()
        self._storage.bio.flush()
        self._chunks_flushed = len(self._storage.chunks)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic (without the run-info topic)."""
        return {
            topic: self._writer.counts[conn.id]
            for topic, conn in self._connections.items()
            if topic != RUN_INFO_TOPIC
        }

    def close(self) -> None:
        """Write the MCAP summary and footer, then metadata.yaml. Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.close()
        except BaseException as error:
            self._writer.abort()
            if isinstance(error, (WriterError, OSError)):
                raise BagError(f"{self.path}: closing the bag failed: {error}") from None
            raise

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
