"""`companion`: fly CPG trajectories beside an autopilot over MAVLink.

* ``companion run``: beside a real autopilot (or SITL) on a MAVLink link;
* ``companion sim``: the internal kinematic simulator (a SITL stand-in);
* ``companion demo``: both on loopback, the paper's wind-disturbed urban mission (Fig. 9).

Targets are ``EAST,NORTH,HEADING`` (local ENU metres, compass degrees) or,
with ``--target-geo``, ``LAT,LON,HEADING`` (WGS84 degrees). On a 3-D graph they
carry an altitude: ``EAST,NORTH,UP,HEADING`` (UP m above the config origin's
altitude, the graph's reference) or ``LAT,LON,ALT_MSL,HEADING`` (m above sea level).
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from companion.errors import CompanionError, GraphMismatchError
from cpgplan.cliargs import fix_negative_values
from cpgplan.errors import AirspaceMismatchError, CpgError

log = logging.getLogger("companion")
DEFAULT_CONFIG = "urban"  # the shipped config the demo flies (cpgplan.default_configs): configs/urban.toml
LIVE_HELP = ("serve the flight live to Foxglove (WebSocket, ws://HOST:PORT; default 127.0.0.1:8765, loopback "
             "only); needs foxglove-sdk: pip install -e '.[live]'")
POSE_FLAGS = ("--target", "--target-geo")  # values may start with '-' (west, south)


def _parse_set(item: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--set``: VALUE is read as a TOML value (22.5, true, "plane")."""
    from cpgplan.config import tomllib

    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise CompanionError(f"--set {item!r}: expected KEY=VALUE, e.g. --set cruise_speed_mps=22")
    try:
        return key, tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value.strip()  # a bare word: a string (profile=plane)


def _load(config: str, zones: list[str], graph_path: str | None, out_dir: Path | None = None,
          overrides: tuple[str, ...] = ()):
    """Config, settings and a graph that matches the config's airspace (built if asked)."""
    from companion.settings import CompanionSettings
    from cpgplan.config import load_config
    from cpgplan.graph3d import load_graph

    cfg = load_config(config, zones_files=zones)
    table = dict(cfg.companion)
    for item in overrides:
        key, value = _parse_set(item)
        table[key] = value
    settings = CompanionSettings.from_dict(table, source=f"{config} (with --set)" if overrides else str(config))
    if graph_path is None:  # demo: build the default graph once
        from cpgplan.build import cached_graph

        return cfg, settings, cached_graph(cfg, out_dir / (Path(config).stem + ".cpg.npz"))
    graph = load_graph(graph_path)
    graph.verify()  # every checksum before a flight
    dims = getattr(graph, "dims", 2)
    if dims != cfg.dims:
        raise GraphMismatchError(f"refusing to fly: {config} describes a {cfg.dims}-D airspace but {graph_path} is a "
                                 f"{dims}-D graph; build the graph from this config with `cpgplan build`")
    try:
        graph.check_airspace(cfg.airspace3d if dims == 3 else cfg.airspace, str(config))
        graph.check_cost(cfg.cost, str(config))
    except AirspaceMismatchError as e:
        raise GraphMismatchError(f"refusing to fly: {e}") from None
    return cfg, settings, graph


def _target(args, graph):
    """The --target / --target-geo pose for ``graph`` (2-D: Pose2D; 3-D: Pose3D, --target-geo's
    altitude m above sea level, converted to the graph's reference: m above the origin's altitude)."""
    from cpgplan.poses import Pose3D, parse_pose_nd

    origin, dims = graph.airspace.origin, getattr(graph, "dims", 2)
    if args.target_geo:
        try:
            pose = parse_pose_nd(args.target_geo, dims, True, origin)
        except CpgError:
            if dims == 2:
                raise
            raise CompanionError(f"--target-geo {args.target_geo!r}: this is a 3-D graph: give LAT,LON,ALT,HEADING "
                                 "(degrees, ALT m above sea level, compass degrees)") from None
        if dims == 3:
            pose = Pose3D(pose.east_m, pose.north_m, pose.up_m - origin.alt_m, pose.psi)
        return pose
    if args.target:
        return parse_pose_nd(args.target, dims, False, origin)
    if dims == 3:
        raise CompanionError("give the target with --target E,N,U,HDG or --target-geo LAT,LON,ALT_MSL,HDG")
    raise CompanionError("give the target with --target E,N,HDG or --target-geo LAT,LON,HDG")


POPUP_HELP = ("watch this folder for pop-up no-fly zones: each airspace file (GeoJSON, .plan fence, ...) "
              "written into it (atomically: write a dot-file, then rename it) closes the graph's arcs its zones "
              "touch, with the margin, and the companion replans around them at once; deleting the file lifts them")


def _popup_folder(folder, graph):
    """The watched folder of pop-up zones (--popup-dir), or None."""
    if folder is None:
        return None
    from companion.popups import PopupFolder

    folder = Path(folder)
    if not folder.is_dir():
        raise CompanionError(f"--popup-dir {folder}: no such folder (create it; zone files dropped into it "
                             "close the graph's arcs they touch in flight)")
    if getattr(graph, "dims", 2) != 2:
        raise CompanionError("--popup-dir needs a 2-D graph (pop-up zones on 3-D graphs are not supported yet)")
    return PopupFolder(folder, graph.airspace.origin)


# -- run -------------------------------------------------------------------------
def cmd_run(args) -> int:
    from companion.core.loop import Companion
    from companion.link.connection import open_link
    from companion.runner import Observers, run_live
    from cpgplan.query3d import planner_for

    if args.fence_from_autopilot and args.zones:
        raise CompanionError("give the zones either with --zones FILE or with --fence-from-autopilot, not both")
    if not args.graph and not (args.fence_from_autopilot and args.build_if_needed):
        raise CompanionError("give the graph with --graph FILE (or --fence-from-autopilot --build-if-needed "
                             "to build one for the autopilot's fence)")
    needs_link_first = args.fence_from_autopilot or args.mission_from_autopilot
    cfg, settings, graph = (None, None, None) if needs_link_first else \
        _load(args.config, args.zones, args.graph, overrides=tuple(args.set))
    if settings is None:  # the settings alone, to open the link before the airspace is known
        settings = _settings(args.config, tuple(args.set))
    settings = _run_overrides(settings, args)
    key = _signing_key(settings, Path(args.config).parent)
    link = open_link(args.connect, source_system=settings.system_id, target_system=settings.target_system,
                     target_component=settings.target_component, signing_key=key,
                     signing_link_id=settings.signing_link_id)
    try:
        if needs_link_first:
            cfg, graph = _preflight_graph(args, link, settings)
        legs, seqs = _legs(args, link, settings, cfg, graph)
        comp = Companion(planner_for(graph), legs[-1], settings, waypoints=tuple(legs[:-1]), waypoint_seq=tuple(seqs))
        comp.popups = _popup_folder(args.popup_dir, graph)
        target = legs[-1]
        rec = None if args.no_record else _recorder(
            args.record or Path("flights") / time.strftime("flight-%Y%m%d-%H%M%S.mcap"), graph, target, settings, "live")
        live = _live(args.live, graph, settings)
        observer = Observers(rec, live)
        signing = f"signed (link id {settings.signing_link_id}), unsigned refused" if key else "unsigned"
        via = f" via {len(legs) - 1} waypoints" if len(legs) > 1 else ""
        print(f"companion: {args.connect}, target {target}{via}, clock {settings.clock}, {signing}; Ctrl-C to stop")
        try:
            run_live(comp, link, clock=settings.clock, duration_s=args.duration, until_arrived=args.exit_on_arrival,
                     observer=observer)
        except KeyboardInterrupt:
            print("stopped")
        finally:
            _close_recorder(rec)
            if live is not None:
                live.close()
    finally:
        link.close()
    print(f"state {comp.state.value}, {comp.replans} replans, {comp.sent_setpoints} setpoints")
    return 0


def _settings(config, overrides):
    """The [companion] settings of ``config`` with ``--set`` overrides (without loading its airspace)."""
    from companion.settings import CompanionSettings
    from cpgplan.config import tomllib

    try:
        table = dict(tomllib.loads(Path(config).read_text()).get("companion", {}))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CompanionError(f"cannot read config {config}: {e}") from None
    for item in overrides:
        k, v = _parse_set(item)
        table[k] = v
    return CompanionSettings.from_dict(table, source=f"{config} (with --set)" if overrides else str(config))


def _run_overrides(settings, args):
    if args.clock:
        settings = _replace(settings, clock=args.clock)
    if args.request_mode:
        settings = _replace(settings, request_mode=True)
    if args.arm:
        settings = _replace(settings, arm=True, request_mode=True)
    if args.signing_key:
        settings = _replace(settings, signing_key_file=str(Path(args.signing_key).resolve()))
    return settings


def _preflight_graph(args, link, settings):
    """Config and graph for the run when the fence (or the mission) comes from the autopilot."""
    from companion import preflight as P
    from cpgplan.build import cached_graph
    from cpgplan.graph3d import load_graph

    if not args.fence_from_autopilot:
        cfg, _, graph = _load(args.config, args.zones, args.graph, overrides=tuple(args.set))
        return cfg, graph
    items = P.download(link, 1, target_system=settings.target_system, target_component=settings.target_component)
    cfg = P.fence_config(args.config, items)
    a = cfg.airspace3d if cfg.dims == 3 else cfg.airspace
    plan_view = getattr(a, "base", a)
    print(f"fence from the autopilot: {plan_view.n_zones} zones, domain {plan_view.domain.area / 1e6:.3f} km², "
          f"hash {a.fingerprint()[:12]}")
    if args.graph:
        graph = load_graph(args.graph)
        graph.verify()
        if graph.airspace.fingerprint() == a.fingerprint():
            return cfg, graph
        why = P.airspace_difference(getattr(graph.airspace, "base", graph.airspace), plan_view)
        if not args.build_if_needed:
            raise GraphMismatchError(f"refusing to fly: {args.graph} was built for another fence: "
                                     f"{why}; rebuild it, or pass --build-if-needed")
        print(f"{args.graph} was built for another fence ({why}): building one")
    path = Path(args.graph_cache) / f"fence-{a.fingerprint()[:12]}.cpg.npz"
    return cfg, cached_graph(cfg, path, progress=sys.stderr.isatty())


def _legs(args, link, settings, cfg, graph):
    """(poses to fly through, the target last; their mission item seqs) from --target or a mission."""
    from companion import preflight as P
    from cpgplan.query3d import planner_for

    if args.mission_from_autopilot or args.mission:
        if args.target or args.target_geo:
            raise CompanionError("give either a target (--target/--target-geo) or a mission, not both")
        origin = graph.airspace.origin
        if args.mission_from_autopilot:
            items = P.download(link, 0, target_system=settings.target_system, target_component=settings.target_component)
            wps = P.waypoints_from_items(items, origin)
        else:
            wps = P.mission_file_waypoints(args.mission, origin)
        planner = planner_for(graph)
        wps = P.check_waypoints(planner, wps, args.skip_blocked_items)
        poses = P.route(planner, None, wps, int(graph.settings.get("nodes", {}).get("directions", 16)))
        for w, pose in zip(wps, poses):
            print(f"  {w.label}: {pose}")
        return poses, [w.seq for w in wps]
    return [_target(args, graph)], []


def _signing_key(settings, config_dir: Path) -> bytes | None:
    """The key of ``settings.signing_key_file`` (a relative name is in ``config_dir``); None: no signing."""
    if not settings.signing_key_file:
        return None
    from companion.link.signing import read_signing_key

    path = Path(settings.signing_key_file).expanduser()
    return read_signing_key(path if path.is_absolute() else config_dir / path)


def _recorder(path, graph, target, settings, source):
    """An MCAP recorder, or None with a warning: recording never stops a flight."""
    from companion.recorder import open_recorder

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"warning: not recording: {e}", file=sys.stderr)
        return None
    rec = open_recorder(path, airspace=graph.airspace, target=target, settings=settings, source=source)
    if not rec.status:
        print(f"warning: not recording: {rec.status.error}", file=sys.stderr)
    return rec


def _close_recorder(rec) -> None:
    if rec is not None:
        status = rec.close()
        if status:
            print(f"recorded {rec.path}")
        else:
            print(f"warning: recording incomplete: {status.error}", file=sys.stderr)


def _live(address, graph, settings):
    """The live view asked for with ``--live [[HOST:]PORT]`` (None when not asked), airspace published."""
    if address is None:
        return None
    from companion.live import open_live, parse_address

    view = open_live(parse_address(address), airspace=graph.airspace, settings=settings)
    print(f"live view: {view.url} (Foxglove: Open connection, Foxglove WebSocket)")
    return view


def _replace(settings, **kw):
    from dataclasses import replace

    return replace(settings, **kw)


# -- demo ------------------------------------------------------------------------
DEMO_MIN_ALT_M = 10.0  # the demo's copter starts in flight, at least this high (a grounded one needs a take-off)


def _demo_config(args) -> Path:
    """The demo's config: ``--scenario NAME`` and the default are shipped configs; ``--config`` is the user's file."""
    from cpgplan.default_configs import default_config, default_config_names

    if args.scenario is not None:
        try:
            return default_config(args.scenario)
        except CpgError:
            raise CompanionError(f"no scenario {args.scenario!r}: the scenarios are the shipped configs "
                                 f"{', '.join(default_config_names())} (e.g. --scenario paper_3d)") from None
    return default_config(DEFAULT_CONFIG) if args.config is None else Path(args.config)


def cmd_demo(args) -> int:
    """The simulator and the companion on loopback: the config's first [[query]] (through its
    ``via`` poses), flown by a copter; writes the flown track against the plan as a PNG."""
    from companion.core.base import State
    from companion.core.loop import Companion
    from companion.link.connection import open_link
    from companion.runner import Observers, run_live
    from companion.sim.simulator import SimConfig, Simulator, SimThread
    from companion.sim.vehicles import CopterParams
    from companion.sim.wind import WindConfig
    from cpgplan.query3d import planner_for

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = _demo_config(args)
    cfg, settings, graph = _load(config, [], None, out_dir)
    if not cfg.queries:
        raise CompanionError(f"{config}: the demo flies its first [[query]]; the config has none")
    q = cfg.queries[0]
    three_d = cfg.dims == 3
    planner = planner_for(graph)
    plan = planner.plan_via([q.start, *q.via, q.goal]) if three_d else None
    comp = Companion(planner, q.goal, settings, replanning=not args.no_replan, waypoints=tuple(q.via))
    comp.popups = _popup_folder(args.popup_dir, graph)
    link = open_link("udpin:127.0.0.1:0", target_system=settings.target_system)
    port = link.local_address[1]
    wind = WindConfig.paper() if args.wind == "paper" else WindConfig()
    # 2-D: the paper's tracker (no position feedback while moving, Sec. V.B); 3-D: the copter holds
    # its position as ArduCopter does (see README: the paper's tracker does not settle on Fig. 10's last leg)
    paper_tracker = args.wind == "paper" and not three_d
    sim_cfg = SimConfig(vehicle="copter", origin=graph.airspace.origin, start_east_m=q.start.east_m,
                        start_north_m=q.start.north_m, start_heading_deg=q.start.heading_deg,
                        start_alt_m=max(q.start.up_m, DEMO_MIN_ALT_M) if three_d else 30.0,
                        wind=wind, copter=CopterParams(moving_pos_gain=0.0 if paper_tracker else None))
    timeout = args.timeout
    if timeout is None:  # simulated seconds: the plan at half the cruise speed, or 400 s
        timeout = 2 * plan.length_m / settings.cruise_speed_mps + 300 if plan else 400.0
    sim = Simulator.open(f"udpout:127.0.0.1:{port}", sim_cfg)
    track = []
    thread = SimThread(sim, time_scale=args.time_scale)
    via = f" via {len(q.via)} waypoints" if q.via else ""
    print(f"demo: {q.name} from {q.start} to {q.goal}{via}, wind {args.wind}, x{args.time_scale:g} real time")
    t0 = time.perf_counter()
    stop_at = t0 + timeout / args.time_scale

    import threading

    stop = threading.Event()

    def sample():
        while not stop.is_set():
            s = sim.state
            track.append((s.t_s, s.east_m, s.north_m, s.up_m, math.hypot(s.v_east_mps, s.v_north_mps), s.v_up_mps))
            time.sleep(0.05 / args.time_scale)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    name = "demo_flight" if config.stem == DEFAULT_CONFIG else f"demo_flight_{config.stem}"
    rec = None if args.no_record else _recorder(out_dir / f"{name}.mcap", graph, q.goal, settings, "demo")
    live = _live(args.live, graph, settings)
    observer = Observers(rec, live)
    try:
        while comp.state is not State.ARRIVED and time.perf_counter() < stop_at:
            run_live(comp, link, clock="autopilot", duration_s=1.0, observer=observer)
    finally:
        stop.set()
        thread.stop()
        sim.close()
        link.close()
        _close_recorder(rec)
        if live is not None:
            live.close()
    tr = np.array(track)
    png = out_dir / f"{name}.png"
    from companion.figures import plot_flight, plot_flight_3d

    if three_d:
        xyz = tr[:, 1:4]
        d_end = float(np.linalg.norm(xyz[-1] - [q.goal.east_m, q.goal.north_m, q.goal.up_m]))
        clear = graph.airspace.signed_distance(xyz)
        moving = tr[:, 4] > 1.0
        climb = float(np.degrees(np.arctan2(np.abs(tr[moving, 5]), tr[moving, 4])).max()) if moving.any() else 0.0
        title = f"{q.name}: {comp.replans} replans, {d_end:.1f} m from target, max climb {climb:.1f}°"
        plot_flight_3d(graph, tr, plan.trajectory if plan else None, comp, png, title,
                       waypoints=[q.start, *q.via, q.goal])
        print(f"outcome: {comp.state.value}, {d_end:.1f} m from the target (3-D), {comp.replans} replans, "
              f"min 3-D clearance to zone margins and altitude limits {clear.min():.2f} m, max flight-path angle "
              f"{climb:.2f}° (limit {math.degrees(math.atan(graph.vertical.tan_max)):g}°), "
              f"{time.perf_counter() - t0:.1f} s wall")
    else:
        xy = tr[:, 1:3]
        d_end = float(np.hypot(*(xy[-1] - q.goal.xy)))
        clear = graph.airspace.clearance(xy)
        from shapely import distance, points, union_all

        zones = union_all(graph.airspace.zone_shapes(inflated=False))
        to_zones = float(distance(zones, points(xy)).min())
        first = next((e for e in comp.events if e.kind == "replan" and e.data.get("path")), None)
        plot_flight(graph, xy, np.array(first.data["path"]) if first else None, comp, png,
                    f"{q.name}: {comp.replans} replans, {d_end:.1f} m from target")
        print(f"outcome: {comp.state.value}, {d_end:.1f} m from the target, {comp.replans} replans, "
              f"min clearance to zone margins {clear.min():.1f} m, to zones {to_zones:.1f} m, "
              f"{time.perf_counter() - t0:.1f} s wall")
    print(f"wrote {png}")
    return 0 if comp.state is State.ARRIVED else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description=__doc__.split("\n\n")[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log every event")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="fly beside an autopilot over MAVLink")
    r.add_argument("--config", required=True, help="TOML config (airspace, [companion] settings)")
    r.add_argument("--zones", action="append", default=[], metavar="FILE", help="as for `cpgplan build`")
    r.add_argument("--graph", help="graph file built for the same airspace (optional with --fence-from-autopilot "
                                   "--build-if-needed)")
    r.add_argument("--fence-from-autopilot", action="store_true",
                   help="download the fence (MAV_MISSION_TYPE_FENCE) and use it as the airspace: its inclusion polygon "
                        "is the domain, its exclusions the zones (the config gives origin, margin, node and arc rules); "
                        "a graph built for another fence is refused")
    r.add_argument("--build-if-needed", action="store_true",
                   help="with --fence-from-autopilot: build (and cache in --graph-cache) a graph for the fence when "
                        "--graph is missing or was built for another one")
    r.add_argument("--graph-cache", default="graphs", metavar="DIR",
                   help="where --build-if-needed keeps graphs, named by the fence's airspace hash (default ./graphs)")
    r.add_argument("--mission-from-autopilot", action="store_true",
                   help="fly the autopilot's mission (its NAV_WAYPOINT items, in order) instead of --target")
    r.add_argument("--mission", metavar="FILE", help="fly the NAV_WAYPOINT items of a QGroundControl .plan or a "
                                                      "QGC WPL 110 .waypoints mission")
    r.add_argument("--skip-blocked-items", action="store_true",
                   help="leave out mission waypoints inside a zone's margin (default: refuse the mission)")
    r.add_argument("--connect", default="udpin:127.0.0.1:14550",
                   help="udpin:HOST:PORT | udpout:HOST:PORT | tcp:HOST:PORT | /dev/ttyX[,BAUD] (default "
                        "udpin:127.0.0.1:14550: loopback only; udpin:0.0.0.0:14550 listens on every interface)")
    r.add_argument("--target", metavar="E,N[,U],HDG", help="target pose: east m, north m, compass heading deg; on a "
                   "3-D graph also up m (above the config origin's altitude)")
    r.add_argument("--target-geo", metavar="LAT,LON[,ALT],HDG", help="target pose in WGS84 degrees; on a 3-D graph "
                   "also the altitude, m above sea level")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a [companion] setting of the config, e.g. --set cruise_speed_mps=22 (repeatable)")
    r.add_argument("--clock", choices=("wall", "autopilot"), help="loop clock (default: the config's, wall)")
    r.add_argument("--request-mode", action="store_true", help="ask for GUIDED (ArduPilot) / OFFBOARD (PX4)")
    r.add_argument("--arm", action="store_true", help="arm and take off if disarmed (implies --request-mode)")
    r.add_argument("--duration", type=float, help="stop after this many seconds of loop time")
    r.add_argument("--exit-on-arrival", action="store_true", help="exit once the target is reached")
    r.add_argument("--record", metavar="FILE.mcap",
                   help="flight recording (default: flights/flight-YYYYmmdd-HHMMSS.mcap)")
    r.add_argument("--no-record", action="store_true", help="do not record the flight")
    r.add_argument("--live", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                   help=LIVE_HELP)
    r.add_argument("--popup-dir", metavar="DIR", help=POPUP_HELP)
    r.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign every frame sent and refuse unsigned or wrongly signed ones; "
                        "FILE holds the 32-byte key as 64 hex digits or one passphrase line (hashed with SHA-256, "
                        "as MAVProxy's `signing setup` does). Overrides the config's signing_key_file "
                        "(relative to the config's folder); the link id is signing_link_id (0)")
    r.set_defaults(func=cmd_run)

    for name, text in (("sim", "the internal kinematic simulator (SITL stand-in); see `companion sim -h`"),
                       ("convert", "convert a .tlog into a companion MCAP; see `companion convert -h`"),
                       ("replay", "replay an MCAP or tlog through the planner; see `companion replay -h`")):
        sub.add_parser(name, help=text, add_help=False).set_defaults(func=None)

    d = sub.add_parser("demo", help="simulator + companion on loopback: the wind-disturbed urban mission")
    d.add_argument("--config", default=None, help="config whose first [[query]] is flown "
                   f"(default: the shipped configs/{DEFAULT_CONFIG}.toml)")
    d.add_argument("--scenario", metavar="NAME", help="the shipped config configs/NAME.toml, e.g. paper_3d: the paper's "
                   "Fig. 10 waypoints on the 3-D graph (writes out/demo_flight_NAME.png)")
    d.add_argument("--out", default="out", help="output folder (default ./out)")
    d.add_argument("--wind", choices=("paper", "none"), default="paper",
                   help="paper: -0.1 m per metre flown on east and north, uncompensated along the path")
    d.add_argument("--time-scale", type=float, default=10.0, help="simulated seconds per wall second")
    d.add_argument("--timeout", type=float, default=None, help="give up after this many simulated seconds "
                   "(default 400; 3-D: twice the plan's flight time at cruise speed + 300)")
    d.add_argument("--no-replan", action="store_true", help="fly the first plan only (shows the drift)")
    d.add_argument("--no-record", action="store_true", help="do not write out/demo_flight.mcap")
    d.add_argument("--popup-dir", metavar="DIR", help=POPUP_HELP)
    d.add_argument("--live", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                   help=LIVE_HELP)
    d.set_defaults(func=cmd_demo)
    return p


def _stop_on_sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:
        from companion.sim.cli import sim_main

        return sim_main(argv[1:])
    if argv[:1] == ["convert"]:
        from companion.cli_mcap import convert_main

        return convert_main(argv[1:])
    if argv[:1] == ["replay"]:
        from companion.cli_mcap import replay_main

        return replay_main(argv[1:])
    args = build_parser().parse_args(fix_negative_values(argv, POSE_FLAGS))
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(message)s")
    signal.signal(signal.SIGTERM, _stop_on_sigterm)  # `kill`, systemd: stop as Ctrl-C does, closing the log
    try:
        return args.func(args)
    except (CpgError, CompanionError) as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
