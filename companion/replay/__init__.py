"""Replay a recorded flight (or a converted tlog) through a fresh Companion, as fast as the CPU allows.

Reading: :func:`read_recording` accepts only files written by
:mod:`companion.recorder` (the ``companion`` metadata record, see
:mod:`companion.topics`) and reads a truncated file (a crash, SIGKILL, full
disk) up to its last complete chunk.

Replaying: the inbound raw frames (``/mavlink/in``) are decoded with
:func:`companion.link.decode_frames` and fed through a :class:`ReplayLink`
(the same ``drain / send / heartbeat_tick / wait_readable`` interface as
:class:`companion.link.MavlinkLink`) to a new :class:`~companion.core.Companion`
on a simulated clock: loop turn *k* happens at the recorded tick time
``t_k`` after exactly the recorded number of inbound messages, and
``Companion.tick(t_k)`` runs when it is due, as in the live loop. Without
recorded ticks (a converted tlog) a turn follows every distinct receive time
and idle gaps get a turn every 20 ms (the live loop's poll period).

With the recorded graph, target and settings, every outbound frame except
the 1 Hz companion HEARTBEAT equals the recorded one byte for byte, ignoring
the MAVLink sequence number (byte 4 of a v2 frame) and the CRC that covers
it: heartbeats go out on loop turns that are not ticks, so the replay's
sequence numbers are offset from the live ones. With another graph or
settings, :meth:`ReplayResult.summary` says where the plans differ.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import time
from dataclasses import dataclass, field

from companion.link.codec import encode
from companion.link.commands import companion_heartbeat
from companion.link.connection import HEARTBEAT_PERIOD_NS
from companion.link.framing import decode_frames, read_tlog
from companion import messages as M
from companion import topics as T
from companion.core.loop import Companion
from companion.errors import RecordingError
from companion.runner import Observers, RunStats, loop_turn
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D, Pose3D
from cpgplan.query.planner3d import planner_for

IDLE_TURN_NS = 20_000_000  # live loop: wait_readable(min(period, 0.02 s))
HEARTBEAT_ID = 0


# --------------------------------------------------------------------------- reading


@dataclass
class Recording:
    """What a companion MCAP holds. Times are integer ns on the recording's loop clock."""

    path: str
    metadata: dict
    airspace: dict | None
    inbound: list  # (t_ns, raw frame) in receive order
    outbound: list  # (t_ns, raw frame) in send order
    ticks: list  # (t_ns, inbound messages delivered before the tick)
    json: dict  # topic -> list of (t_ns, decoded JSON)
    topics: dict  # topic -> message count
    truncated: bool = False  # the file ended inside a record (crash): read up to the last complete chunk
    problem: str = ""

    @property
    def target(self) -> Pose2D | Pose3D | None:
        t = self.metadata.get("target")
        if not t:
            return None
        e, n, psi, *up_gamma = json.loads(t)
        return Pose3D(e, n, up_gamma[0], psi, up_gamma[1]) if up_gamma else Pose2D(e, n, psi)

    @property
    def settings(self) -> CompanionSettings | None:
        s = self.metadata.get("settings")
        if not s:
            return None
        known = {f.name for f in dataclasses.fields(CompanionSettings)}
        return CompanionSettings(**{k: v for k, v in json.loads(s).items() if k in known})

    def envelopes(self) -> list:
        """Inbound frames decoded exactly as the live link decoded them (undecodable ones dropped)."""
        out = []
        for t_ns, raw in self.inbound:
            for fr in decode_frames(raw).frames:
                out.append(M.Envelope(fr.msg, fr.src_system, fr.src_component, t_ns, fr.raw))
        return out


def _records(f):
    from mcap.stream_reader import StreamReader

    return StreamReader(f, record_size_limit=1 << 30).records


def read_recording(path) -> Recording:
    """Read a companion MCAP (complete or truncated); RecordingError for anything else."""
    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata

    path = str(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise RecordingError(f"cannot open {path}: {e}") from e
    rec = Recording(path, {}, None, [], [], [], {}, {})
    channels: dict[int, str] = {}
    header = None
    with f:
        it = _records(f)
        try:
            for r in it:
                if isinstance(r, Header):
                    header = r
                elif isinstance(r, Metadata):
                    if r.name == T.METADATA_NAME:
                        rec.metadata = dict(r.metadata)
                elif isinstance(r, Attachment):
                    if r.name == T.AIRSPACE_ATTACHMENT:
                        rec.airspace = json.loads(r.data)
                elif not rec.metadata and isinstance(r, (Channel, Message, Chunk, Footer)):
                    raise _foreign(path, header)
                elif isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message):
                    topic = channels.get(r.channel_id, "")
                    rec.topics[topic] = rec.topics.get(topic, 0) + 1
                    if topic == T.RAW_IN.name:
                        rec.inbound.append((r.log_time, r.data))
                    elif topic == T.RAW_OUT.name:
                        rec.outbound.append((r.log_time, r.data))
                    elif topic == T.TICK_T.name:
                        d = json.loads(r.data)
                        rec.ticks.append((int(d["t_ns"]), int(d["received"])))
                    else:
                        rec.json.setdefault(topic, []).append((r.log_time, json.loads(r.data)))
        except InvalidMagic as e:
            raise RecordingError(f"{path} is not an MCAP file ({e}); a tlog must be converted first: "
                                 "companion convert FLIGHT.tlog -o FLIGHT.mcap") from e
        except RecordingError:
            raise
        except (EndOfFile, McapError, struct.error, ValueError, KeyError, RuntimeError, OSError) as e:
            if header is None:
                raise RecordingError(f"{path} is not a readable MCAP file: {type(e).__name__}: {e}") from e
            rec.truncated = True
            rec.problem = f"the file ends inside a record ({type(e).__name__}); read up to the last complete chunk"
    if header is None:
        raise RecordingError(f"{path} is empty: no MCAP header")
    if not rec.metadata:
        raise _foreign(path, header)
    if rec.metadata.get("format") != T.FORMAT:
        raise RecordingError(f"{path} is a companion recording of format {rec.metadata.get('format')!r}; "
                             f"this version reads {T.FORMAT!r}")
    return rec


def _foreign(path: str, header) -> RecordingError:
    what = f"profile {header.profile!r}, written by {header.library!r}" if header is not None else "no header"
    hint = " (a ROS 2 bag: open it in Foxglove or ros2 bag)" if header is not None and header.profile == "ros2" else ""
    return RecordingError(f"{path} is an MCAP file ({what}){hint} but not a companion recording: it has no "
                          f"{T.METADATA_NAME!r} metadata record of format {T.FORMAT}; only files written by the "
                          "companion recorder or `companion convert` can be replayed")


# --------------------------------------------------------------------------- the link


class ReplayLink:
    """A :class:`~companion.link.MavlinkLink` stand-in that reads recorded envelopes.

    :meth:`advance` moves the simulated clock to ``t_ns`` and makes the first
    ``limit`` envelopes available; ``send`` encodes like the live link (MAVLink
    2, our system id, component 191, running sequence number) and keeps the
    frames in :attr:`sent` as ``(t_ns, msg, raw)``.
    """

    def __init__(self, envelopes: list, *, source_system: int = 1,
                 source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER) -> None:
        self._in = envelopes
        self._next = 0
        self._limit = 0
        self.t_ns = 0
        self.source_system = source_system
        self.source_component = source_component
        self._seq = 0
        self._last_heartbeat_ns: int | None = None
        self._heartbeat = companion_heartbeat()
        self.sent: list = []

    def advance(self, t_ns: int, limit: int) -> None:
        self.t_ns = t_ns
        self._limit = max(self._next, min(limit, len(self._in)))

    def drain(self) -> list:
        out = self._in[self._next:self._limit]
        self._next = self._limit
        return out

    def wait_readable(self, timeout_s: float) -> bool:  # never blocks: the clock is simulated
        return self._next < self._limit

    def send(self, msg) -> bytes:
        raw = encode(msg, src_system=self.source_system, src_component=self.source_component, seq=self._seq)
        self._seq = (self._seq + 1) % 256
        self.sent.append((self.t_ns, msg, raw))
        return raw

    def heartbeat_tick(self, t_ns: int | None = None) -> bytes:
        t = self.t_ns if t_ns is None else t_ns
        if self._last_heartbeat_ns is None or t - self._last_heartbeat_ns >= HEARTBEAT_PERIOD_NS:
            self._last_heartbeat_ns = t
            return self.send(self._heartbeat)
        return b""

    @property
    def heartbeat_message(self) -> M.Heartbeat:
        return self._heartbeat

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self._in)


def turns_for(rec: Recording, n_envelopes: int, n_frames_by_record: list[int] | None = None) -> list:
    """Loop turns ``(t_ns, envelopes delivered so far)``: the recorded ticks, else synthesized."""
    if rec.ticks:
        if n_frames_by_record is None:
            return list(rec.ticks)
        # recorded counts are raw records; map to envelope counts (one frame per record in practice)
        cum = [0]
        for k in n_frames_by_record:
            cum.append(cum[-1] + k)
        return [(t, cum[min(n, len(cum) - 1)]) for t, n in rec.ticks]
    turns = []
    times = [t for t, _ in rec.inbound]
    cum = 0
    prev = None
    for i, t in enumerate(times):
        cum += n_frames_by_record[i] if n_frames_by_record else 1
        if prev is not None and t - prev > IDLE_TURN_NS:
            turns.extend((tt, turns[-1][1]) for tt in range(prev + IDLE_TURN_NS, t, IDLE_TURN_NS))
        if i + 1 < len(times) and times[i + 1] == t:
            continue
        turns.append((t, cum))
        prev = t
    return turns


def run_replay(companion: Companion, link: ReplayLink, turns: list, observer=None) -> RunStats:
    """The live loop's turn (deliver, heartbeat, tick when due) at each recorded turn."""
    stats = RunStats()
    n_events = 0
    for t, limit in turns:
        link.advance(t, limit)
        n_events = loop_turn(companion, link, link.drain(), t, observer, stats, n_events)
    return stats


# --------------------------------------------------------------------------- comparing


def normalized(raw: bytes) -> bytes:
    """A frame without its sequence number and CRC (v2: byte 4; v1: byte 2)."""
    if raw[:1] == b"\xfd":
        return raw[:4] + raw[5:-2]
    if raw[:1] == b"\xfe":
        return raw[:2] + raw[3:-2]
    return raw


def _msg_id(raw: bytes) -> int:
    if raw[:1] == b"\xfd" and len(raw) >= 10:
        return raw[7] | raw[8] << 8 | raw[9] << 16
    if raw[:1] == b"\xfe" and len(raw) >= 6:
        return raw[5]
    return -1


def _outputs(frames) -> list:
    return [(t, normalized(raw)) for t, raw in frames if _msg_id(raw) != HEARTBEAT_ID]


@dataclass
class ReplanDiff:
    index: int
    t_ns: int
    recorded_status: str
    replayed_status: str
    recorded_length_m: float | None
    replayed_length_m: float | None

    @property
    def delta_m(self) -> float | None:
        if self.recorded_length_m is None or self.replayed_length_m is None:
            return None
        return self.replayed_length_m - self.recorded_length_m


@dataclass
class ReplayResult:
    """What the replayed companion did, next to what the recording says was done."""

    recording: Recording
    outputs: list  # (t_ns, raw) replayed frames sent, heartbeats included
    events: list  # companion.core.Event
    ticks: int
    sim_s: float  # simulated seconds covered
    wall_s: float
    airspace_changed: bool = False
    recorder_status: object = None
    replans: list = field(default_factory=list)  # replayed replan event data
    recorded_replans: list = field(default_factory=list)

    @property
    def speedup(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")

    @property
    def compared(self) -> tuple[list, list]:
        return _outputs(self.recording.outbound), _outputs(self.outputs)

    @property
    def identical(self) -> bool:
        """Every non-heartbeat frame sent equals the recorded one (time and bytes, sequence ignored)."""
        a, b = self.compared
        return bool(self.recording.outbound) and a == b

    @property
    def first_divergence_ns(self) -> int | None:
        a, b = self.compared
        for x, y in zip(a, b):
            if x != y:
                return min(x[0], y[0])
        if len(a) != len(b):
            return (a[len(b)][0] if len(a) > len(b) else b[len(a)][0])
        return None

    def replan_diffs(self) -> list[ReplanDiff]:
        out = []
        for i, (r, p) in enumerate(zip(self.recorded_replans, self.replans)):
            if r.get("status") != p.get("status") or r.get("length_m") != p.get("length_m") or \
                    r.get("t_ns") != p.get("t_ns"):
                out.append(ReplanDiff(i, p.get("t_ns", 0), r.get("status"), p.get("status"),
                                      r.get("length_m"), p.get("length_m")))
        return out

    def summary(self) -> str:
        rec = self.recording
        t0 = rec.inbound[0][0] if rec.inbound else 0
        lines = [f"replayed {rec.path}: {len(rec.inbound)} messages in, {self.ticks} ticks, "
                 f"{self.sim_s:.1f} s simulated in {self.wall_s:.2f} s ({self.speedup:.0f}x real time)"]
        if rec.truncated:
            lines.append(f"  note: {rec.problem}")
        if self.airspace_changed:
            lines.append("  the graph's airspace differs from the recorded one (hash mismatch)")
        lines.append(f"  replans: recorded {len(self.recorded_replans)}, replayed {len(self.replans)}")
        if not rec.outbound:
            lines.append("  nothing was sent in the recording (a tlog or a passive run): "
                         f"replay sent {len(_outputs(self.outputs))} frames and logged {len(self.events)} events")
            ok = sum(1 for p in self.replans if p.get("status") == "ok")
            lines.append(f"  replayed replans: {ok} ok, {len(self.replans) - ok} failed")
            return "\n".join(lines)
        if self.identical:
            lines.append(f"  outputs identical: {len(self.compared[0])} frames (sequence numbers ignored)")
            return "\n".join(lines)
        fd = self.first_divergence_ns
        lines.append(f"  outputs differ: first divergence at t = {(fd - t0) * 1e-9:.2f} s after the first message"
                     if fd is not None else "  outputs differ")
        diffs = self.replan_diffs()
        lines.append(f"  replans changed: {len(diffs)} of {min(len(self.recorded_replans), len(self.replans))} compared")
        for d in diffs[:10]:
            delta = f"{d.delta_m:+.1f} m" if d.delta_m is not None else "n/a"
            lines.append(f"    #{d.index + 1} at {(d.t_ns - t0) * 1e-9:.2f} s: {d.recorded_status} "
                         f"{_m(d.recorded_length_m)} -> {d.replayed_status} {_m(d.replayed_length_m)} ({delta})")
        if len(diffs) > 10:
            lines.append(f"    ... {len(diffs) - 10} more")
        return "\n".join(lines)


def _m(x) -> str:
    return f"{x:.1f} m" if x is not None else "-"


# --------------------------------------------------------------------------- the entry point


def replay(path, graph, *, target: Pose2D | None = None, settings: CompanionSettings | None = None,
           out=None, recording: Recording | None = None, observer=None) -> ReplayResult:
    """Feed the recorded telemetry of ``path`` to a fresh Companion on ``graph``.

    ``target`` and ``settings`` default to the recorded ones (required for a
    converted tlog, which has none). ``out``: write a new MCAP of the replayed
    run (telemetry in, replayed outputs and events) there.
    """
    rec = recording or read_recording(path)
    target = target or rec.target
    if target is None:
        raise RecordingError(f"{rec.path} records no target pose (a converted tlog?): pass one, "
                             "e.g. --target EAST,NORTH,HEADING_DEG")
    settings = settings or rec.settings or CompanionSettings()
    changed = bool(rec.metadata.get("airspace_hash")) and rec.metadata["airspace_hash"] != graph.airspace.fingerprint()
    envelopes = []
    per_record = []
    for t_ns, raw in rec.inbound:
        frames = decode_frames(raw).frames
        per_record.append(len(frames))
        for fr in frames:
            ours = fr.src_system == settings.target_system and fr.src_component == settings.target_component
            envelopes.append(M.Envelope(fr.msg, fr.src_system, fr.src_component, t_ns, fr.raw, ours))
    turns = turns_for(rec, len(envelopes), per_record)
    extra, observer = observer, None
    if out is not None:
        from companion.recorder import open_recorder

        observer = open_recorder(out, airspace=graph.airspace, target=target, settings=settings, source="replay")
    companion = Companion(planner_for(graph), target, settings)
    link = ReplayLink(envelopes, source_system=settings.system_id)
    t0 = time.perf_counter()
    stats = run_replay(companion, link, turns, Observers(observer, extra))  # extra: e.g. a live view
    wall = time.perf_counter() - t0
    status = observer.close() if observer is not None else None
    sim_s = (turns[-1][0] - turns[0][0]) * 1e-9 if turns else 0.0
    recorded_replans = [d for _, d in rec.json.get(T.REPLAN_T.name, [])]
    replans = [{"t_ns": e.t_ns, **{k: v for k, v in e.data.items()}} for e in companion.events if e.kind == "replan"]
    return ReplayResult(rec, [(t, raw) for t, _, raw in link.sent], list(companion.events), stats.ticks, sim_s, wall,
                        changed, status, replans, recorded_replans)


def convert(tlog, out_mcap, *, airspace=None) -> "ConvertResult":
    """Write the frames of a tlog into a companion MCAP (every frame passes through on ``/mavlink/in``).

    Key messages also get their JSON / Foxglove channels. ``airspace``
    (optional) adds the zones and enables GeoJSON of replanned paths later.
    """
    from companion.recorder import McapRecorder

    rec = McapRecorder(out_mcap, airspace=airspace, source="tlog")
    if airspace is not None:
        rec.record_airspace(0)
    n = 0
    first = last = None
    try:
        records = read_tlog(tlog)
        for t_ns, raw in records:
            for fr in decode_frames(raw).frames:
                rec.record_frame(t_ns, fr.raw, fr.msg, fr.src_system, fr.src_component)
            n += 1
            first = t_ns if first is None else first
            last = t_ns
    except OSError as e:
        rec.close()
        raise RecordingError(f"cannot read {tlog}: {e}") from e
    status = rec.close()
    return ConvertResult(str(tlog), str(out_mcap), n, first, last, status)


@dataclass(frozen=True, slots=True)
class ConvertResult:
    tlog: str
    mcap: str
    frames: int
    first_t_ns: int | None
    last_t_ns: int | None
    status: object  # RecorderStatus

    def __bool__(self) -> bool:
        return bool(self.status)


__all__ = ["RecordingError", "Recording", "ReplayLink", "ReplayResult", "ConvertResult", "read_recording",
           "replay", "run_replay", "convert", "normalized", "turns_for"]
