"""Benchmark of the MCAP recorder and replay (issue: recorder + replay + convert).

Run:  python -m benchmarks.bench_mcap [--seconds 60]

* Recorder overhead: the same lock-step flight (10 Hz ticks, 50 Hz
  GLOBAL_POSITION_INT + ATTITUDE) with and without the recorder. Every call
  into the recorder is timed; CPU overhead = recorder time per simulated
  second / 1 s (the share of one core a real-time flight spends recording);
  added latency per tick = recorder time inside one loop turn that ticks
  (median and p99). Target: <= 5 % CPU.
* Replay speed: simulated seconds per wall second for the recorded flight
  (end to end, including the Companion's own work), and the same with the
  time inside Companion.tick/on_message taken out (the replay machinery
  alone). Target: >= 100x real time.

Prints a table and writes benchmarks/results/mcap.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


class Timed:
    """Wraps an observer and accumulates the wall time of every call (ns), per loop turn."""

    def __init__(self, inner):
        self.inner = inner
        self.total_ns = 0
        self.turn_ns = 0
        self.tick_turns: list[int] = []

    def _call(self, name, *a):
        t0 = time.perf_counter_ns()
        getattr(self.inner, name)(*a)
        self.turn_ns += time.perf_counter_ns() - t0

    def on_received(self, env):
        self._call("on_received", env)

    def on_sent(self, msg, raw, t_ns):
        self._call("on_sent", msg, raw, t_ns)

    def on_event(self, ev):
        self._call("on_event", ev)

    def on_tick(self, t_ns):
        self._call("on_tick", t_ns)

    def end_turn(self, ticked: bool):
        if ticked:
            self.tick_turns.append(self.turn_ns)
        self.total_ns += self.turn_ns
        self.turn_ns = 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="simulated flight length, s")
    args = p.parse_args(argv)

    from conftest import SMALL_RULES, SMALL_SIGMA, small_airspace
    import conftest
    from companion import sim as S
    from companion.recorder import open_recorder
    from companion.replay import read_recording, replay
    from companion.settings import CompanionSettings
    from cpgplan.graph.build import build_graph
    from cpgplan.poses import Pose2D

    airspace = small_airspace()
    graph, _ = build_graph(airspace, SMALL_RULES, SMALL_SIGMA)
    settings = CompanionSettings(cruise_speed_mps=8.0, setpoint_rate_hz=10.0)
    target = Pose2D.from_compass(900.0, 700.0, 45.0)

    orig_cfg = S.SimConfig

    def cfg50(**kw):  # 50 Hz telemetry
        kw["position_rate_hz"] = 50.0
        return orig_cfg(**kw)

    conftest_S = conftest
    S.SimConfig = cfg50
    try:
        t0 = time.process_time()
        conftest_S.fly_lockstep(graph, airspace, duration_s=args.seconds, settings=settings, target=target)
        cpu_plain = time.process_time() - t0

        tmp = Path(tempfile.mkdtemp())
        path = tmp / "bench.mcap"
        rec = open_recorder(path, airspace=airspace, target=target, settings=settings, source="lockstep")
        timed = Timed(rec)

        t0 = time.process_time()
        _, stats = conftest_S.fly_lockstep(graph, airspace, observer=_TurnObserver(timed), duration_s=args.seconds,
                                           settings=settings, target=target)
        cpu_rec = time.process_time() - t0
        rec.close()
    finally:
        S.SimConfig = orig_cfg

    sim_s = args.seconds
    rec_s = timed.total_ns * 1e-9
    per_tick = np.array(timed.tick_turns) * 1e-6
    size = path.stat().st_size

    recording = read_recording(path)
    res = replay(path, graph, recording=recording)
    assert res.identical, "benchmark replay diverged"
    # time spent inside the Companion during replay, measured by a second instrumented run
    from companion.core import loop as C
    spent = [0]
    tick, on_msg = C.Companion.tick, C.Companion.on_message

    def t_tick(self, t):
        t0 = time.perf_counter_ns()
        try:
            return tick(self, t)
        finally:
            spent[0] += time.perf_counter_ns() - t0

    def t_msg(self, env):
        t0 = time.perf_counter_ns()
        try:
            return on_msg(self, env)
        finally:
            spent[0] += time.perf_counter_ns() - t0

    C.Companion.tick, C.Companion.on_message = t_tick, t_msg
    try:
        res2 = replay(path, graph, recording=recording)
    finally:
        C.Companion.tick, C.Companion.on_message = tick, on_msg
    machinery_s = max(1e-9, res2.wall_s - spent[0] * 1e-9)

    out = {
        "machine": platform.platform(), "python": platform.python_version(),
        "flight_simulated_s": sim_s, "telemetry_hz": 50, "tick_hz": 10,
        "messages_in": len(recording.inbound), "messages_out": len(recording.outbound), "ticks": stats.ticks,
        "file_bytes": size, "bytes_per_simulated_s": size / sim_s,
        "recorder_cpu_s": rec_s, "recorder_cpu_percent_realtime": 100 * rec_s / sim_s,
        "lockstep_cpu_s_without": cpu_plain, "lockstep_cpu_s_with": cpu_rec,
        "tick_latency_ms_median": float(np.median(per_tick)), "tick_latency_ms_p99": float(np.percentile(per_tick, 99)),
        "replay_wall_s": res.wall_s, "replay_speedup": res.speedup,
        "replay_companion_s": spent[0] * 1e-9, "replay_machinery_speedup": res2.sim_s / machinery_s,
        "targets": {"recorder_cpu_percent_max": 5.0, "replay_speedup_min": 100.0},
    }
    rows = [
        ("recorder CPU, % of one core in real time", f"{out['recorder_cpu_percent_realtime']:.2f} %", "<= 5 %"),
        ("added latency per tick, median / p99", f"{out['tick_latency_ms_median']:.3f} / {out['tick_latency_ms_p99']:.3f} ms", ""),
        ("lock-step CPU without / with recorder", f"{cpu_plain:.2f} / {cpu_rec:.2f} s", ""),
        ("file size", f"{size / 1024:.0f} KiB ({size / sim_s / 1024:.1f} KiB/s)", ""),
        ("replay, end to end", f"{res.speedup:.0f}x real time", ">= 100x"),
        ("replay machinery without Companion work", f"{out['replay_machinery_speedup']:.0f}x real time", ""),
        ("Companion work in replay", f"{spent[0] * 1e-9:.2f} s of {res2.wall_s:.2f} s", ""),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"MCAP benchmark: {sim_s:.0f} s lock-step flight, 10 Hz ticks, 50 Hz telemetry, "
          f"{len(recording.inbound)} frames in, {len(recording.outbound)} out")
    for name, val, tgt in rows:
        print(f"  {name:<{w}}  {val:>24}  {tgt}")
    results = ROOT / "benchmarks" / "results"
    results.mkdir(parents=True, exist_ok=True)
    (results / "mcap.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {results / 'mcap.json'}")
    return 0


class _TurnObserver:
    """Forwards to Timed and closes a 'turn' after each tick's outputs (on_tick marks a ticking turn)."""

    def __init__(self, timed: Timed):
        self.t = timed
        self._ticked = False

    def on_received(self, env):
        if self._ticked:
            self.t.end_turn(True)
            self._ticked = False
        self.t.on_received(env)

    def on_sent(self, msg, raw, t_ns):
        self.t.on_sent(msg, raw, t_ns)

    def on_event(self, ev):
        self.t.on_event(ev)

    def on_tick(self, t_ns):
        if self._ticked:
            self.t.end_turn(True)
        self.t.on_tick(t_ns)
        self._ticked = True


if __name__ == "__main__":
    raise SystemExit(main())
