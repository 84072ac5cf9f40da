"""Read and check quadpend bags (rosbag2 directories with MCAP storage; pure, no rclpy).

- :func:`check_bag`: what a bag holds (topics, types, counts, time range) and whether it was closed cleanly
  (metadata.yaml present and the MCAP ends with its summary and footer). A bag whose recorder was killed
  has neither; its messages are read sequentially up to the last complete chunk and it is reported as
  "not closed cleanly" rather than rejected.
- :func:`read_run`: the per-topic numpy arrays the metrics, figures and animation need (:class:`RunData`).

Closed bags are read with rosbags' AnyReader; unclosed ones with the ``mcap`` package's NonSeekingReader
and ``mcap_ros2`` decoding with the schemas stored in the file. Every problem with the
input is a :class:`~quadpend_sim.errors.BagError` with a one-line message naming the bag and the problem.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from quadpend_sim.bag.writer import CUSTOM_DATA_RUN_INFO, RUN_INFO_TOPIC, QosSpec, cdr_stamp_ns
from quadpend_sim.errors import BagError
from quadpend_sim.settings.schema import MAX_RUN_TICKS

MCAP_MAGIC = b"\x89MCAP0\r\n"
STATE_TYPE = "quadpend_msgs/msg/VehicleState"
#: Topics (relative) read_run needs, and those check_bag requires by default.
RUN_REQUIRED_TOPICS = ("state", "reference")
CHECK_REQUIRED_TOPICS = ("state",)

try:  # the exceptions a parser may raise on a damaged file
    from mcap.exceptions import McapError
    from mcap.reader import FOOTER_SIZE, NonSeekingReader, SeekingReader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError
except ImportError as _error:  # pragma: no cover - both are dependencies of the package
    raise ImportError(f"quadpend_sim.bag needs rosbags, mcap and mcap_ros2: {_error}") from None

# The readers' own errors on a damaged file. Nothing broader: an AttributeError, TypeError or
# AssertionError raised while reading is a bug in this code and must surface as one.
_READ_ERRORS = (AnyReaderError, ReaderError, SerdeError, TypesysError, McapError)
# What the MCAP parsers let through from a damaged or cut file besides their own errors (rosbags 0.11.9: an
# absurd record length overflows its seek; mcap 1.6: a record cut short fails its struct unpack). Caught
# only around the libraries' record iteration, never around this module's own code.
_MCAP_DAMAGE = (OverflowError, struct.error, EOFError)


# ------------------------------------------------------------------------------------------ layout


@dataclass(frozen=True)
class _Layout:
    path: Path
    mcap_path: Path
    has_metadata_yaml: bool
    has_footer: bool
    has_summary: bool


def _layout(bag_dir) -> _Layout:
    """Locate the MCAP file of a bag directory and look at its ends (no parsing of the data section)."""
    path = Path(bag_dir)
    if not path.exists():
        raise BagError(f"{path}: no such bag directory")
    if not path.is_dir():
        raise BagError(
            f"{path}: not a directory (a bag is the directory holding metadata.yaml and the .mcap)"
        )
    metadata = path / "metadata.yaml"
    if metadata.is_file():
        try:
            info = yaml.safe_load(metadata.read_text())["rosbag2_bagfile_information"]
            storage = info["storage_identifier"]
            files = [path / Path(name).name for name in info["relative_file_paths"]]
        except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
            raise BagError(
                f"{path}: unreadable metadata.yaml ({type(error).__name__}: "
                f"{str(error).splitlines()[0] if str(error) else ''})"
            ) from None
        if storage != "mcap":
            raise BagError(f"{path}: storage {storage!r} is not supported (quadpend bags are MCAP)")
        if len(files) != 1:
            raise BagError(f"{path}: {len(files)} storage files; quadpend bags have exactly one")
        mcap_path = files[0]
        if not mcap_path.is_file():
            raise BagError(f"{path}: metadata.yaml names {mcap_path.name}, which is missing")
    else:
        candidates = sorted(path.glob("*.mcap"))
        if not candidates:
            raise BagError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
        if len(candidates) > 1:
            raise BagError(
                f"{path}: {len(candidates)} .mcap files and no metadata.yaml; cannot tell which is the bag"
            )
        mcap_path = candidates[0]
    size = mcap_path.stat().st_size
    if size == 0:
        raise BagError(f"{path}: {mcap_path.name} is empty (0 bytes)")
    with mcap_path.open("rb") as stream:
        head = stream.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise BagError(f"{path}: {mcap_path.name} is not an MCAP file (bad magic {head[:8]!r})")
        has_footer = has_summary = False
        stream.seek(max(size - len(MCAP_MAGIC), 0))
        # a file closed by its writer ends with footer + magic; a killed recorder's ends mid data section
        if size >= 2 * len(MCAP_MAGIC) + FOOTER_SIZE and stream.read() == MCAP_MAGIC:
            stream.seek(0)
            try:
                has_summary = SeekingReader(stream).get_summary() is not None
                has_footer = True
            except McapError:
                pass
    if metadata.is_file() and not has_footer:
        raise BagError(
            f"{path}: {mcap_path.name} is truncated or corrupt: metadata.yaml says the bag was closed, "
            "but the MCAP has no footer"
        )
    return _Layout(path, mcap_path, metadata.is_file(), has_footer, has_summary)


# ----------------------------------------------------------------------------------------- sources


class _ClosedSource:
    """An MCAP with summary and footer, read with rosbags' AnyReader."""

    def __init__(self, layout: _Layout) -> None:
        from rosbags.highlevel import AnyReader

        self.layout = layout
        target = layout.path if layout.has_metadata_yaml else layout.mcap_path
        self._reader = AnyReader([target])
        self._reader.open()
        self.partial_error = None
        self.typestore = self._reader.typestore
        self.topics = {c.topic: c.msgtype for c in self._reader.connections}
        self.qos = {}
        for connection in self._reader.connections:
            profiles = getattr(connection.ext, "offered_qos_profiles", None) or []
            self.qos[connection.topic] = (
                QosSpec(
                    profiles[0].history.name.lower(),
                    profiles[0].depth,
                    profiles[0].reliability.name.lower(),
                    profiles[0].durability.name.lower(),
                )
                if profiles
                else None
            )
        self.counts = {}
        for connection in self._reader.connections:
            self.counts[connection.topic] = self.counts.get(connection.topic, 0) + connection.msgcount
        self.custom_data = self._custom_data()

    def _custom_data(self) -> dict:
        if self.layout.has_metadata_yaml:
            info = yaml.safe_load((self.layout.path / "metadata.yaml").read_text())[
                "rosbag2_bagfile_information"
            ]
            return dict(info.get("custom_data") or {})
        # no metadata.yaml: the same custom_data sits in the MCAP's "rosbag2" metadata record
        from mcap.reader import make_reader

        with self.layout.mcap_path.open("rb") as stream:
            for record in make_reader(stream).iter_metadata():
                if record.name == "rosbag2" and "serialized_metadata" in record.metadata:
                    info = yaml.safe_load(record.metadata["serialized_metadata"]) or {}
                    return dict(info.get("custom_data") or {})
        return {}

    def messages(self, topics=None) -> Iterator[tuple[str, int, bytes]]:
        connections = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not connections:
            return
        try:
            for connection, timestamp, data in self._reader.messages(connections=connections):
                yield connection.topic, timestamp, data
        except _MCAP_DAMAGE as error:
            raise BagError(f"{self.layout.path}: corrupt bag ({self.layout.mcap_path.name}): "
                           f"{type(error).__name__}: {error}") from None

    def decode(self, topic: str, data: bytes):
        return self.typestore.deserialize_cdr(data, self.topics[topic])

    def close(self) -> None:
        self._reader.close()


class _PartialSource:
    """An MCAP without summary/footer (recorder killed): the ``mcap`` package's NonSeekingReader reads it
    from the start up to the last complete record, and ``mcap_ros2`` decodes the messages with the schemas
    stored in the file. Only topics with at least one readable message are listed."""

    def __init__(self, layout: _Layout) -> None:
        self.layout = layout
        self.custom_data = {}
        self._decoders = DecoderFactory()
        self._schemas: dict[str, object] = {}  # topic -> mcap Schema record
        self._messages: list[tuple[int, str, bytes]] = []
        self.partial_error = "ends without MCAP summary/footer"
        self.topics: dict[str, str] = {}
        self.qos: dict[str, QosSpec | None] = {}
        with layout.mcap_path.open("rb") as stream:
            reader = NonSeekingReader(stream, record_size_limit=1 << 30)
            try:
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    if channel.topic not in self.topics and schema is not None:
                        self.topics[channel.topic] = schema.name
                        self._schemas[channel.topic] = schema
                        offered = channel.metadata.get("offered_qos_profiles")
                        self.qos[channel.topic] = _qos_from_metadata(offered)
                    if channel.topic in self.topics:  # a channel without a schema holds no ROS message
                        self._messages.append((message.log_time, channel.topic, message.data))
            except (McapError, *_MCAP_DAMAGE) as error:
                reason = f"{type(error).__name__}{': ' + str(error) if str(error) else ''}"
                self.partial_error = (
                    f"readable up to byte {stream.tell()} of {layout.mcap_path.stat().st_size} ({reason})"
                )
        self._messages.sort(key=lambda item: item[0])
        self.counts = {topic: 0 for topic in self.topics}
        for _, topic, _ in self._messages:
            self.counts[topic] += 1

    def messages(self, topics=None) -> Iterator[tuple[str, int, bytes]]:
        for timestamp, topic, data in self._messages:
            if topics is None or topic in topics:
                yield topic, timestamp, data

    def decode(self, topic: str, data: bytes):
        decoder = self._decoders.decoder_for("cdr", self._schemas[topic])
        if decoder is None:
            raise BagError(f"{self.layout.path}: {topic} is not stored as ROS 2 CDR with a ros2msg schema")
        return decoder(data)

    def close(self) -> None:
        self._messages = []


def _qos_from_metadata(text: str | None) -> QosSpec | None:
    """The first profile of an MCAP channel's ``offered_qos_profiles`` (rosbag2 v9 YAML), if readable."""
    try:
        first = (yaml.safe_load(text) or [None])[0] if text else None
        return QosSpec(
            str(first["history"]), int(first["depth"]), str(first["reliability"]), str(first["durability"])
        )
    except (yaml.YAMLError, TypeError, KeyError, IndexError, ValueError):
        return None


@contextlib.contextmanager
def _open_source(bag_dir):
    layout = _layout(bag_dir)
    try:
        source = _ClosedSource(layout) if layout.has_summary else _PartialSource(layout)
    except BagError:
        raise
    except _READ_ERRORS as error:
        raise BagError(
            f"{layout.path}: corrupt bag: {type(error).__name__}: "
            f"{str(error).splitlines()[0] if str(error) else 'unreadable'}"
        ) from None
    try:
        yield source
    except BagError:
        raise
    except _READ_ERRORS as error:
        raise BagError(
            f"{layout.path}: corrupt bag ({layout.mcap_path.name}): {type(error).__name__}: "
            f"{str(error).splitlines()[0] if str(error) else 'unreadable'}"
        ) from None
    finally:
        with contextlib.suppress(Exception):
            source.close()


def _namespace(path: Path, topics: dict[str, str], namespace: str | None) -> str:
    """The namespace prefix ('/' or '/ns/') of the run: where its VehicleState ``state`` topic lives."""
    if namespace is not None:
        prefix = "/" + namespace.strip("/") + "/" if namespace.strip("/") else "/"
        if topics.get(prefix + "state") != STATE_TYPE:
            raise BagError(f"{path}: no {STATE_TYPE} topic {prefix}state in the bag")
        return prefix
    prefixes = _run_prefixes(topics)
    if not prefixes:
        raise BagError(
            f"{path}: bag without the run topics: no {STATE_TYPE} 'state' topic "
            f"(topics: {', '.join(sorted(topics)) or 'none'})"
        )
    if len(prefixes) > 1:
        raise BagError(
            f"{path}: several runs in one bag (namespaces {', '.join(prefixes)}); pass a namespace"
        )
    return prefixes[0]


def _run_prefixes(topics: dict[str, str]) -> list[str]:
    """The namespace prefixes of the bag's VehicleState ``state`` topics (one per run)."""
    return sorted(name[: -len("state")] for name, msgtype in topics.items()
                  if msgtype == STATE_TYPE and name.endswith("/state"))


def _full_name(prefix: str, relative: str) -> str:
    return relative if relative.startswith("/") else prefix + relative


# ------------------------------------------------------------------------------------------ report


@dataclass(frozen=True)
class TopicReport:
    name: str
    msgtype: str
    count: int


#: the types of the streams that carry every tick from tick 0 in any run (sim_node's states, trajectory_node's
#: answer to each); in realtime the controllers' outputs may begin a tick or two later, by design
TICK_STREAM_TYPES = frozenset({"quadpend_msgs/msg/VehicleState", "quadpend_msgs/msg/TrajectoryReference",
                               "quadpend_msgs/msg/ReferenceHorizon"})


@dataclass(frozen=True)
class BagReport:
    """What :func:`check_bag` found. Times are the bag's log times (ns): header stamps in lockstep, receive times
    in realtime (docs/recording.md)."""

    path: Path
    mcap_path: Path
    size_bytes: int
    has_metadata_yaml: bool
    has_summary: bool
    closed_cleanly: bool
    topics: tuple[TopicReport, ...]
    message_count: int
    start_ns: int
    end_ns: int
    namespace: str | None  # the run's namespace prefix; None if the bag has no run ``state`` topic
    run_info_present: bool
    software_version: str | None
    problem: str | None
    #: the earliest header stamp (s) of each topic of :data:`TICK_STREAM_TYPES` (state, reference...)
    stream_start_s: dict[str, float] = field(default_factory=dict)

    @property
    def late_streams(self) -> dict[str, float]:
        """The stream topics whose first message is later than the earliest stream's: the recording missed the
        run's first ticks on them (a recorder started after tick 0 by hand, outside sim_node's start gate)."""
        if not self.stream_start_s:
            return {}
        first = min(self.stream_start_s.values())
        return {topic: start for topic, start in self.stream_start_s.items() if start > first}

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def counts(self) -> dict[str, int]:
        return {t.name: t.count for t in self.topics}

    def format(self) -> str:
        """Human-readable multi-line summary (what ``quadpend bag check`` prints)."""
        if self.closed_cleanly:
            state = "closed cleanly (metadata.yaml, MCAP summary and footer present)"
        else:
            missing = [
                name
                for name, ok in (
                    ("metadata.yaml", self.has_metadata_yaml),
                    ("MCAP summary/footer", self.has_summary),
                )
                if not ok
            ]
            state = f"NOT closed cleanly (missing: {', '.join(missing)})"
            if self.problem:
                state += f"; {self.problem}"
        width = max(len(t.name) for t in self.topics)
        type_width = max(len(t.msgtype) for t in self.topics)
        lines = [
            f"bag:        {self.path} ({self.mcap_path.name}, {self.size_bytes / 1e6:.2f} MB)",
            f"state:      {state}",
            f"messages:   {self.message_count} in {self.duration_s:.3f} s "
            f"(log time {self.start_ns * 1e-9:.3f} .. {self.end_ns * 1e-9:.3f} s)",
            f"namespace:  {self.namespace or '(no run state topic)'}",
            f"run info:   {'present' if self.run_info_present else 'missing'}"
            + (f" (software: {self.software_version})" if self.software_version else ""),
            "topics:",
        ]
        lines += [f"  {t.name:<{width}}  {t.msgtype:<{type_width}}  {t.count:>7d}" for t in self.topics]
        if self.late_streams:
            lines.append(f"warning:    {self.late_streams_text()}")
        return "\n".join(lines)

    def late_streams_text(self) -> str:
        first = min(self.stream_start_s.values())
        late = ", ".join(f"{topic} from {start:.3f} s" for topic, start in sorted(self.late_streams.items()))
        return (f"the recording missed the first ticks of some streams ({late}; the others from {first:.3f} s): "
                "a recorder started by hand after tick 0 needs its place in sim_node's start_gate")


def check_bag(bag_dir, required_topics=CHECK_REQUIRED_TOPICS) -> BagReport:
    """Check a bag: layout, readability of every message, topics and counts, clean close.

    Parameters
    ----------
    bag_dir : path-like
        The bag directory.
    required_topics : sequence of str
        Topics (relative to the run's namespace) that must hold at least one message.

    Raises
    ------
    BagError
        Missing path, not a bag, not MCAP, empty file, truncated (metadata.yaml present but no footer),
        corrupt data, summary counts that disagree with the messages, no messages, or a required topic
        without messages.
    """
    with _open_source(bag_dir) as source:
        layout = source.layout
        seen: dict[str, int] = {}
        start, end = None, None
        streams = {topic: msgtype for topic, msgtype in source.topics.items() if msgtype in TICK_STREAM_TYPES}
        stream_start: dict[str, int] = {}
        for topic, timestamp, data in source.messages():
            seen[topic] = seen.get(topic, 0) + 1
            start = timestamp if start is None or timestamp < start else start
            end = timestamp if end is None or timestamp > end else end
            if topic in streams:
                stamp = cdr_stamp_ns(data, streams[topic])
                if stamp is not None and stamp < stream_start.get(topic, stamp + 1):
                    stream_start[topic] = stamp
        for topic, count in source.counts.items():
            if isinstance(source, _ClosedSource) and seen.get(topic, 0) != count:
                raise BagError(
                    f"{layout.path}: corrupt bag: the summary lists {count} messages on {topic}, "
                    f"{seen.get(topic, 0)} are readable"
                )
        run_info = _run_info(source)
        topics_info = dict(source.topics)
    if sum(count for topic, count in seen.items() if topic != RUN_INFO_TOPIC) == 0:
        raise BagError(
            f"{layout.path}: empty bag: no messages"
            + (" besides the run info" if seen.get(RUN_INFO_TOPIC) else "")
        )
    required_topics = tuple(required_topics)
    prefix = None  # not a quadpend run: nothing required, or only other topics (an open-loop re-evaluation's)
    if _run_prefixes(topics_info) or "state" in required_topics:
        try:
            prefix = _namespace(layout.path, topics_info, None)
        except BagError:
            if required_topics:
                raise
    for relative in required_topics:
        name = _full_name(prefix or "/", relative)
        if not seen.get(name):
            raise BagError(f"{layout.path}: bag without the expected topic {name} (no messages on it)")
    topics = tuple(TopicReport(name, topics_info[name], seen.get(name, 0)) for name in sorted(topics_info))
    return BagReport(
        path=layout.path,
        mcap_path=layout.mcap_path,
        size_bytes=layout.mcap_path.stat().st_size,
        has_metadata_yaml=layout.has_metadata_yaml,
        has_summary=layout.has_summary,
        closed_cleanly=layout.has_metadata_yaml and layout.has_summary,
        topics=topics,
        message_count=sum(seen.values()),
        start_ns=int(start),
        end_ns=int(end),
        namespace=prefix,
        run_info_present=run_info is not None,
        software_version=run_info.get("software_version") if run_info else None,
        problem=source.partial_error,
        stream_start_s={topic: stamp * 1e-9 for topic, stamp in stream_start.items()},
    )


# --------------------------------------------------------------------------------------- run data


def _run_info(source) -> dict | None:
    """The run-info document: custom_data when the bag was closed, else the run-info topic."""
    text = source.custom_data.get(CUSTOM_DATA_RUN_INFO)
    if text is None and RUN_INFO_TOPIC in source.topics:
        for _, _, data in source.messages({RUN_INFO_TOPIC}):
            text = source.decode(RUN_INFO_TOPIC, data).data
            break
    if text is None:
        return None
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError:
        return None
    return document if isinstance(document, dict) else None


@dataclass(frozen=True)
class TickSeries:
    """The columns every series has: one row per message, in bag order (n rows)."""

    receive_time_s: np.ndarray  # (n,) bag timestamp (s)
    stamp_s: np.ndarray  # (n,) header stamp = tick * tick_s (s)
    tick: np.ndarray  # (n,) int64


@dataclass(frozen=True)
class StateSeries(TickSeries):
    """VehicleState messages (``state``)."""

    state: np.ndarray  # (n, 16) layout of docs/architecture.md
    mass1_position_m: np.ndarray  # (n, 3)
    mass2_position_m: np.ndarray  # (n, 3)
    link1_force_on_quad_n: np.ndarray  # (n, 3) force of link 1 on the quadrotor
    link2_force_on_mass2_n: np.ndarray  # (n, 3)
    tension_n: np.ndarray  # (n, 2) T1, T2
    applied_inputs: np.ndarray  # (n, 4) U1..U4 after saturation
    rotor_speeds_sq: np.ndarray  # (n, 4)
    saturated: np.ndarray  # (n,) bool

    @property
    def link1_force_on_mass1_n(self) -> np.ndarray:
        """(n, 3) force of link 1 on m1 = minus that on the quadrotor (the paper's Fig. 9 T1, ~ +6 N in z)."""
        return -self.link1_force_on_quad_n


@dataclass(frozen=True)
class ReferenceSeries(TickSeries):
    time_s: np.ndarray  # trajectory time of the point (s)
    position_m: np.ndarray  # (n, 3)
    velocity_m_s: np.ndarray  # (n, 3)
    acceleration_m_s2: np.ndarray  # (n, 3)


@dataclass(frozen=True)
class SetpointSeries(TickSeries):
    thrust_n: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray
    has_z_reference: np.ndarray  # bool
    z_ref_m: np.ndarray


@dataclass(frozen=True)
class InputSeries(TickSeries):
    inputs: np.ndarray  # (n, 4) U1..U4 commanded (before saturation)
    rotor_speeds_sq: np.ndarray  # (n, 4)


@dataclass(frozen=True)
class MpcSeries(TickSeries):
    """MpcDiagnostics messages (one per solve); N = horizon steps (0 when there are none)."""

    solve_time_s: np.ndarray
    step_time_s: np.ndarray
    status_code: np.ndarray  # int
    iterations: np.ndarray  # int
    cost: np.ndarray
    used_fallback: np.ndarray  # bool
    failures: np.ndarray  # int, cumulative
    estimator_nis: np.ndarray
    estimated_state: np.ndarray  # (n, 8)
    predicted_states: np.ndarray  # (n, N + 1, 8)
    planned_inputs: np.ndarray  # (n, N, 3)


@dataclass(frozen=True)
class RunData:
    """One recorded run (:func:`read_run`)."""

    path: Path
    closed_cleanly: bool
    namespace: str
    counts: dict[str, int]  # messages per topic (fully qualified names)
    run_info: dict | None  # the run-info document (software_version, config_source, config_yaml)
    state: StateSeries
    reference: ReferenceSeries
    setpoint: SetpointSeries
    inputs: InputSeries
    mpc: MpcSeries
    planned_path_m: np.ndarray | None  # (m, 3) last planned_path message, None if not recorded
    #: per topic, the messages left out of the series: a tick beyond any run (from outside it, _without_stray_ticks)
    stray_messages: dict[str, int] = field(default_factory=dict)

    @property
    def config_yaml(self) -> str | None:
        return self.run_info.get("config_yaml") if self.run_info else None

    @property
    def software_version(self) -> str | None:
        return self.run_info.get("software_version") if self.run_info else None

    @property
    def has_mpc(self) -> bool:
        return self.mpc.tick.size > 0


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _xyz(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


# One decoder per series: message -> {column: value}; the columns are the fields of the series dataclass
# after ``receive_time_s``, each with its dtype and trailing shape.


def _state_row(m) -> dict:
    state = (
        *_xyz(m.position),
        *_xyz(m.attitude),
        m.pendulum_angles[0],
        m.pendulum_angles[1],
        *_xyz(m.velocity),
        *_xyz(m.body_rates),
        m.pendulum_rates[0],
        m.pendulum_rates[1],
    )
    return {
        "stamp_s": _stamp(m.header),
        "tick": m.tick,
        "state": state,
        "mass1_position_m": _xyz(m.mass1_position),
        "mass2_position_m": _xyz(m.mass2_position),
        "link1_force_on_quad_n": _xyz(m.link1_force_on_quadrotor),
        "link2_force_on_mass2_n": _xyz(m.link2_force_on_mass2),
        "tension_n": (m.tension1_n, m.tension2_n),
        "applied_inputs": tuple(m.applied_inputs),
        "rotor_speeds_sq": tuple(m.rotor_speeds_sq),
        "saturated": bool(m.thrust_saturated),
    }


def _reference_row(m) -> dict:
    p = m.point
    return {"stamp_s": _stamp(m.header), "tick": m.tick, "time_s": p.time_s, "position_m": _xyz(p.position),
            "velocity_m_s": _xyz(p.velocity), "acceleration_m_s2": _xyz(p.acceleration)}


def _setpoint_row(m) -> dict:
    return {"stamp_s": _stamp(m.header), "tick": m.tick, "thrust_n": m.thrust_n, "roll_rad": m.roll_rad,
            "pitch_rad": m.pitch_rad, "yaw_rad": m.yaw_rad, "has_z_reference": bool(m.has_z_reference),
            "z_ref_m": m.z_ref_m}


def _inputs_row(m) -> dict:
    return {"stamp_s": _stamp(m.header), "tick": m.tick,
            "inputs": (m.thrust_n, m.roll_torque_n_m, m.pitch_torque_n_m, m.yaw_torque_n_m),
            "rotor_speeds_sq": tuple(m.rotor_speeds_sq)}


def _mpc_row(m) -> dict:
    return {
        "stamp_s": _stamp(m.header),
        "tick": m.tick,
        "solve_time_s": m.solve_time_s,
        "step_time_s": m.step_time_s,
        "status_code": m.solver_status_code,
        "iterations": m.iterations,
        "cost": m.cost,
        "used_fallback": bool(m.used_fallback),
        "failures": m.failures,
        "estimator_nis": m.estimator_nis,
        "estimated_state": tuple(m.estimated_state),
        "horizon_steps": int(m.horizon_steps),
        "predicted_states": np.asarray(m.predicted_states, dtype=float),
        "planned_inputs": np.asarray(m.planned_inputs, dtype=float),
    }


_SCALAR, _INT, _BOOL = (float, ()), (np.int64, ()), (bool, ())
_STATE_COLUMNS = {
    "stamp_s": _SCALAR, "tick": _INT, "state": (float, (16,)), "mass1_position_m": (float, (3,)),
    "mass2_position_m": (float, (3,)), "link1_force_on_quad_n": (float, (3,)),
    "link2_force_on_mass2_n": (float, (3,)), "tension_n": (float, (2,)), "applied_inputs": (float, (4,)),
    "rotor_speeds_sq": (float, (4,)), "saturated": _BOOL,
}
_REFERENCE_COLUMNS = {"stamp_s": _SCALAR, "tick": _INT, "time_s": _SCALAR, "position_m": (float, (3,)),
                      "velocity_m_s": (float, (3,)), "acceleration_m_s2": (float, (3,))}
_SETPOINT_COLUMNS = {"stamp_s": _SCALAR, "tick": _INT, "thrust_n": _SCALAR, "roll_rad": _SCALAR,
                     "pitch_rad": _SCALAR, "yaw_rad": _SCALAR, "has_z_reference": _BOOL, "z_ref_m": _SCALAR}
_INPUT_COLUMNS = {"stamp_s": _SCALAR, "tick": _INT, "inputs": (float, (4,)), "rotor_speeds_sq": (float, (4,))}
_MPC_COLUMNS = {"stamp_s": _SCALAR, "tick": _INT, "solve_time_s": _SCALAR, "step_time_s": _SCALAR,
                "status_code": _INT, "iterations": _INT, "cost": _SCALAR, "used_fallback": _BOOL,
                "failures": _INT, "estimator_nis": _SCALAR, "estimated_state": (float, (8,))}


def _without_stray_ticks(times: list[float], rows: list[dict]) -> tuple[list[float], list[dict], int]:
    """The rows (and their times) whose tick a run can have, and how many were left out: a message from outside
    the run (a stray ``ros2 topic pub``, which the nodes rejected) has a tick beyond ``MAX_RUN_TICKS``, up to the
    uint64 field's 2⁶⁴ − 1, which the int64 columns cannot hold."""
    kept = [i for i, row in enumerate(rows) if 0 <= row["tick"] <= MAX_RUN_TICKS]
    if len(kept) == len(rows):
        return times, rows, 0
    return [times[i] for i in kept], [rows[i] for i in kept], len(rows) - len(kept)


def _columns(times: list[float], rows: list[dict], spec: dict) -> dict[str, np.ndarray]:
    """``receive_time_s`` and one array per column of ``spec`` from the decoded rows."""
    out = {"receive_time_s": np.asarray(times, dtype=float)}
    for name, (dtype, shape) in spec.items():
        if rows:
            out[name] = np.asarray([row[name] for row in rows], dtype=dtype).reshape((len(rows), *shape))
        else:
            out[name] = np.zeros((0, *shape), dtype=dtype)
    return out


def _mpc_series(path: Path, times: list[float], rows: list[dict]) -> MpcSeries:
    steps = {row["horizon_steps"] for row in rows}
    if len(steps) > 1:
        raise BagError(f"{path}: mpc/diagnostics changes its horizon within the run ({sorted(steps)})")
    n = steps.pop() if steps else 0
    predicted = np.zeros((len(rows), n + 1 if rows else 0, 8))
    planned = np.zeros((len(rows), n, 3))
    for i, row in enumerate(rows):
        if row["predicted_states"].size != (n + 1) * 8 or row["planned_inputs"].size != n * 3:
            raise BagError(
                f"{path}: mpc/diagnostics tick {row['tick']}: predicted_states has "
                f"{row['predicted_states'].size} values, planned_inputs {row['planned_inputs'].size}; "
                f"expected {(n + 1) * 8} and {n * 3} for N = {n}"
            )
        predicted[i] = row["predicted_states"].reshape(n + 1, 8)
        planned[i] = row["planned_inputs"].reshape(n, 3)
    columns = _columns(times, rows, _MPC_COLUMNS)
    return MpcSeries(**columns, predicted_states=predicted, planned_inputs=planned)


def read_run(bag_dir, namespace: str | None = None) -> RunData:
    """Read a recorded run into numpy arrays (:class:`RunData`).

    Parameters
    ----------
    bag_dir : path-like
        The bag directory. A bag that was not closed cleanly is read up to its last complete chunk.
    namespace : str, optional
        The run's namespace; by default the one of the bag's only VehicleState ``state`` topic.

    Raises
    ------
    BagError
        Every :func:`check_bag` layout problem, a bag without a ``state`` or ``reference`` message, or
        messages that do not decode.
    """
    decoders = {
        "state": _state_row,
        "reference": _reference_row,
        "attitude_setpoint": _setpoint_row,
        "control_inputs": _inputs_row,
        "mpc/diagnostics": _mpc_row,
    }
    with _open_source(bag_dir) as source:
        layout = source.layout
        prefix = _namespace(layout.path, source.topics, namespace)
        names = {_full_name(prefix, relative): relative for relative in decoders}
        planned_name = _full_name(prefix, "planned_path")
        times: dict[str, list[float]] = {relative: [] for relative in decoders}
        rows: dict[str, list[dict]] = {relative: [] for relative in decoders}
        planned = None
        wanted = {name for name in names if name in source.topics}
        if planned_name in source.topics:
            wanted.add(planned_name)
        for topic, timestamp, data in source.messages(wanted):
            msg = source.decode(topic, data)
            if topic == planned_name:
                planned = np.array([_xyz(p.pose.position) for p in msg.poses], dtype=float).reshape(-1, 3)
                continue
            relative = names[topic]
            times[relative].append(timestamp * 1e-9)
            rows[relative].append(decoders[relative](msg))
        run_info = _run_info(source)
        counts = dict(source.counts)
        closed = layout.has_metadata_yaml and layout.has_summary
    if not any(count for topic, count in counts.items() if topic != RUN_INFO_TOPIC):
        raise BagError(
            f"{layout.path}: empty bag: no messages"
            + (" besides the run info" if counts.get(RUN_INFO_TOPIC) else "")
        )
    stray: dict[str, int] = {}
    for relative in rows:
        times[relative], rows[relative], left_out = _without_stray_ticks(times[relative], rows[relative])
        if left_out:
            stray[_full_name(prefix, relative)] = left_out
    for relative in RUN_REQUIRED_TOPICS:
        if not rows[relative]:
            raise BagError(
                f"{layout.path}: bag without the expected topic {_full_name(prefix, relative)} "
                "(no messages on it)"
            )
    return RunData(
        path=layout.path,
        closed_cleanly=closed,
        namespace=prefix,
        counts=counts,
        run_info=run_info,
        state=StateSeries(**_columns(times["state"], rows["state"], _STATE_COLUMNS)),
        reference=ReferenceSeries(**_columns(times["reference"], rows["reference"], _REFERENCE_COLUMNS)),
        setpoint=SetpointSeries(
            **_columns(times["attitude_setpoint"], rows["attitude_setpoint"], _SETPOINT_COLUMNS)
        ),
        inputs=InputSeries(**_columns(times["control_inputs"], rows["control_inputs"], _INPUT_COLUMNS)),
        mpc=_mpc_series(layout.path, times["mpc/diagnostics"], rows["mpc/diagnostics"]),
        planned_path_m=planned,
        stray_messages=stray,
    )


# --------------------------------------------------------------------------------------- raw access


@dataclass(frozen=True)
class RawTopic:
    name: str
    msgtype: str
    qos: QosSpec | None  # the first offered QoS profile stored with the topic
    count: int


@dataclass(frozen=True)
class RawBag:
    """Undecoded messages of a bag, ordered by log time (for replay)."""

    path: Path
    closed_cleanly: bool
    namespace: str | None  # the run's namespace prefix, None if the bag has no run ``state`` topic
    topics: dict[str, RawTopic]
    messages: list[tuple[int, str, bytes]]  # (timestamp_ns, topic, CDR bytes)


def read_raw(bag_dir, topics=None) -> RawBag:
    """Every message of ``topics`` (fully qualified names; None = all) as CDR bytes, in timestamp order.

    Raises
    ------
    BagError
        A layout problem (as :func:`check_bag`), a damaged file, or a name in ``topics`` the bag lacks.
    """
    with _open_source(bag_dir) as source:
        layout = source.layout
        if topics is not None:
            missing = sorted(set(topics) - set(source.topics))
            if missing:
                raise BagError(
                    f"{layout.path}: no topic {missing[0]} in the bag (topics: "
                    f"{', '.join(sorted(source.topics))})"
                )
        wanted = set(source.topics) if topics is None else set(topics)
        messages = [(timestamp, topic, bytes(data)) for topic, timestamp, data in source.messages(wanted)]
        counts = dict(source.counts)
        info = {
            name: RawTopic(name, source.topics[name], source.qos.get(name), counts.get(name, 0))
            for name in sorted(wanted)
        }
        try:
            prefix = _namespace(layout.path, source.topics, None)
        except BagError:
            prefix = None
    messages.sort(key=lambda item: item[0])
    return RawBag(layout.path, layout.has_metadata_yaml and layout.has_summary, prefix, info, messages)
