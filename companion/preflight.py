"""Before the loop: the fence and the mission from the autopilot or from files.

* :func:`download` runs :class:`companion.mission.MissionDownload` on a live link;
* :func:`fence_config` turns a downloaded fence into the config's airspace (the
  same reader as ``--zones FILE``: the items are written as a QGC WPL 110 fence
  and read back through :func:`cpgplan.config.load_config`), and
  :func:`airspace_difference` says how it differs from a graph's;
* :func:`mission_waypoints` reads the NAV_WAYPOINT items of a download, a
  QGroundControl ``.plan`` or a ``QGC WPL 110`` mission, in order;
* :func:`route` gives each waypoint its heading: the one the item gives, or
  among the graph's node directions the ones that make the whole route shortest
  (dynamic programming over the legs, each leg's length from the stored graph).

Positions are ENU metres about the config origin; headings ψ rad from east, CCW
(items carry compass degrees). Altitudes (for 3-D graphs) are metres above the
config origin's altitude: an item's MSL altitude (MAV_FRAME_GLOBAL) minus it, or
its altitude above home (MAV_FRAME_GLOBAL_RELATIVE_ALT) plus the home's MSL
altitude (ArduPilot's item 0; a ``.plan``'s plannedHomePosition) minus it.
Terrain frames are refused on a 3-D graph (no terrain model).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion import messages as M
from companion.errors import CompanionError
from companion.mission import MissionDownload
from cpgplan.geodesy import GeoOrigin
from cpgplan.poses import Pose2D, Pose3D, compass_deg_to_psi
from cpgplan.query.results import QueryStatus

MSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)

HEARTBEAT_WAIT_S = 30.0


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A mission waypoint: ENU m about the config origin, ψ rad (None: the planner chooses), item seq."""

    east_m: float
    north_m: float
    psi: float | None
    seq: int
    label: str
    up_m: float | None = None  # m above the config origin's altitude (None: the item's frame has none we read)


def download(link, mission_type: int, *, target_system: int = 1, target_component: int = 1,
             timeout_s: float = 60.0, log=print) -> list:
    """The items of ``mission_type`` on the autopilot behind ``link`` (MISSION_ITEM_INT, by seq).

    Waits for the autopilot's HEARTBEAT first (sending ours meanwhile); CompanionError when the
    autopilot does not answer or refuses."""
    d = MissionDownload(mission_type, target_system, target_component)
    t0 = time.monotonic()
    while link.autopilot is None:
        link.heartbeat_tick()
        link.recv(0.2)
        link.drain()
        if time.monotonic() - t0 > HEARTBEAT_WAIT_S:
            raise CompanionError(f"no HEARTBEAT from system {target_system} on {link.endpoint} in "
                                 f"{HEARTBEAT_WAIT_S:.0f} s: is the autopilot connected?")
    log(f"downloading the {d.what} from the autopilot ...")
    link.send_all(d.start(time.monotonic_ns()))
    while not d.finished:
        if time.monotonic() - t0 > timeout_s:
            raise CompanionError(f"the {d.what} download did not finish in {timeout_s:.0f} s")
        link.heartbeat_tick()
        env = link.recv(0.1)
        now = time.monotonic_ns()
        out = d.on_message(env.msg, now) if env and env.from_target else []
        link.send_all(out + d.tick(now))
    if d.error:
        raise CompanionError(d.error)
    log(f"{d.what}: {len(d.items)} items")
    return d.items


def fence_wpl(items: list) -> str:
    """Fence items (MISSION_ITEM_INT) as a QGC WPL 110 text, the form Mission Planner saves."""
    rows = ["QGC WPL 110"]
    for k, it in enumerate(items):
        rows.append("\t".join(str(v) for v in (k, 0, it.frame, it.command, f"{it.param1:.8g}", f"{it.param2:.8g}",
                                               f"{it.param3:.8g}", f"{it.param4:.8g}", f"{it.x / 1e7:.7f}",
                                               f"{it.y / 1e7:.7f}", f"{it.z:.3f}", 1)))
    return "\n".join(rows) + "\n"


def fence_config(config, items: list):
    """The config with its zones (and domain, from the inclusion polygon) replaced by the fence's."""
    from cpgplan.config import load_config

    if not items:
        raise CompanionError("the autopilot holds no fence (MISSION_COUNT 0): upload one, or fly without "
                             "--fence-from-autopilot")
    with tempfile.TemporaryDirectory(prefix="cpg-fence-") as d:
        path = Path(d) / "autopilot-fence.waypoints"
        path.write_text(fence_wpl(items))
        return load_config(config, zones_files=[path])


def airspace_difference(graph_airspace, fence_airspace) -> str:
    """What differs between the airspace a graph was built for and the fence's, in words."""
    import shapely

    def zones(a):
        return [z.polygon for z in a.polygons] + [shapely.Point(c.east_m, c.north_m).buffer(c.radius_m, 64)
                                                  for c in a.circles]

    def matched(shape, others):
        return any(shape.symmetric_difference(o).area <= 1.0 for o in others)

    mine, theirs = zones(graph_airspace), zones(fence_airspace)
    parts = []
    if graph_airspace.domain.symmetric_difference(fence_airspace.domain).area > 1.0:
        parts.append(f"the domain differs ({fence_airspace.domain.area / 1e6:.3f} km² in the fence, "
                     f"{graph_airspace.domain.area / 1e6:.3f} km² in the graph)")
    only_fence = [z for z in theirs if not matched(z, mine)]
    only_graph = [z for z in mine if not matched(z, theirs)]
    for what, zs in (("only in the fence", only_fence), ("only in the graph", only_graph)):
        for z in zs:
            c = z.centroid
            parts.append(f"a zone {what} at E {c.x:.0f} m, N {c.y:.0f} m ({z.area:.0f} m²)")
    if graph_airspace.margin_m != fence_airspace.margin_m:
        parts.append(f"margin {graph_airspace.margin_m:g} m in the graph, {fence_airspace.margin_m:g} m in the config")
    return "; ".join(parts) or "the zones differ by less than 1 m²"


# -- missions -----------------------------------------------------------------------------------

def _heading(yaw_deg, zero_is_none: bool) -> float | None:
    if yaw_deg is None or not math.isfinite(yaw_deg) or (zero_is_none and yaw_deg == 0.0):
        return None
    return float(compass_deg_to_psi(yaw_deg))


def waypoints_from_items(items: list, origin: GeoOrigin, *, skip_home: bool = True) -> list[Waypoint]:
    """NAV_WAYPOINT items (MISSION_ITEM_INT) in order; item 0 is ArduPilot's home and is left out.

    A yaw (param4, compass deg) is honoured when finite and not 0 (Mission Planner writes 0 for none)."""
    home = next((float(it.z) for it in items if it.seq == 0 and it.frame in MSL_FRAMES), None)
    out = []
    for it in items:
        if it.command != M.MAV_CMD_NAV_WAYPOINT or (skip_home and it.seq == 0):
            continue
        e, n, _ = origin.to_enu(it.x / 1e7, it.y / 1e7, origin.alt_m)
        out.append(Waypoint(float(e), float(n), _heading(it.param4, True), it.seq, f"item {it.seq}",
                            _up(it.frame, it.z, home, origin)))
    return out


def _up(frame: int, alt_m, home_msl_m: float | None, origin: GeoOrigin) -> float | None:
    """An item's altitude as m above the origin's altitude (None: a frame without one we can read)."""
    try:
        alt = float(alt_m)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(alt):
        return None
    if frame in MSL_FRAMES:
        return alt - origin.alt_m
    if frame in RELATIVE_FRAMES:
        return alt + (origin.alt_m if home_msl_m is None else home_msl_m) - origin.alt_m
    return None


def mission_file_waypoints(path, origin: GeoOrigin) -> list[Waypoint]:
    """The NAV_WAYPOINT items of a QGroundControl ``.plan`` (mission.items, SimpleItem command 16)
    or of a ``QGC WPL 110`` mission (row 0: home, left out)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise CompanionError(f"cannot read mission file {path}: {e}") from None
    if text.lstrip().startswith("QGC WPL"):
        from cpgplan.airspace.fencefiles import wpl_rows

        items = [M.MissionItemInt(0, 0, seq, frame, cmd, 0, 1, 0, 0, 0, p4, int(round(la * 1e7)), int(round(lo * 1e7)),
                                  alt)
                 for _, (seq, _, frame, cmd, _, _, _, p4, la, lo, alt, _) in wpl_rows(text, str(path))]
        return waypoints_from_items(items, origin)
    try:
        plan = json.loads(text)
        raw = plan["mission"]["items"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise CompanionError(f"{path}: neither a QGroundControl .plan with mission.items nor a QGC WPL 110 "
                             "mission") from None
    home = plan["mission"].get("plannedHomePosition") if isinstance(plan["mission"], dict) else None
    home_msl = float(home[2]) if isinstance(home, list) and len(home) == 3 and isinstance(home[2], (int, float)) else None
    out = []
    for k, it in enumerate(raw):
        if not isinstance(it, dict) or it.get("type") != "SimpleItem" or it.get("command") != M.MAV_CMD_NAV_WAYPOINT:
            continue  # complex items (surveys) and other commands are not flown by the companion
        params, seq = it.get("params") or [None] * 7, it.get("doJumpId", k + 1)
        try:
            lat, lon = float(params[4]), float(params[5])
        except (TypeError, ValueError, IndexError):
            raise CompanionError(f"{path}: mission.items[{k}] has no latitude/longitude in params[4:6]") from None
        e, n, _ = origin.to_enu(lat, lon, origin.alt_m)
        yaw = params[3] if isinstance(params[3], (int, float)) else None
        frame = it.get("frame", M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        alt = params[6] if len(params) > 6 else None
        out.append(Waypoint(float(e), float(n), _heading(yaw, False), int(seq), f"mission.items[{k}]",
                            _up(frame if isinstance(frame, int) else -1, alt, home_msl, origin)))
    return out


def check_waypoints(planner, waypoints: list[Waypoint], skip_blocked: bool, log=print) -> list[Waypoint]:
    """Leave out (or refuse, CompanionError) waypoints inside a zone's margin or outside the domain
    (3-D graphs: at the waypoint's altitude; a waypoint without one is refused)."""
    from companion.space import FlightSpace

    space = FlightSpace.of(planner.graph)
    kept = []
    for w in waypoints:
        if space.dims == 3 and w.up_m is None:
            raise CompanionError(f"mission {w.label} has no altitude this 3-D graph can use (terrain frame?): give it "
                                 "an altitude above home (MAV_FRAME_GLOBAL_RELATIVE_ALT) or above sea level")
        c = float(space.clearance(np.array([w.east_m, w.north_m, w.up_m or 0.0]))[0])
        if c > 0:
            kept.append(w)
            continue
        where = f"E {w.east_m:.0f} m, N {w.north_m:.0f} m" + (f", U {w.up_m:.0f} m" if space.dims == 3 else "")
        msg = f"mission {w.label} at {where} is inside a zone's margin or outside the domain"
        if not skip_blocked:
            raise CompanionError(f"{msg}: move it, or pass --skip-blocked-items to fly the others")
        log(f"warning: {msg}: skipped")
    if not kept:
        raise CompanionError("the mission has no waypoint the companion can fly (NAV_WAYPOINT items outside every zone)")
    return kept


def route(planner, start: Pose2D | None, waypoints: list[Waypoint], directions: int) -> list[Pose2D]:
    """Poses for ``waypoints``: a given heading is kept; the others are chosen among ``directions``
    equally spaced ones so that the total route length is least (from ``start``, or from the first
    waypoint when the vehicle's pose is not known yet; each leg's length from the graph; a
    candidate that cannot be planned to is left out: its cost is infinite)."""
    three_d = getattr(planner.graph, "dims", 2) == 3
    cands = []
    for w in waypoints:
        psis = [w.psi] if w.psi is not None else list(np.arange(directions) * 2 * np.pi / directions)
        cands.append([Pose3D(w.east_m, w.north_m, float(w.up_m), float(p)) if three_d else
                      Pose2D(w.east_m, w.north_m, float(p)) for p in psis])
    # cost[i][b]: least length to candidate b of waypoint i (inf: not plannable); back[i][b]: its predecessor.
    # Each candidate's goal search is done once, in the loop over its incoming leg.
    cost, back = [], []
    if start is None:  # the first waypoint's candidates: only whether they can be planned to
        cost.append([0.0 if planner.set_goal(p) is QueryStatus.OK else math.inf for p in cands[0]])
        back.append([0] * len(cands[0]))
        prev_poses, prev_cost, rest = cands[0], cost[0], cands[1:]
    else:
        prev_poses, prev_cost, rest = [start], [0.0], cands
    for poses in rest:
        c_i, b_i = [], []
        for p in poses:
            best, arg = math.inf, -1
            if planner.set_goal(p) is not QueryStatus.OK:
                c_i.append(best)
                b_i.append(arg)
                continue
            for a, (q, cq) in enumerate(zip(prev_poses, prev_cost)):
                if not math.isfinite(cq):
                    continue
                r = planner.replan(q)
                if r and cq + r.length_m < best:
                    best, arg = cq + r.length_m, a
            c_i.append(best)
            b_i.append(arg)
        cost.append(c_i)
        back.append(b_i)
        prev_poses, prev_cost = poses, c_i
    if not any(math.isfinite(c) for c in cost[-1]):
        raise CompanionError("no route through the mission's waypoints on this graph: a leg cannot be planned")
    b = int(np.argmin(cost[-1]))
    chosen = []
    for i in range(len(cands) - 1, -1, -1):
        chosen.append(cands[i][b])
        b = back[i][b]
        if b < 0:
            raise CompanionError(f"no route reaches mission waypoint {i + 1}")
    return chosen[::-1]
