"""A CI-sized run of the Monte Carlo flights (benchmarks/montecarlo.py, issue 10 item 6): three
seeded copter flights on configs/urban with random free start/goal pairs, wind up to 6 m/s,
gusts and (flights 0 and 2) the paper's disturbance. Every one must arrive, and neither the
flown track nor any setpoint sent may enter a zone by the independent oracle (sitl_tests/oracle.py)."""

import sys

from harness import ROOT

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.montecarlo import Setup, summarize  # noqa: E402


def test_three_seeded_copter_flights_arrive_without_incursions(urban):
    cfg, graph = urban
    setup = Setup("copter", cfg, graph)
    recs = [setup.fly(seed=1, index=i) for i in range(3)]
    for r in recs:
        tag = f"copter:{r['index']} seed {r['seed']} start {r.get('start')} goal {r.get('goal')}"
        assert "error" not in r, f"{tag}: {r.get('traceback')}"
        assert r["incursions"] == 0, tag
        assert r["setpoints_in_zone"] == 0 and r["setpoints_in_margin"] == 0, tag
        assert r["setpoints_sent"] > 100, tag
        assert r["arrived"], f"{tag}: {r['state']}, {r['final_to_target_m']} m short\n" + "\n".join(r.get("events", []))
        assert r["final_to_target_m"] <= 6.0
    s = summarize("copter", recs, None)
    assert s["paper_disturbance"] == 2 and s["arrived"] == 3 and s["incursions"] == 0
