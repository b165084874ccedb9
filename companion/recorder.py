"""An :class:`~companion.runner.Observer` that writes one MCAP file per run.

Topics and schemas: :mod:`companion.topics`. Raw frames in and out are the
source of truth for :mod:`companion.replay`; the JSON channels are for people
and for Foxglove (Map and 3D panels).

Crash safety: the open chunk is closed and the file flushed to the OS at
least every ``flush_period_s`` of wall time (checked on every call; the loop
calls the recorder at ≥ 1 Hz through its heartbeat) and whenever a chunk
exceeds ``chunk_size`` bytes. After SIGKILL every closed chunk is readable
(:func:`companion.replay.read_recording` reads truncated files); only the
last ``flush_period_s`` is lost. The file is not fsync'ed: a power cut may lose
what the OS had not written yet.

Never raises into the control loop: an unwritable path, a full disk or any
other failure is logged once as a warning, recording stops, and
:attr:`McapRecorder.status` (also returned by :meth:`close`) says why.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

from companion import messages as M
from companion import topics as T

log = logging.getLogger("companion.recorder")

_SETPOINT_TYPES = (M.SetPositionTargetLocalNed, M.SetPositionTargetGlobalInt)


@dataclass(frozen=True, slots=True)
class RecorderStatus:
    """Outcome of a recording; truthy when everything went to disk."""

    path: str
    ok: bool
    error: str = ""  # what went wrong and what to do
    messages: int = 0  # messages handed to the MCAP writer
    closed: bool = False

    def __bool__(self) -> bool:
        return self.ok


def _compression(name: str):
    from mcap.writer import CompressionType

    if name == "lz4":
        try:
            import lz4.frame  # noqa: F401
            return CompressionType.LZ4
        except ImportError:
            log.warning("lz4 is not installed (pip install lz4): recording uncompressed")
            return CompressionType.NONE
    if name == "zstd":
        try:
            import zstandard  # noqa: F401
            return CompressionType.ZSTD
        except ImportError:
            log.warning("zstandard is not installed (pip install zstandard): recording uncompressed")
            return CompressionType.NONE
    return CompressionType.NONE


class TopicPublisher:
    """An :class:`~companion.runner.Observer` that turns a run into the messages of
    :mod:`companion.topics`; subclasses say where they go (:meth:`_put`): an MCAP file
    (:class:`McapRecorder`), a live Foxglove server (:mod:`companion.live`). One place
    decides what goes on which channel, so a file and a live view cannot differ."""

    def __init__(self, airspace=None, settings=None, altitude_m: float | None = None) -> None:
        self._airspace = getattr(airspace, "base", airspace)  # the plan view (GeoJSON, rings)
        self._airspace3d = airspace if hasattr(airspace, "bands") else None  # zones drawn at their bands too
        self._origin = airspace.origin if airspace is not None else None
        self._alt = altitude_m if altitude_m is not None else (getattr(settings, "altitude_m", None) or 0.0)
        self._received = 0

    def _put(self, topic: T.Topic, t_ns: int, data: bytes) -> None:
        raise NotImplementedError

    def _guard(self, fn, *args) -> None:
        raise NotImplementedError

    def _json(self, topic: T.Topic, t_ns: int, obj) -> None:
        self._put(topic, t_ns, T.dumps(obj))

    # -- Observer ------------------------------------------------------------------------
    def on_received(self, env: M.Envelope) -> None:
        self._received += 1
        self._guard(self._record_message, "in", env.msg, env.raw, env.t_ns, env.src_system, env.src_component)

    def on_sent(self, msg, raw: bytes, t_ns: int) -> None:
        if raw:  # b"": the link could not send it, nothing went on the wire
            self._guard(self._record_message, "out", msg, raw, t_ns, None, None)

    def on_event(self, event) -> None:
        self._guard(self._record_event, event)

    def on_tick(self, t_ns: int) -> None:
        """Called by the runner right before ``Companion.tick(t_ns)``."""
        self._guard(self._json, T.TICK_T, t_ns, {"t_ns": int(t_ns), "received": self._received})

    def record_frame(self, t_ns: int, raw: bytes, msg, src_system: int, src_component: int) -> None:
        """An inbound frame that did not come through a live link (tlog import)."""
        self._received += 1
        self._guard(self._record_message, "in", msg, raw, t_ns, src_system, src_component)

    def record_airspace(self, t_ns: int = 0) -> None:
        """Write the airspace (GeoJSON + SceneUpdate) at ``t_ns``; done by the runner helpers at start."""
        if self._airspace is not None:
            self._guard(self._record_airspace, t_ns)

    # -- what goes on which channel --------------------------------------------------------
    def _record_message(self, direction: str, msg, raw: bytes, t_ns: int, src_sys, src_comp) -> None:
        if raw:
            self._put(T.RAW_IN if direction == "in" else T.RAW_OUT, t_ns, bytes(raw))
        if src_sys is None and len(raw) >= 10 and raw[0] == 0xFD:
            src_sys, src_comp = raw[5], raw[6]
        elif src_sys is None and len(raw) >= 6 and raw[0] == 0xFE:
            src_sys, src_comp = raw[3], raw[4]
        head = {"t_ns": int(t_ns), "direction": direction, "src_system": src_sys or 0,
                "src_component": src_comp or 0}
        if isinstance(msg, M.GlobalPositionInt):
            self._json(T.POSITION_T, t_ns, {**head, "name": "GLOBAL_POSITION_INT", **dataclasses.asdict(msg)})
            self._json(T.FIX_T, t_ns, {
                "timestamp": T.foxglove_time(t_ns), "frame_id": "vehicle",
                "latitude": msg.lat * 1e-7, "longitude": msg.lon * 1e-7, "altitude": msg.alt * 1e-3,
                "position_covariance": [0.0] * 9, "position_covariance_type": 0})
        elif isinstance(msg, M.Heartbeat):
            self._json(T.HEARTBEAT_T, t_ns, {**head, "name": "HEARTBEAT", **dataclasses.asdict(msg)})
        elif isinstance(msg, M.StatusText):
            self._json(T.STATUSTEXT_T, t_ns, {**head, "name": "STATUSTEXT", **dataclasses.asdict(msg)})
        elif direction == "out" and (isinstance(msg, _SETPOINT_TYPES) or (
                isinstance(msg, M.CommandInt) and msg.command == M.MAV_CMD_DO_REPOSITION)):
            name = {M.SetPositionTargetLocalNed: "SET_POSITION_TARGET_LOCAL_NED",
                    M.SetPositionTargetGlobalInt: "SET_POSITION_TARGET_GLOBAL_INT"}.get(type(msg), "COMMAND_INT")
            self._json(T.SETPOINT_T, t_ns, {**head, "name": name, "fields": dataclasses.asdict(msg)})

    def _record_event(self, ev) -> None:
        self._json(T.EVENT_T, ev.t_ns, {"t_ns": int(ev.t_ns), "kind": ev.kind, "text": ev.text, "data": ev.data})
        if ev.kind != "replan":
            return
        d = ev.data
        self._json(T.REPLAN_T, ev.t_ns, {"t_ns": int(ev.t_ns), "trigger": d.get("trigger", ""),
                                         "status": d.get("status", ""), "reason": d.get("reason", "") or "",
                                         "start": d.get("start", [0, 0, 0]), "length_m": d.get("length_m"),
                                         "latency_ms": d.get("latency_ms", 0.0), "flown_m": d.get("flown_m", 0.0),
                                         "path": d.get("path", [])})
        path = d.get("path") or []
        if not path:
            return
        pts = [tuple(float(v) for v in p[:3]) for p in path]  # (E, N) or, from a 3-D graph, (E, N, U)
        self._json(T.PATH_SCENE_T, ev.t_ns, {"deletions": [], "entities": [
            _entity(ev.t_ns, "path", [_line(pts, self._alt, (0.1, 0.4, 1.0, 1.0), loop=False)])]})
        if self._origin is not None:
            from cpgplan.airspace.geojson import local_to_lonlat

            ll = local_to_lonlat(self._origin, [p[0] for p in pts], [p[1] for p in pts]).tolist()
            gj = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {
                "name": "planned path", "status": d.get("status", "")},
                "geometry": {"type": "LineString", "coordinates": ll}}]}
            self._json(T.PATH_GEO_T, ev.t_ns, {"geojson": json.dumps(gj)})

    def _record_airspace(self, t_ns: int) -> None:
        from cpgplan.airspace.geojson import write_geojson

        a = self._airspace
        self._json(T.ZONES_GEO_T, t_ns, {"geojson": json.dumps(T.finite(write_geojson(a)))})
        lines = [_line(list(a.domain.exterior.coords), 0.0, (0.6, 0.6, 0.6, 1.0))]
        for z in a.polygons:
            lines.append(_line(list(z.polygon.exterior.coords), 0.0, (1.0, 0.2, 0.2, 1.0)))
        for c in a.circles:
            ring = [(c.east_m + c.radius_m * math.cos(k * math.pi / 32), c.north_m + c.radius_m * math.sin(k * math.pi / 32))
                    for k in range(64)]
            lines.append(_line(ring, 0.0, (1.0, 0.2, 0.2, 1.0)))
        for shape in a.zone_shapes(inflated=True, quad_segs=16):
            for poly in getattr(shape, "geoms", [shape]):
                lines.append(_line(list(poly.exterior.coords), 0.0, (1.0, 0.6, 0.0, 0.6)))
        if self._airspace3d is not None:  # 3-D: each zone's footprint again at its band's floor and ceiling
            lines += _band_rings(self._airspace3d)
        self._json(T.ZONES_SCENE_T, t_ns, {"deletions": [], "entities": [_entity(t_ns, "airspace", lines)]})


class McapRecorder(TopicPublisher):
    """Record a run. ``path``: the .mcap file (created, parent must exist).

    ``airspace`` (cpgplan Airspace), ``target`` (Pose2D), ``settings``
    (CompanionSettings) are the inputs a replay needs to rebuild the same
    Companion; they go into the ``companion`` metadata record and the
    ``airspace.json`` attachment. ``flush_period_s``: wall seconds between
    forced chunk closes; ``chunk_size``: bytes (uncompressed) before a chunk
    closes early; ``compression``: 'lz4' | 'zstd' | 'none'; ``clock``: wall
    clock for the flush period (ns).
    """

    def __init__(self, path, *, airspace=None, target=None, settings=None, source: str = "live",
                 flush_period_s: float = 1.0, chunk_size: int = 256 * 1024, compression: str = "lz4",
                 clock: Callable[[], int] = time.monotonic_ns, altitude_m: float | None = None) -> None:
        super().__init__(airspace, settings, altitude_m)
        self.path = str(path)
        self._clock = clock
        self._flush_ns = int(flush_period_s * 1e9)
        self._writer = None
        self._file = None
        self._error = ""
        self._n = 0
        self._seq: dict[str, int] = {}
        self._closed = False
        self._channels: dict[str, int] = {}
        try:
            from mcap.writer import Writer

            self._file = open(self.path, "wb")
            self._writer = Writer(self._file, chunk_size=chunk_size, compression=_compression(compression))
            self._writer.start(profile="", library=T.LIBRARY)
            self._writer.add_metadata(T.METADATA_NAME, self._metadata(airspace, target, settings, source))
            if airspace is not None:
                self._writer.add_attachment(0, 0, T.AIRSPACE_ATTACHMENT, "application/json",
                                            json.dumps(airspace.to_dict()).encode())
            schema_ids: dict[str, int] = {}
            for topic in T.ALL_TOPICS:
                sid = 0
                if topic.schema is not None:
                    if topic.schema_name not in schema_ids:
                        schema_ids[topic.schema_name] = self._writer.register_schema(
                            topic.schema_name, topic.schema_encoding, topic.schema_bytes())
                    sid = schema_ids[topic.schema_name]
                self._channels[topic.name] = self._writer.register_channel(topic.name, topic.message_encoding, sid)
            self._file.flush()
            self._last_flush = clock()
        except Exception as e:  # noqa: BLE001 - the flight goes on whatever happens here
            self._fail(f"cannot record to {self.path}: {e}")

    # -- status --------------------------------------------------------------------------
    @property
    def status(self) -> RecorderStatus:
        return RecorderStatus(self.path, not self._error, self._error, self._n, self._closed)

    @property
    def recording(self) -> bool:
        return self._writer is not None and not self._error

    def _fail(self, why: str) -> None:
        if not self._error:
            self._error = (f"{why}; recording stopped, the flight goes on "
                           "(check the path is writable and the disk has space)")
            log.warning("recorder: %s", self._error)
        self._writer = None
        if self._file is not None:
            try:
                self._file.close()
            except Exception:  # noqa: BLE001
                pass
            self._file = None

    @staticmethod
    def _metadata(airspace, target, settings, source: str) -> dict:
        md = {"format": T.FORMAT, "source": source}
        if target is not None:  # [E, N, ψ] m, m, rad; a 3-D target adds [U m, γ rad]
            extra = [float(target.up_m), float(target.gamma)] if hasattr(target, "up_m") else []
            md["target"] = json.dumps([float(target.east_m), float(target.north_m), float(target.psi), *extra])
        if settings is not None:
            md["settings"] = json.dumps(dataclasses.asdict(settings))
        if airspace is not None:
            md["airspace_hash"] = airspace.fingerprint()
        return md

    # -- writing -------------------------------------------------------------------------
    def _put(self, topic: T.Topic, t_ns: int, data: bytes) -> None:
        seq = self._seq.get(topic.name, 0)
        self._seq[topic.name] = seq + 1
        self._writer.add_message(self._channels[topic.name], int(t_ns), data, int(t_ns), sequence=seq % (1 << 32))
        self._n += 1

    def _maybe_flush(self) -> None:
        now = self._clock()
        if now - self._last_flush >= self._flush_ns:
            self._writer.flush()
            self._last_flush = now

    def _guard(self, fn, *args) -> None:
        if self._writer is None:
            return
        try:
            fn(*args)
            self._maybe_flush()
        except Exception as e:  # noqa: BLE001 - never into the control loop
            self._fail(f"writing {self.path} failed: {e}")

    def flush(self) -> None:
        if self._writer is not None:
            try:
                self._writer.flush()
                self._last_flush = self._clock()
            except Exception as e:  # noqa: BLE001
                self._fail(f"writing {self.path} failed: {e}")

    def close(self) -> RecorderStatus:
        """Finish the file (summary, index); returns the status. Safe to call twice."""
        if self._writer is not None:
            try:
                self._writer.finish()
                self._file.close()
            except Exception as e:  # noqa: BLE001
                self._fail(f"finishing {self.path} failed: {e}")
            self._writer = None
            self._file = None
        self._closed = True
        return self.status

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

def _line(xy, z: float, rgba, loop: bool = True) -> dict:
    """A LinePrimitive through points (E, N) at altitude ``z`` m, or (E, N, U) at their own."""
    r, g, b, a = rgba
    return {"type": 1 if loop else 0,
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
            "thickness": 2.0, "scale_invariant": True,
            "points": [{"x": float(p[0]), "y": float(p[1]), "z": float(p[2] if len(p) > 2 else z)} for p in xy],
            "color": {"r": r, "g": g, "b": b, "a": a}}


def _band_rings(a3) -> list:
    """LinePrimitives of every zone's footprint at the floor and the ceiling of its band (clipped to
    the altitude limits; a zone over all altitudes at both limits), with uprights at its corners."""
    from cpgplan.plotting import zone_solids

    out = []
    for ring, lo, hi, _ in zone_solids(a3):
        pts = [(float(x), float(y)) for x, y in ring]
        out += [_line(pts, lo, (0.6, 0.3, 0.1, 0.8)), _line(pts, hi, (0.6, 0.3, 0.1, 0.8))]
        step = max(1, len(pts) // 8)
        for x, y in pts[::step]:
            out.append(_line([(x, y, lo), (x, y, hi)], 0.0, (0.6, 0.3, 0.1, 0.4), loop=False))
    return out


def _entity(t_ns: int, ident: str, lines: list) -> dict:
    return {"timestamp": T.foxglove_time(t_ns), "frame_id": T.LOCAL_FRAME, "id": ident,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [], "lines": lines}


def open_recorder(path, **kw) -> McapRecorder:
    """:class:`McapRecorder` that also writes the airspace right away (see its arguments)."""
    rec = McapRecorder(path, **kw)
    rec.record_airspace(0)
    return rec


__all__ = ["McapRecorder", "RecorderStatus", "TopicPublisher", "open_recorder"]
