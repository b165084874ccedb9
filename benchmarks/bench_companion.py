"""Benchmark of the companion loop (issue 3): replan latency, setpoint jitter, CPU use.

Run:  python -m benchmarks.bench_companion [--seconds 30] [--live none|reading|stalled]
      python -m benchmarks.bench_companion --config configs/paper_3d.toml   (3-D: the Fig. 10 mission)

``--live reading`` serves the flight to a Foxglove live view with a client that
reads everything; ``--live stalled`` with a client that subscribes to every
channel and then never reads (a frozen viewer): the setpoint timing must not change.

The simulator runs as a separate process (real time, paper wind) and the
companion loop in this process on the wall clock, over UDP on 127.0.0.1, so the
CPU time measured here is the loop's own. Writes benchmarks/results/companion.json
(companion_3d.json for a 3-D config, whose graph is built into out/ once).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from companion.core.loop import Companion
from companion.link.connection import open_link
from companion.runner import run_live
from cpgplan.graph.build import build_graph, cached_graph
from cpgplan.config import load_config
from cpgplan.query.planner3d import planner_for

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "urban.toml"))
    ap.add_argument("--seconds", type=float, default=60.0, help="wall seconds of flight")
    ap.add_argument("--out", default=None, help="JSON (default benchmarks/results/companion[_live_MODE].json)")
    ap.add_argument("--live", choices=("none", "reading", "stalled"), default="none",
                    help="serve the flight live with a reading or a stalled WebSocket client (needs .[live])")
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    name = "companion" + ("_3d" if cfg.dims == 3 else "")
    a.out = a.out or str(ROOT / "benchmarks" / "results" / (f"{name}.json" if a.live == "none"
                                                            else f"{name}_live_{a.live}.json"))
    if cfg.dims == 3:
        graph = cached_graph(cfg, ROOT / "out" / f"{Path(a.config).stem}.cpg.npz")
    else:
        graph, _ = build_graph(cfg.airspace, cfg.nodes, cfg.sigma, cfg.arcs)
    q = cfg.queries[0]
    link = open_link("udpin:127.0.0.1:0")
    o = graph.airspace.origin
    alt = max(q.start.up_m, 10.0) if cfg.dims == 3 else 50.0
    sim = subprocess.Popen([sys.executable, "-m", "companion.cli", "sim", "--connect",
                            f"udpout:127.0.0.1:{link.local_address[1]}", "--origin", f"{o.lat_deg},{o.lon_deg},{o.alt_m}",
                            "--start", f"{q.start.east_m},{q.start.north_m},{q.start.heading_deg}", "--alt", str(alt),
                            "--wind", "paper", "--rate", "50", "--duration", str(a.seconds + 10)], cwd=ROOT)
    view, client = None, None
    try:
        if a.live != "none":
            view, client = _live_view(graph, a.live)
        comp = Companion(planner_for(graph), q.goal, waypoints=tuple(q.via))
        cpu0, wall0 = time.process_time(), time.perf_counter()
        stats = run_live(comp, link, clock="wall", duration_s=a.seconds, observer=view)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        sim.kill()
        sim.wait()
        link.close()
        if view is not None:
            view.close()
        if client is not None:
            client.close()
    reps = [e for e in comp.events if e.kind == "replan"]
    # replans in flight (every 50 m); a hover departure tries 12 extra headings and is reported apart
    lat = np.array([e.data["latency_ms"] for e in reps if e.data["trigger"] != "start"])
    dep = [e.data["latency_ms"] for e in reps if e.data["trigger"] == "start"]
    ticks = np.diff(np.array(stats.tick_times_ns)) * 1e-6
    period = 1e3 / comp.s.setpoint_rate_hz
    jitter = np.abs(ticks - period)
    res = {
        "cores": os.cpu_count(), "seconds": wall, "replans_in_flight": int(len(lat)),
        "departure_search_ms": float(dep[0]) if dep else None,
        "replan_ms_p50": float(np.percentile(lat, 50)), "replan_ms_p99": float(np.percentile(lat, 99)),
        "setpoints": stats.ticks, "setpoint_period_ms_median": float(np.median(ticks)),
        "setpoint_jitter_ms_p99": float(np.percentile(jitter, 99)),
        "cpu_percent_of_one_core": 100.0 * cpu / wall, "telemetry_received": stats.received,
        "live": a.live,
    }
    if view is not None:
        res.update({"live_published": view.published, "live_dropped": view.dropped})
    print(f"{'metric':34s} value")
    for k, v in res.items():
        print(f"{k:34s} {v:.3g}" if isinstance(v, float) else f"{k:34s} {v}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out}")
    return 0


def _live_view(graph, mode: str):
    """A live view on a free loopback port and a raw WebSocket client: reading, or stalled."""
    import contextlib
    import threading

    from websockets.sync.client import connect

    from companion.live import open_live

    view = open_live(("127.0.0.1", 0), airspace=graph.airspace)
    stack = contextlib.ExitStack()
    ws = stack.enter_context(connect(view.url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]))
    ids = []
    while len(ids) < 10:
        m = json.loads(ws.recv(timeout=5))
        if m.get("op") == "advertise":
            ids += [c["id"] for c in m["channels"]]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i + 1, "channelId": c} for i, c in enumerate(ids)]}))
    stop = threading.Event()
    if mode == "reading":
        def read():
            while not stop.is_set():
                try:
                    ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except Exception:  # closed
                    return
        threading.Thread(target=read, daemon=True).start()

    class Client:
        def close(self):
            stop.set()
            stack.close()
    return view, Client()


if __name__ == "__main__":
    raise SystemExit(main())
