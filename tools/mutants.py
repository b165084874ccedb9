"""Mutation check: do the tests fail when a safety-critical line is broken?

Each mutant below is a deliberate fault in one safety property (a term dropped
from a proof, a check skipped, an offset ignored). For each, the project is
copied to a fresh temporary directory (tracked files only: no built graphs, no
caches, so nothing built by the unbroken code can hide the fault), the fault is
applied there, and the tests named for it run against that copy. A mutant is
*killed* when those tests fail; it *survives* when they pass. A survivor means
the suite would not notice that safety property breaking: write the test that
kills it.

Before the mutants, the same tests run on an unmutated copy (the baseline): a
kill counts only if the baseline passes.

Usage (from the repository root; about 10 minutes on 2 cores)::

    python tools/mutants.py            # all mutants, a table at the end
    python tools/mutants.py -k margin,A-  # the mutants whose name contains 'margin' or 'A-'
    python tools/mutants.py --list     # names, faults and tests, nothing run

Exit status: 0 when every mutant run was killed, 1 when one survived, 2 when a
fault no longer applies (the code it breaks has changed: update its text here)
or the baseline fails. Not part of the default test run (it runs the tests
many times); results are also written to ``out/mutants.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Edit:
    """Replace ``old`` by ``new`` in ``path`` (relative to the root), ``count`` times exactly."""

    path: str
    old: str
    new: str
    count: int = 1


@dataclass(frozen=True)
class Mutant:
    name: str
    fault: str  # what the mutant breaks, in words
    edits: tuple[Edit, ...]
    tests: tuple[str, ...]  # pytest node ids / files that must kill it


MUTANTS = (
    Mutant("A-curvature-term", "the curvature deviation 2·h²/8·max|y''| dropped from the admissibility proof (all rounds)",
           (Edit("cpgplan/arcs/admissibility.py", "seg + 2 * (h * h / 8) * d2max", "seg + 0 * (h * h / 8) * d2max"),
            Edit("cpgplan/arcs/admissibility.py", "k = h * h / 4  # 2·dev", "k = 0 * h * h / 4  # 2·dev")),
           ("tests/test_admissibility.py",)),
    Mutant("B-setpoint-check", "the per-setpoint airspace check before sending skipped (companion/core/output.py _emit)",
           (Edit("companion/core/output.py", "        if self._clearance(self._setpoint_xyz(sp)) <= 0:\n"
                 "            self._event(t_ns, \"setpoint_blocked\"",
                 "        if False:\n            self._event(t_ns, \"setpoint_blocked\""),),
           ("tests/test_safety.py", "sitl_tests/test_closed_loop.py",
            "tests/test_companion_3d.py::test_the_gate_refuses_a_setpoint_in_a_band_and_sends_one_outside")),
    Mutant("C-margin", "the safety margin left out of the clearance (zones not inflated)",
           (Edit("cpgplan/airspace/planar.py", "        m = self.margin_m\n        dom, zones = self._kernel(0)",
                 "        m = 0.0\n        dom, zones = self._kernel(0)"),
            Edit("cpgplan/airspace/planar.py", "d = np.minimum(d, self._zones_distance(x, y, pts) - self.margin_m)",
                 "d = np.minimum(d, self._zones_distance(x, y, pts))"),
            Edit("cpgplan/airspace/planar.py", "np.hypot(x - cx, y - cy) - (r + self.margin_m))",
                 "np.hypot(x - cx, y - cy) - r)")),
           ("tests/test_clearance.py", "tests/test_admissibility.py")),
    Mutant("D1-airspace-hash", "a graph built for other zones accepted (Graph.check_airspace skipped)",
           (Edit("cpgplan/graph/storage.py", "        if mine != theirs:\n            raise AirspaceMismatchError(\n",
                 "        if False:\n            raise AirspaceMismatchError(\n"),),
           ("tests/test_graph.py", "sitl_tests/test_closed_loop.py")),
    Mutant("D2-graph-header-hash", "a graph file whose stored airspace does not match its hash loaded",
           (Edit("cpgplan/graph/storage.py", "if airspace.fingerprint() != header.get(\"airspace_hash\"):",
                 "if False:"),),
           ("tests/test_graph.py",)),
    Mutant("E-stale-hold", "stale telemetry not detected: the loop keeps streaming from the last pose",
           (Edit("companion/core/loop.py", "        if stale:\n            return out + self._on_stale(t_ns)",
                 "        if False:\n            return out + self._on_stale(t_ns)"),),
           ("tests/test_safety.py", "sitl_tests/test_closed_loop.py")),
    Mutant("F-qp-curvature-verify", "the dense curvature verification of solved QP arcs skipped",
           (Edit("cpgplan/arcs/qp.py", "        status[ok[bad]] = ArcStatus.CURVATURE", "        pass"),),
           ("tests/test_qp_arcs.py",)),
    Mutant("G-climb-angle", "the certified climb-angle check of 3-D arcs skipped (build and query)",
           (Edit("cpgplan/graph/build3d.py", "good = slope_within(h_chord[cand], h_coef[cand], zc, tan)",
                 "good = np.ones(len(cand), bool)"),
            Edit("cpgplan/query/planner3d.py", "ok[k] = slope_within(chord[k], coef[k], zc[k], v.tan_max)", "ok[k] = True")),
           ("tests/test_3d.py",)),
    Mutant("H-ekf-origin", "the EKF-origin offset ignored: LOCAL_NED setpoints about the graph origin",
           (Edit("companion/frames.py", "x, y, z = geodetic_to_ekf_ned(lat, lon, alt, ekf_origin, ned_model)",
                 "x, y, z = geodetic_to_ekf_ned(lat, lon, alt, graph_origin, ned_model)"),),
           ("tests/test_frames.py", "sitl_tests/test_closed_loop.py")),
    # beyond the list: the other limits a setpoint must keep
    Mutant("I-turn-speed", "the v²κ turn-speed limit left out of the speed profile",
           (Edit("companion/profile.py", "cap = np.minimum(limits.cruise_mps, _bend_cap(kappa, limits.lat_accel_max_mps2))",
                 "cap = np.full_like(kappa, limits.cruise_mps)"),),
           ("tests/test_streamer.py",)),
    Mutant("J-lead-clamp", "the setpoint no longer waits for a lagging vehicle (MAX_LEAD_M clamp skipped)",
           (Edit("companion/streamer.py", "            s = max(self._s, min(s, s_v + MAX_LEAD_M))",
                 "            s = max(self._s, s)"),),
           ("tests/test_streamer.py",)),
    Mutant("K-other-senders", "telemetry accepted from any system/component, not only the configured autopilot",
           (Edit("companion/core/loop.py", "if env.src_system != self.s.target_system or "
                 "self.s.target_component not in (0, env.src_component):", "if False:"),),
           ("tests/test_signing.py", "tests/test_fuzz.py", "sitl_tests/test_closed_loop.py")),
    # issue 12, the companion in 3-D
    Mutant("L-band-blind", "3-D clearance blind to the zones' bands: a point in a band read as free",
           (Edit("cpgplan/airspace/volumes.py", "dv = np.maximum(self._lo[None] - z[:, None], z[:, None] - self._hi[None])",
                 "dv = np.full((len(z), self.n_zones), np.inf)"),),
           ("tests/test_companion_3d.py::test_the_gate_refuses_a_setpoint_in_a_band_and_sends_one_outside",
            "tests/test_companion_3d.py::test_signed_distance_agrees_with_the_config_read_by_shapely")),
    Mutant("M-setpoint-altitude", "3-D setpoints at the flight altitude, not the trajectory's",
           (Edit("companion/streamer.py", "up_m, v_up, a_up = z, v_along * tg,", "v_up, a_up = v_along * tg,"),),
           ("tests/test_companion_3d.py::test_streamer_setpoints_follow_the_trajectorys_altitude_and_climb",
            "tests/test_companion_3d.py::test_flies_over_a_low_building_and_under_a_ceiling")),
    Mutant("N-replan-altitude", "a replan while tracking starts at the measured altitude (the lead's offset added each time)",
           (Edit("companion/core/replanning.py", "        on_path = self._path_vertical(xyz) if not from_escape else None",
                 "        on_path = None"),),
           ("tests/test_companion_3d.py::test_fig10_mission_with_the_papers_disturbance",)),
    Mutant("O-vertical-profile", "the climb-rate and vertical-acceleration caps left out of the speed profile",
           (Edit("companion/profile.py", "limits.cruise_mps / np.sqrt(1 + tg**2), vz,", "limits.cruise_mps / np.sqrt(1 + tg**2),"),
            Edit("companion/profile.py", "_bend_cap(np.abs(dtg), limits.vert_accel_max_mps2)])", "])")),
           ("tests/test_companion_3d.py::test_speed_profile_keeps_the_vertical_limits",)),
    Mutant("P-altitude-hold", "a measured altitude beyond the graph's limits not recognised (no hold with its reason)",
           (Edit("companion/core/position.py",
                 "        return self.space.altitude_problem(self.pose.up_m, self.s.altitude_limit_slack_m)",
                 "        return \"\""),),
           ("tests/test_companion_3d.py::test_a_vehicle_above_the_altitude_limits_holds_and_says_why",)),
    # issue 15, the general cost
    Mutant("Q-cost-weights", "the stored costs left out of the search: every weight the arc's length",
           (Edit("cpgplan/graph/storage.py", "return self.length if self.cost is None else self.cost",
                 "return self.length"),),
           ("tests/test_cost.py",)),
    Mutant("R-cost-refusal", "a graph built with other [cost] settings accepted",
           (Edit("cpgplan/graph/storage.py",
                 "        if mine != theirs:\n            raise AirspaceMismatchError(self.settings.get",
                 "        if False:\n            raise AirspaceMismatchError(self.settings.get"),),
           ("tests/test_cost.py",)),
    # issue 13, city scale
    Mutant("S-astar-heuristic", "A*'s heuristic overestimates (3x the straight line): paths no longer optimal",
           (Edit("cpgplan/query/search.py", "nv + h_per_m * np.sqrt(ex * ex + ey * ey), v)",
                 "nv + 3 * h_per_m * np.sqrt(ex * ex + ey * ey), v)"),),
           ("tests/test_restrictions.py::test_astar_equals_dijkstra_on_random_queries", "tests/test_query.py")),
    Mutant("T-popup-closure", "a pop-up zone's arcs left open (only poses and new arcs checked)",
           (Edit("cpgplan/query/planner.py", "        self._enabled[ids] = False\n", "        pass\n"),),
           ("tests/test_restrictions.py",)),
    Mutant("U-lazy-qp-stop", "a lazy full query stops when one end arc is solved, not both",
           (Edit("cpgplan/query/planner.py", "if solved[0][ks] and solved[1][kg]:", "if solved[0][ks] or solved[1][kg]:"),),
           ("tests/test_bounds.py",)),
    Mutant("V-bound-too-high", "the enlargement's length lower bound lifted 5 % (no longer a bound)",
           (Edit("cpgplan/arcs/bounds.py", "    return out * (1 - 1e-9)", "    return out * 1.05"),),
           ("tests/test_bounds.py",)),
    Mutant("W-derived-geometry", "a stored graph's chord angle derived from the wrong end",
           (Edit("cpgplan/graph/storage.py", "d = positions[pos[dst]] - positions[pos[src]]",
                 "d = positions[pos[src]] - positions[pos[dst]]"),),
           ("tests/test_graph.py",)),
    Mutant("X-fan-chain-unproven", "the turning fan's chain arcs accepted without the admissibility and pop-up proofs",
           (Edit("cpgplan/query/enlargement.py", "ok = sigma_ok & self._certified(x0, y0, theta, chord, coef)",
                 "ok = sigma_ok"),),
           ("tests/test_fans.py",)),
    Mutant("Y-fan-chain-weightless", "a route through a fan not charged for its chain",
           (Edit("cpgplan/query/enlargement.py", "np.where(ok, self._weigh(x0, y0, theta, chord, coef, length), np.inf)",
                 "np.where(ok, 0.0, np.inf)"),),
           ("tests/test_fans.py",)),
    Mutant("Z-taylor-term-dropped", "the compiled Taylor bound of |p| without its last term",
           (Edit("cpgplan/arcs/polynomials.py", "        for k in range(d1):", "        for k in range(d1 - 1):"),),
           ("tests/test_arcs.py",)),
)


def tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    return [p for p in out.splitlines() if (ROOT / p).is_file()]


def make_copy(dest: Path, files: list[str]) -> None:
    for rel in files:
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)


def apply(copy: Path, mutant: Mutant) -> str | None:
    """Apply the mutant's edits in ``copy``; a message if one no longer matches the code."""
    for e in mutant.edits:
        p = copy / e.path
        text = p.read_text()
        found = text.count(e.old)
        if found != e.count:
            return f"{e.path}: expected {e.count} occurrence(s) of {e.old!r}, found {found}"
        p.write_text(text.replace(e.old, e.new))
    return None


def run_tests(copy: Path, tests: tuple[str, ...], timeout_s: float) -> tuple[int, float, str]:
    """(pytest exit status, seconds, last lines of output) for ``tests`` in ``copy``."""
    # the copy is not beside ../shared: point the tests at the real-world data where it is
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1",
               CPG_SHARED_DATA=str(ROOT.parent / "shared" / "data"))
    env.pop("ARDUPILOT_SITL_BIN", None)  # the SITL tests are not what kills these mutants
    env.pop("PX4_SITL_BUILD", None)
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                           cwd=copy, env=env, capture_output=True, text=True, timeout=timeout_s)
        code, out = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as e:
        code, out = -1, f"timed out after {timeout_s:.0f} s\n{e.stdout or ''}"
    return code, time.perf_counter() - t0, "\n".join(out.strip().splitlines()[-6:])


def check_imports_from(copy: Path) -> None:
    """The copy, not the installed tree, must be what the tests import."""
    env = dict(os.environ, PYTHONPATH=str(copy))
    got = subprocess.run([sys.executable, "-c", "import companion, cpgplan; print(companion.__file__, cpgplan.__file__)"],
                         cwd=copy, env=env, capture_output=True, text=True, check=True).stdout.split()
    if not all(Path(g).resolve().is_relative_to(copy.resolve()) for g in got):
        raise SystemExit(f"the copy's packages are not the ones imported ({got}): is an installed copy shadowing them?")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-k", default="", help="run only the mutants whose name contains this text "
                    "(several: comma-separated)")
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests; run nothing")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run (default 900)")
    ap.add_argument("--json", type=Path, default=ROOT / "out" / "mutants.json", help="where to write the results")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if any(k in m.name for k in args.k.split(","))]
    if not chosen:
        ap.error(f"no mutant name contains {args.k!r}; names: {', '.join(m.name for m in MUTANTS)}")
    if args.list:
        for m in chosen:
            print(f"{m.name}: {m.fault}\n    tests: {' '.join(m.tests)}")
        return 0
    files = tracked_files()
    results = []
    with tempfile.TemporaryDirectory(prefix="cpg-mutants-") as tmp:
        base = Path(tmp) / "baseline"
        make_copy(base, files)
        check_imports_from(base)
        tests = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        print(f"baseline: {' '.join(tests)} ...", flush=True)
        code, secs, tail = run_tests(base, tests, args.timeout)
        if code != 0:
            print(f"the baseline fails (exit {code}); fix the suite first:\n{tail}")
            return 2
        print(f"baseline passes ({secs:.0f} s)", flush=True)
        shutil.rmtree(base)
        for i, m in enumerate(chosen, 1):
            copy = Path(tmp) / m.name
            make_copy(copy, files)
            problem = apply(copy, m)
            if problem:
                results.append({"name": m.name, "fault": m.fault, "outcome": "stale", "detail": problem})
                print(f"[{i}/{len(chosen)}] {m.name}: does not apply: {problem}", flush=True)
                continue
            code, secs, tail = run_tests(copy, m.tests, args.timeout)
            outcome = "killed" if code == 1 else "survived" if code == 0 else f"error (exit {code})"
            killer = next((ln for ln in tail.splitlines() if ln.startswith("FAILED")), "")
            results.append({"name": m.name, "fault": m.fault, "outcome": outcome, "seconds": round(secs, 1),
                            "tests": list(m.tests), "killed_by": killer, "detail": tail})
            print(f"[{i}/{len(chosen)}] {m.name}: {outcome} in {secs:.0f} s {killer}", flush=True)
            shutil.rmtree(copy)
    print("\n| mutant | fault | outcome | killed by |\n|---|---|---|---|")
    for r in results:
        print(f"| {r['name']} | {r['fault']} | {r['outcome']} | {r.get('killed_by', '').removeprefix('FAILED ')} |")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1))
    if any(r["outcome"] == "stale" for r in results):
        return 2
    return 0 if all(r["outcome"] == "killed" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
