"""Benchmark of the gate (issues 24, 29): what checking every point and its way costs a loop tick.

Run:  python -m benchmarks.bench_gate [--config configs/urban.toml] [--repeat 3]

The config's first query is flown in lock step with the internal simulator in the paper's wind (the
Fig. 9 set-up), the Companion's tick timed around each call; the same flight with the gate replaced by
a pass-through gives the ratio. Planar (2-D) and, with ``--config configs/paper_3d.toml``, 3-D (its graph
built into out/ once). Prints a table and writes benchmarks/results/gate.json (gate_3d.json).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from companion.core.loop import Companion
from companion.link.connection import open_link
from companion.runner import run_lockstep
from companion.sim.simulator import SimConfig, Simulator
from companion.sim.vehicles import CopterParams
from companion.sim.wind import WindConfig
from cpgplan.config import load_config
from cpgplan.graph.build import build_graph, cached_graph
from cpgplan.query.planner3d import planner_for

ROOT = Path(__file__).resolve().parents[1]


def fly(cfg, graph, gate: bool) -> dict:
    q = cfg.queries[0]
    clock = {"t": 0}
    link = open_link("udpin:127.0.0.1:0", clock=lambda: clock["t"])
    alt = max(q.start.up_m, 10.0) if cfg.dims == 3 else 50.0
    sim = Simulator.open(f"udpout:127.0.0.1:{link.local_address[1]}", SimConfig(
        origin=graph.airspace.origin, start_east_m=q.start.east_m, start_north_m=q.start.north_m,
        start_heading_deg=q.start.heading_deg, start_alt_m=alt, wind=WindConfig.paper(),
        copter=CopterParams(moving_pos_gain=0.0)))
    step = sim.step

    def stepped(dt):
        step(dt)
        clock["t"] = int(round(sim.t_s * 1e9))

    sim.step = stepped
    comp = Companion(planner_for(graph), q.goal, waypoints=tuple(q.via))
    if not gate:
        comp._gated_setpoint = lambda t_ns, sp, keep_m=0.0: sp
    ticks = []
    tick = comp.tick

    def timed(t_ns):
        t0 = time.perf_counter()
        out = tick(t_ns)
        ticks.append(time.perf_counter() - t0)
        return out

    comp.tick = timed
    try:
        run_lockstep(comp, link, sim, dt_s=0.02, duration_s=300.0)
    finally:
        sim.close()
        link.close()
    # the ticks that sent a setpoint while flying (replans run after the tick, in after_tick)
    t = np.array(ticks[len(ticks) // 20:]) * 1e3
    return {"ticks": len(t), "tick_ms_median": float(np.median(t)), "tick_ms_p99": float(np.percentile(t, 99)),
            "state": comp.state.value, "way_blocked": sum(e.kind == "way_blocked" for e in comp.events)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "urban.toml"))
    ap.add_argument("--repeat", type=int, default=3, help="flights per variant (medians of their medians)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    if cfg.dims == 3:
        graph = cached_graph(cfg, ROOT / "out" / f"{Path(a.config).stem}.cpg.npz")
    else:
        graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs)
    rows = {}
    for gate in (True, False):
        runs = [fly(cfg, graph, gate) for _ in range(a.repeat)]
        rows["gate" if gate else "no gate"] = {
            "tick_ms_median": float(np.median([r["tick_ms_median"] for r in runs])),
            "tick_ms_p99": float(np.median([r["tick_ms_p99"] for r in runs])),
            "ticks": runs[0]["ticks"], "state": runs[0]["state"], "way_blocked": runs[0]["way_blocked"]}
    ratio = rows["gate"]["tick_ms_median"] / rows["no gate"]["tick_ms_median"]
    print(f"{Path(a.config).name}: {a.repeat} lock-step flights each, paper wind")
    print(f"{'variant':10} {'tick p50 ms':>12} {'tick p99 ms':>12} {'ticks':>7} {'way blocked':>12}  state")
    for name, r in rows.items():
        print(f"{name:10} {r['tick_ms_median']:12.3f} {r['tick_ms_p99']:12.3f} {r['ticks']:7d} "
              f"{r['way_blocked']:12d}  {r['state']}")
    print(f"gate / no gate, median tick: {ratio:.2f}")
    out = Path(a.out or ROOT / "benchmarks" / "results" / ("gate_3d.json" if cfg.dims == 3 else "gate.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"config": Path(a.config).name, "variants": rows, "ratio_median": ratio}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
