"""A replay against its recording, and the entry point :func:`replay`.

Frames are compared without their sequence number and CRC (:func:`normalized`) and without the
companion's heartbeats; :class:`ReplayResult` says whether the outputs are identical and, if not,
where they first diverge (times in s after the first message) and how the replans changed (route
lengths in m).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from companion.link.framing import decode_frames
from companion import messages as M
from companion import topics as T
from companion.core.loop import Companion
from companion.core.worker import InlineWorker
from companion.errors import RecordingError
from companion.runner import Observers
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D
from cpgplan.query.planner3d import planner_for
from companion.replay.recording import Recording, read_recording
from companion.replay.run import ReplayLink, run_replay, turns_for


HEARTBEAT_ID = 0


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


def plan_schedule(rec: Recording) -> dict[int, tuple[int, int | None]]:
    """plan_id -> (loop ns it was asked at, loop ns it was taken at, None if never) of each replan the
    recorded flight handed to its worker (the ``plan_asked`` event, and the event that flew or dropped
    it): the replay takes each at the same tick."""
    out = {}
    for _, d in rec.json.get(T.EVENT_T.name, []):
        data = d.get("data") or {}
        if data.get("plan_id") is None or data.get("asked_ns") is None:
            continue
        key = int(data["plan_id"])
        if d.get("kind") == "plan_asked":
            out.setdefault(key, (int(data["asked_ns"]), None))
        else:
            out[key] = (int(data["asked_ns"]), int(d["t_ns"]))
    return out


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
    companion.worker = InlineWorker(plan_schedule(rec))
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
