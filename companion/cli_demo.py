"""``companion demo``: the simulator and the companion on loopback, flying a shipped config's first query."""

from __future__ import annotations


import math
import time
from pathlib import Path

import numpy as np

from companion.cli_run import _close_recorder, _live, _load, _popup_folder, _recorder
from companion.errors import CompanionError
from cpgplan.errors import CpgError

DEFAULT_CONFIG = "urban"  # the shipped config the demo flies (cpgplan.config.shipped): configs/urban.toml
DEMO_MIN_ALT_M = 10.0  # the demo's copter starts in flight, at least this high (a grounded one needs a take-off)


def _demo_config(args) -> Path:
    """The demo's config: ``--scenario NAME`` and the default are shipped configs; ``--config`` is the user's file."""
    from cpgplan.config.shipped import default_config, default_config_names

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
    from companion.sim.simulator import SimConfig, SimThread, Simulator
    from companion.sim.vehicles import CopterParams
    from companion.sim.wind import WindConfig
    from cpgplan.query.planner3d import planner_for
    from companion.live import check_live

    check_live(args.live)  # before the graph is built: a missing [live] extra fails at once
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
    # the loop runs on the simulator's clock, time_scale × wall time: a 60 ms replan comes back 0.6 s
    # old at x10; the worker's staleness rules scaled, the demo drops what a real-time flight would
    settings = settings.for_clock_rate(args.time_scale)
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
