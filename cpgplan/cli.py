"""`cpgplan`: build a Core Paths Graph, plan on it, plot it.

Poses on the command line are ``EAST,NORTH,HEADING``: local ENU metres about
the airspace origin and a compass heading in degrees (from north, clockwise);
with ``--geo`` they are ``LAT,LON,HEADING`` (WGS84 degrees). On 3-D graphs
they are ``EAST,NORTH,UP,HEADING`` (``LAT,LON,UP,HEADING``), UP in metres
above the origin's altitude.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from cpgplan.cliargs import fix_negative_values
from cpgplan.errors import CpgError
from cpgplan.poses import Pose3D, parse_pose, parse_pose_nd

POSE_FLAGS = ("--from", "--to", "--via")


# -- build --------------------------------------------------------------------
def cmd_build(args) -> int:
    from cpgplan.graph.build import build_graph
    from cpgplan.config import load_config
    from cpgplan.query.warm import warming

    cfg = load_config(args.config, zones_files=args.zones)
    cfg = _apply_overrides(cfg, args)
    soft = f", {len(cfg.cost.soft_zones)} soft zones (cost_per_m)" if cfg.cost.soft_zones else ""
    if cfg.far_zones_note:
        print(cfg.far_zones_note)
    _print_zone_warnings(cfg.zone_warnings)
    print(f"airspace: {cfg.airspace.n_zones} zones{soft}, margin {cfg.airspace.margin_m:g} m, "
          f"hash {cfg.airspace.fingerprint()[:12]}")
    if cfg.dims == 3:
        if args.dask:
            raise CpgError("--dask builds 2-D graphs only: build this 3-D config ([vertical]) without it "
                           "(--workers N for a local process pool)")
        with warming(log=print):
            return _build_3d(cfg, args)
    with warming(log=print):  # the first query after this build loads the search compiled, not compiles it
        graph, rep = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs, progress=not args.no_progress,
                                 cost=cfg.cost, dask=args.dask, **_build_kwargs(args))
    out = graph.save(args.output)
    print(f"nodes: {rep.n_nodes} ({rep.n_positions} positions x {cfg.nodes.directions} directions, "
          f"Δ-compatible only)")
    a = cfg.arcs
    print(f"arcs: order {a.order}, " + (f"min turn radius {a.min_radius_m:g} m" if a.min_radius_m > 0
                                        else "no curvature limit")
          + f", N2 {a.n_curvature}, N_o {a.obstacle_samples}, M {a.length_segments}")
    print(f"candidate arcs: {rep.n_candidates}")
    print(f"  infeasible: {rep.n_infeasible}, not converged: {rep.n_not_converged}, "
          f"over the curvature limit: {rep.n_curvature_rejected}, inadmissible: {rep.arcs.inadmissible}")
    if rep.arcs.side_arcs:
        print(f"  obstacle sides: {rep.arcs.side_arcs} arcs, {rep.arcs.side_problems} QPs, "
              f"{rep.arcs.side_rescued} made admissible")
    it = rep.arcs.iters()
    if len(it):
        print(f"  OSQP: {len(it)} solves, median {np.median(it):.0f} iterations, "
              f"{np.median(rep.arcs.secs()) * 1e6:.0f} us per solve")
    print(f"admissible arcs: {rep.n_admissible}")
    if cfg.cost.active:
        c = cfg.cost
        print(f"cost (eq. 5): {c.length_per_m:g}/m of length, {len(c.soft_zones)} soft zones, proximity "
              f"{c.proximity_per_m:g}/m within {c.proximity_m:g} m; weights/lengths median "
              f"{np.median(graph.cost / graph.length):.3f}, max {np.max(graph.cost / graph.length):.3f}")
    print(f"time: {rep.total_s:.2f} s (" + ", ".join(f"{k} {v:.2f} s" for k, v in rep.seconds.items()) + ")")
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


def _build_3d(cfg, args) -> int:
    from cpgplan.graph.build3d import build_graph3d

    v = cfg.vertical
    print(f"3-D: {len(v.layers_m)} layers {v.layers_m[0]:g}..{v.layers_m[-1]:g} m, altitude limits "
          f"[{v.floor_m:g}, {v.ceiling_m:g}] m, climb/descent within ±{v.max_climb_deg:g}°, {v.profile} profile")
    graph, rep = build_graph3d(cfg.airspace3d, cfg.nodes, cfg.sigma, cfg.arcs, v, cost=cfg.cost, **_build_kwargs(args))
    out = graph.save(args.output)
    print(rep.summary())
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


# --order 6 --min-radius 300 ... : flag → ArcSettings field (recorded in the graph file and its hash)
ARC_FLAGS = {"order": "order", "min_radius": "min_radius_m", "curvature_samples": "curvature_samples",
             "obstacle_samples": "obstacle_samples", "length_segments": "length_segments",
             "side_zones": "side_zones"}


def _apply_overrides(cfg, args):
    """Command-line overrides of the config's [arcs] settings."""
    import dataclasses

    from cpgplan.arcs.cubic import ArcSettings

    over = {f: getattr(args, a) for a, f in ARC_FLAGS.items() if getattr(args, a, None) is not None}
    if not over:
        return cfg
    d = {f.name: getattr(cfg.arcs, f.name) for f in dataclasses.fields(ArcSettings)}
    if "order" in over and "curvature_samples" not in over and cfg.arcs.curvature_samples is None:
        d["curvature_samples"] = None  # still the default for the new order
    try:
        arcs = ArcSettings(**{**d, **over})
    except CpgError as e:
        raise CpgError(f"command line: {e}") from None
    if arcs.length_segments <= arcs.order:
        raise CpgError(f"command line: --length-segments must be > --order ({arcs.order})")
    return dataclasses.replace(cfg, arcs=arcs)


def _build_kwargs(args) -> dict:
    return {"workers": args.workers} if getattr(args, "workers", None) else {}


# -- plan ---------------------------------------------------------------------
def _plan(args):
    from cpgplan.graph.storage3d import load_graph

    graph = load_graph(args.graph)
    dims = getattr(graph, "dims", 2)
    if getattr(args, "config", None):
        from cpgplan.config import load_config

        cfg = load_config(args.config, zones_files=getattr(args, "zones", []) or [])
        if cfg.dims != dims:
            raise CpgError(f"{args.config} describes a {cfg.dims}-D airspace but {args.graph} is a {dims}-D graph")
        graph.check_airspace(cfg.airspace3d if dims == 3 else cfg.airspace, source=str(args.config))
        graph.check_cost(cfg.cost, source=str(args.config))
        if args.at is not None:
            _print_zone_warnings(cfg.zone_warnings, sys.stderr if args.json else sys.stdout)
            args.zones_at = _zone_times(cfg.zone_info, args.at, None)
    elif getattr(args, "at", None) is not None:
        raise CpgError("plan --at needs --config (and its --zones): the graph file holds no zone times")
    origin = graph.airspace.origin
    start = parse_pose_nd(args.from_, dims, args.geo, origin)
    goal = parse_pose_nd(args.to, dims, args.geo, origin)
    via = [parse_pose_nd(v, dims, args.geo, origin) for v in (getattr(args, "via", None) or [])]
    res = _query(graph, [start, *via, goal], args)
    graph.verify()  # the arc arrays' checksums, hashed beside the query: no plan from a damaged file
    return graph, start, goal, res


def _planner(graph, args):
    """The 2-D planner with the command's fan options."""
    from cpgplan.query.planner import Planner

    return Planner(graph, fans=not args.no_fans, fan_radius_m=args.fan_radius)


def _query(graph, poses, args):
    """Plan through ``poses`` (one leg per pair) on a 2-D or 3-D graph."""
    if getattr(graph, "dims", 2) == 3:
        from cpgplan.query.planner3d import Planner3D

        return Planner3D(graph).plan_via(poses)
    from cpgplan.query.results import QueryResult, QueryStatus
    from cpgplan.query.trajectory import Trajectory

    planner = _planner(graph, args)
    if len(poses) == 2:
        return planner.plan(*poses)
    t0 = time.perf_counter()
    legs, cost = [], 0.0
    for i, (a, b) in enumerate(zip(poses[:-1], poses[1:])):
        r = planner.plan(a, b)
        if not r:
            return QueryResult(r.status, reason=f"leg {i + 1} ({a} -> {b}): {r.reason}",
                               query_ms=(time.perf_counter() - t0) * 1e3)
        legs.append(r.trajectory)
        cost += r.cost
    return QueryResult(QueryStatus.OK, Trajectory.concat(legs), query_ms=(time.perf_counter() - t0) * 1e3, cost=cost)


def _pose_json(p) -> dict:
    d = {"east_m": p.east_m, "north_m": p.north_m}
    if isinstance(p, Pose3D):
        d["up_m"] = p.up_m
    d["heading_deg"] = p.heading_deg
    return d


def _vias(args, graph):
    return [parse_pose_nd(v, 3, args.geo, graph.airspace.origin) for v in (args.via or [])]


def cmd_plan(args) -> int:
    args.zones_at = None
    graph, start, goal, res = _plan(args)
    origin = graph.airspace.origin
    if args.zones_at is not None and not args.json:
        print(f"zones at {args.at} (reported only: the path below avoids every zone at all times):")
        for z in args.zones_at:
            print(f"  {z['line']}")
    if args.json:
        out = {
            "status": res.status.value,
            "length_m": round(res.length_m, 3) if res else None,
            "cost": round(res.cost, 3) if res and np.isfinite(res.cost) else None,
            "query_ms": round(res.query_ms, 3),
            "origin": origin.as_list(),
            "from": _pose_json(start),
            "to": _pose_json(goal),
            "reason": res.reason,
            "path": [],
            "path_geo": [],
        }
        if args.zones_at is not None:
            out["zones_at"] = [{k: v for k, v in z.items() if k != "line"} for z in args.zones_at]
        if getattr(graph, "dims", 2) == 3:
            out["dims"] = 3
            out["via"] = [_pose_json(p) for p in _vias(args, graph)]
            if res:
                out["length_horizontal_m"] = round(res.trajectory.horizontal_length_m, 3)
        if res:
            pts = res.trajectory.sample(args.spacing * 0.999)  # ≤ spacing after rounding to mm
            up = pts[:, 2] if pts.shape[1] == 3 else 0.0
            lat, lon, alt = origin.to_geodetic(pts[:, 0], pts[:, 1], up)
            out["path"] = np.round(pts, 3).tolist()  # [east_m, north_m] or, 3-D, [east_m, north_m, up_m]
            geo = [lat, lon, alt] if pts.shape[1] == 3 else [lat, lon]  # 3-D: altitude m above the ellipsoid
            out["path_geo"] = np.round(np.column_stack(geo), 8).tolist()
        print(json.dumps(out))
    else:
        print(f"status: {res.status.value}")
        if res:
            print(f"length: {res.length_m:.1f} m ({res.trajectory.n_arcs} arcs)")
            if np.isfinite(res.cost) and abs(res.cost - res.length_m) > 1e-6 * max(1.0, res.length_m):
                print(f"cost: {res.cost:.1f} (eq. 5: length plus the [cost] terms)")
        else:
            print(f"reason: {res.reason}")
        print(f"query: {res.query_ms:.1f} ms")
    if res and getattr(graph, "dims", 2) == 3 and (args.csv or args.geojson):
        raise CpgError("--csv and --geojson are 2-D only for now; use --json for 3-D paths")
    if res and args.csv:
        Path(args.csv).write_text(res.trajectory.to_csv(origin, args.spacing))
    if res and args.geojson:
        Path(args.geojson).write_text(json.dumps(res.trajectory.to_geojson(origin, args.spacing)))
    return 0 if res else 1


# -- zones in time ------------------------------------------------------------
ZONES_HORIZON_S = 86_400.0  # without --until, the next change is looked for within this (s)


def _print_zone_warnings(lines, out=None) -> None:
    for w in lines:
        print(f"warning: {w}", file=out or sys.stdout)


def _utc_arg(text: str, flag: str) -> float:
    from cpgplan.airspace.schedule import parse_utc

    try:
        return parse_utc(text)
    except ValueError as e:
        raise CpgError(f"{flag} {e}") from None


def _zone_times(infos, at: str, until: str | None) -> list[dict]:
    """One record per zone identifier (its volumes together): active at ``at`` or not, its next change
    before ``until`` (default ``at`` + 24 h), and ``line``, the text of both."""
    from cpgplan.airspace.schedule import format_utc, intervals_text, state_text

    t0 = _utc_arg(at, "--at")
    t1 = _utc_arg(until, "--until") if until is not None else t0 + ZONES_HORIZON_S
    if until is not None and not t1 > t0:
        raise CpgError(f"--until {until} must be after --at {at}")
    seen, out = set(), []
    for k, info in enumerate(infos):
        key = info.identifier or f"(zone {k})"
        if key in seen:
            continue
        seen.add(key)
        a = info.applicability
        label = key + (f" {info.name}" if info.name and info.name != info.identifier else "")
        label += f" ({info.restriction})" if info.restriction else ""
        line = f"{label}: {state_text(a, t0, t1)}"
        if until is not None and not a.permanent:
            line += f"; {intervals_text(a, t0, t1)}"
        nxt = None if a.permanent else a.next_change(t0, t1 - t0)
        out.append({"identifier": key, "name": info.name, "restriction": info.restriction,
                    "active": bool(a.active_at(t0)), "permanent": a.permanent,
                    "next_change": None if nxt is None else format_utc(nxt), "line": line})
    return out


def cmd_zones(args) -> int:
    from datetime import datetime, timezone

    from cpgplan.geodesy import GeoOrigin

    at = args.at or datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    if args.config:
        from cpgplan.config import load_config

        cfg = load_config(args.config, zones_files=args.files)
        infos, warnings = cfg.zone_info, cfg.zone_warnings
    else:
        from cpgplan.airspace.readers import read_zones

        if not args.files or args.origin is None:
            raise CpgError("zones: give the zone FILEs with --origin LAT,LON, or --config CONFIG (its [origin] and zones)")
        try:
            lat, lon = (float(v) for v in args.origin.split(","))
        except ValueError:
            raise CpgError(f"--origin must be LAT,LON in degrees, got {args.origin!r}") from None
        origin = GeoOrigin(lat, lon)
        infos, warnings = [], []
        for f in args.files:
            gz = read_zones(f, origin)
            infos += gz.infos
            warnings += gz.warnings
    _print_zone_warnings(warnings)
    rows = _zone_times(infos, at, args.until)
    print(f"{len(rows)} zones at {at}" + (f" until {args.until}" if args.until else "") + " (UTC):")
    for r in rows:
        print(f"  {r['line']}")
    return 0


# -- plot ---------------------------------------------------------------------
def cmd_plot(args) -> int:
    from cpgplan.graph.storage3d import load_graph
    from cpgplan.plotting import plot_graph

    graph = load_graph(args.graph)
    if getattr(graph, "dims", 2) == 3:
        return _plot_3d(graph, args)
    paths = []
    if args.from_ or args.to:
        if not (args.from_ and args.to):
            raise CpgError("plot: --from and --to go together")
        origin = graph.airspace.origin
        res = _planner(graph, args).plan(parse_pose(args.from_, args.geo, origin), parse_pose(args.to, args.geo, origin))
        if not res:
            print(f"no path: {res.status.value}: {res.reason}", file=sys.stderr)
        else:
            paths.append(("path", res.trajectory))
    out = plot_graph(graph, args.output, paths=paths, arcs_from=args.arcs_from, show_arcs=args.arcs)
    print(f"wrote {out}")
    return 0


def _plot_3d(graph, args) -> int:
    """A 3-D view (-o) and an altitude profile (-o with _profile before the suffix)."""
    from cpgplan.plotting import plot_3d, plot_profile

    paths, poses = [], []
    if args.from_ or args.to:
        if not (args.from_ and args.to):
            raise CpgError("plot: --from and --to go together")
        o = graph.airspace.origin
        poses = [parse_pose_nd(p, 3, args.geo, o) for p in [args.from_, *(args.via or []), args.to]]
        res = _query(graph, poses)
        if not res:
            print(f"no path: {res.status.value}: {res.reason}", file=sys.stderr)
        else:
            paths.append(("path", res.trajectory))
    out = Path(args.output)
    plot_3d(graph, out, paths, poses)
    print(f"wrote {out}")
    if paths:
        prof = plot_profile(graph, out.with_name(out.stem + "_profile" + out.suffix), paths)
        print(f"wrote {prof}")
    return 0


def cmd_warm(args) -> int:
    """Fill numba's cache with the compiled search (cpgplan.query.warm)."""
    from cpgplan.query.warm import main as warm_main

    return warm_main([])


# -- demo (the main job until the companion lands) ----------------------------
def cmd_demo(args) -> int:
    """Build the default graph if missing, plan the config's queries, write a PNG."""
    from cpgplan.graph.build import cached_graph
    from cpgplan.config import load_config
    from cpgplan.config.shipped import default_config
    from cpgplan.plotting import plot_graph
    from cpgplan.query.planner import Planner
    from cpgplan.query.warm import warming

    config = default_config("paper_2d") if args.config is None else Path(args.config)
    cfg = load_config(config)
    out_dir = Path(args.out)
    graph = cached_graph(cfg, out_dir / (config.stem + ".cpg.npz"), beside_build=warming)
    planner = Planner(graph)
    paths = []
    for q in cfg.queries:
        res = planner.plan(q.start, q.goal)
        msg = f"{res.length_m:.1f} m" if res else f"{res.status.value} ({res.reason})"
        print(f"{q.name}: {q.start} -> {q.goal}: {msg}, {res.query_ms:.1f} ms")
        if res:
            paths.append((q.name, res.trajectory))
    png = plot_graph(graph, out_dir / (config.stem + ".png"), paths=paths)
    print(f"wrote {png}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cpgplan", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    b = sub.add_parser("build", help="build a graph from a config (offline part, Sec. III.A)")
    b.add_argument("config", help="TOML config (see README: Configuration)")
    b.add_argument("--zones", action="append", default=[], metavar="FILE",
                   help="airspace file whose zones (and domain, if it has one) replace the config's: GeoJSON, "
                        "ED-269, or a geofence (QGroundControl .plan, QGC WPL 110 fence export, legacy ArduPilot "
                        "'lat lon' list: its inclusion fence is the domain, exclusions are zones); repeatable")
    b.add_argument("-o", "--output", required=True, help="graph file to write (.npz)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--workers", type=int, metavar="N", help="processes for the arcs (default: all cores)")
    b.add_argument("--dask", metavar="ADDRESS",
                   help="make the arcs on a Dask cluster: a scheduler's address (tcp://HOST:PORT; start workers with "
                        "`dask worker ADDRESS --nthreads 1`), or 'local' for a LocalCluster of --workers processes "
                        "here; the graph is the same as without it (needs pip install -e '.[dask]'; 2-D configs)")
    arcs = b.add_argument_group("arc settings (override the config's [arcs]; recorded in the graph file)")
    arcs.add_argument("--order", type=int, metavar="L", help="polynomial order l, 3 (cubic) to 10")
    arcs.add_argument("--min-radius", type=float, metavar="M", help="minimum turn radius R in m (0: no limit)")
    arcs.add_argument("--curvature-samples", type=int, metavar="N2", help="curvature constraint points (15)")
    arcs.add_argument("--obstacle-samples", type=int, metavar="NO", help="obstacle-side constraint points (16)")
    arcs.add_argument("--length-segments", type=int, metavar="M", help="segments of the length surrogate (17)")
    arcs.add_argument("--side-zones", type=int, metavar="K", help="most zones given sides per arc (0: none)")
    b.set_defaults(func=cmd_build)

    def pose_args(sp, required: bool):
        sp.add_argument("--from", dest="from_", required=required, metavar="E,N[,U],HDG",
                        help="start pose: east m, north m, [up m on 3-D graphs,] compass heading deg "
                             "(with --geo: lat,lon first)")
        sp.add_argument("--to", required=required, metavar="E,N[,U],HDG", help="goal pose, same form as --from")
        sp.add_argument("--via", action="append", default=[], metavar="E,N[,U],HDG",
                        help="intermediate waypoint, in order; repeatable (each leg is one query)")
        sp.add_argument("--geo", action="store_true", help="poses are LAT,LON,HEADING (WGS84 deg)")
        sp.add_argument("--no-fans", action="store_true",
                        help="2-D graphs: no turning fan at the start (poses on its tightest turns, docs/path-quality.md)")
        sp.add_argument("--fan-radius", type=float, metavar="M",
                        help="the turning fan's radius, m (default 1.15 R, or 1%% of Σ's longest chord on cubic graphs)")

    q = sub.add_parser("plan", help="plan a path on a stored graph (online part, Sec. III.B)")
    q.add_argument("graph", help="graph file from `cpgplan build`")
    pose_args(q, True)
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.add_argument("--config", help="refuse the graph unless it was built for this config's airspace")
    q.add_argument("--zones", action="append", default=[], metavar="FILE", help="as for build, with --config")
    q.add_argument("--spacing", type=float, default=5.0, help="path sample spacing in m (default 5)")
    q.add_argument("--csv", metavar="FILE", help="write the path samples as CSV")
    q.add_argument("--geojson", metavar="FILE", help="write the path as a GeoJSON LineString")
    q.add_argument("--at", metavar="ISO8601",
                   help="with --config: also report which zones are active at this UTC time (e.g. 2025-06-01T14:30:00Z) "
                        "and when each next changes (within 24 h); a report only: the path still avoids every zone "
                        "at all times (avoiding a zone only while it is active is not done yet)")
    q.set_defaults(func=cmd_plan)

    z = sub.add_parser("zones", help="which zones of airspace files are active at a time, and when they change")
    z.add_argument("files", nargs="*", metavar="FILE",
                   help="airspace files (ED-318 zones carry their times; every other zone is permanent); with "
                        "--config they replace its zones, as build's --zones")
    z.add_argument("--config", help="the config whose [origin] (and zones, without FILEs) to use")
    z.add_argument("--origin", metavar="LAT,LON", help="without --config: the origin (deg) the files are read about")
    z.add_argument("--at", metavar="ISO8601", help="the UTC time, with its offset (e.g. 2025-06-01T14:30:00Z); "
                                                   "default: now, from this computer's clock")
    z.add_argument("--until", metavar="ISO8601",
                   help="the end of the window: also list each zone's active intervals until then (default: the next "
                        "change within 24 h only)")
    z.set_defaults(func=cmd_zones)

    g = sub.add_parser("plot", help="draw zones, nodes, arcs and a path to a PNG")
    g.add_argument("graph")
    pose_args(g, False)
    g.add_argument("--arcs-from", type=int, metavar="NODE", help="draw every arc leaving this node (Fig. 6)")
    g.add_argument("--arcs", type=int, default=0, metavar="N", help="draw a random sample of N arcs")
    g.add_argument("-o", "--output", required=True, help="PNG to write")
    g.set_defaults(func=cmd_plot)

    w = sub.add_parser("warm", help="compile the search ahead of the first query (after an install; "
                                    "cpgplan build does it beside the build)")
    w.set_defaults(func=cmd_warm)

    d = sub.add_parser("demo", help="build the default graph if missing, plan its queries, write a PNG")
    d.add_argument("--config", default=None, help="config to plan (default: the shipped configs/paper_2d.toml)")
    d.add_argument("--out", default="out", help="output folder (default ./out)")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = fix_negative_values(list(sys.argv[1:] if argv is None else argv), POSE_FLAGS)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CpgError as e:
        print(f"cpgplan: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cpgplan: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        return 0


if __name__ == "__main__":
    sys.exit(main())
