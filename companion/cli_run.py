"""``companion run``: the companion beside a real autopilot (or SITL), and the steps ``companion demo``
shares with it (loading the config and graph, the target, settings, recorder, live view, pop-up zones)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from companion.errors import CompanionError, GraphMismatchError
from cpgplan.errors import AirspaceMismatchError, CpgError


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
    from cpgplan.graph.storage3d import load_graph

    cfg = load_config(config, zones_files=zones)
    if cfg.far_zones_note:
        print(cfg.far_zones_note)
    table = dict(cfg.companion)
    for item in overrides:
        key, value = _parse_set(item)
        table[key] = value
    settings = CompanionSettings.from_dict(table, source=f"{config} (with --set)" if overrides else str(config))
    if graph_path is None:  # demo: build the default graph once
        from cpgplan.graph.build import cached_graph
        from cpgplan.query.warm import warming

        return cfg, settings, cached_graph(cfg, out_dir / (Path(config).stem + ".cpg.npz"), beside_build=warming)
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
    from cpgplan.query.planner3d import planner_for
    from companion.live import check_live

    check_live(args.live)  # before the graph is loaded or built and the link opened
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
    from cpgplan.graph.build import cached_graph
    from cpgplan.query.warm import warming
    from cpgplan.graph.storage3d import load_graph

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
    return cfg, cached_graph(cfg, path, progress=sys.stderr.isatty(), beside_build=warming)


def _legs(args, link, settings, cfg, graph):
    """(poses to fly through, the target last; their mission item seqs) from --target or a mission."""
    from companion import preflight as P
    from cpgplan.query.planner3d import planner_for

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
