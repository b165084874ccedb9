"""Mutation check: does the suite notice each safety rule broken?

Each mutant below breaks one safety rule on purpose (a term dropped from a proof, a check
skipped, an offset ignored) and names the tests written to catch it, as pytest node ids
(``file::test``; a parametrized test's every case, or one case ``file::test[id]``). For each,
the project is copied to a fresh temporary directory (tracked files only: no built graphs,
no caches, so nothing built by the unbroken code can hide the fault), the fault is applied
there, and its named tests (and its ``also`` tests, if any) run against that copy.

* *killed*: one of the named tests failed (a failure or an error);
* *survived*: every named test passed, whatever else failed. Write the test that kills it;
* other tests that fail (``also`` tests, or any test not named) are reported, never a kill:
  a test that fails for another reason (a wall-clock timing, a fixture) proves nothing
  about the rule;
* *error*: the run could not decide (a timeout, a named test not collected or skipped);
* *stale*: the text the mutant replaces is no longer in the code: update it here.

Before the mutants, every named and ``also`` test runs on an unmutated copy (the baseline).
A named test that fails, errors or is skipped there proves nothing: its mutants are
reported as errors (with the test) and not run, and the exit status is 2.

Usage (from the repository root; all 58: 15 minutes or more on 2 cores, not yet timed)::

    python tools/mutants.py               # all mutants: out/mutants.json, a table at the end
    python tools/mutants.py -k margin,A-  # the mutants whose name contains 'margin' or 'A-'
                                          # (results in out/mutants-k.json)
    python tools/mutants.py --list        # names, faults and tests, nothing run
    python tools/mutants.py --table       # docs/testing.md's table from MUTANTS and the last full run

Exit status: 0 when every mutant run was killed, 1 when one survived or could not be decided,
2 when a mutant's text no longer applies (the code it breaks has changed) or a named test
does not pass on the baseline. Not part of the default test run (it runs tests many times);
``tests/test_mutants_table.py`` checks, cheaply, that every mutant still applies, that every
named test exists and that docs/testing.md's table is MUTANTS'.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "testing.md"
FULL_JSON = ROOT / "out" / "mutants.json"  # the last full run (the docs table's outcomes)
PARTIAL_JSON = ROOT / "out" / "mutants-k.json"  # the last run with -k
REPORT_ENV = "CPG_MUTANTS_REPORT"  # where the pytest plugin below writes each test's outcome
TABLE_BEGIN = "<!-- mutants table: made by `python tools/mutants.py --table` from MUTANTS; edit those, not this -->"
TABLE_END = "<!-- end of the mutants table -->"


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
    fault: str  # what the mutant does to the rule, in words
    edits: tuple[Edit, ...]
    tests: tuple[str, ...]  # pytest node ids: one of them failing is a kill
    rule: str = ""  # the safety rule it breaks, in words (the docs table's first column: required there)
    also: tuple[str, ...] = ()  # more tests (files or ids) run with it: failures reported, never a kill

    @property
    def key(self) -> str:
        """A digest of the edits and tests: a result belongs to this mutant only if its key is this."""
        text = json.dumps([[asdict(e) for e in self.edits], list(self.tests), list(self.also)])
        return hashlib.sha256(text.encode()).hexdigest()[:12]


MUTANTS = (
    Mutant("A-curvature-term", "the curvature deviation 2·h²/8·max|y''| dropped from the admissibility proof (all rounds)",
           (Edit("cpgplan/arcs/admissibility.py", "seg + 2 * (h * h / 8) * d2max", "seg + 0 * (h * h / 8) * d2max"),
            Edit("cpgplan/arcs/admissibility.py", "k = h * h / 4  # 2·dev", "k = 0 * h * h / 4  # 2·dev")),
           ("tests/test_admissibility.py::test_needle_tips_poking_centimetres_into_curved_arcs_are_caught",
            "tests/test_admissibility.py::test_curved_arc_that_bulges_into_a_zone_is_refused"),
           rule="an arc is admitted only if the whole curve is proven in Δ (the bulge between samples)"),
    Mutant("B-setpoint-check", "the gate skipped for copter setpoints (companion/core/gate.py _gated_setpoint)",
           (Edit("companion/core/gate.py", "        xyz = self._setpoint_xyz(sp)[None, :]\n        s_v = None\n",
                 "        return sp\n        xyz = self._setpoint_xyz(sp)[None, :]\n        s_v = None\n"),),
           ("tests/test_safety.py::test_a_trajectory_through_a_zone_never_reaches_the_vehicle[False]",
            "tests/test_companion_3d.py::test_the_gate_refuses_a_setpoint_in_a_band_and_sends_one_outside"),
           rule="no setpoint inside a zone margin or outside the domain is sent (the setpoint gate)"),
    Mutant("C-margin", "the safety margin left out of the clearance",
           (Edit("cpgplan/airspace/planar.py", "        m = self.margin_m\n        dom, zones = self._kernel(0)",
                 "        m = 0.0\n        dom, zones = self._kernel(0)"),
            Edit("cpgplan/airspace/planar.py", "d = np.minimum(d, self._zones_distance(x, y, pts) - self.margin_m)",
                 "d = np.minimum(d, self._zones_distance(x, y, pts))"),
            Edit("cpgplan/airspace/planar.py", "np.hypot(x - cx, y - cy) - (r + self.margin_m))",
                 "np.hypot(x - cx, y - cy) - r)"),
            # and the domain's edge in the shapely path too, so that both paths agree (the mutant was killed
            # before only because they did not: the test's reference was the module's own shapely path)
            Edit("cpgplan/airspace/planar.py", "d = np.where(inside, d, -d) - self.margin_m", "d = np.where(inside, d, -d)")),
           ("tests/test_clearance.py::test_kernel_equals_shapely_distance",
            "tests/test_admissibility.py::test_margin_is_respected_to_the_centimetre"),
           rule="zones are inflated by the safety margin"),
    Mutant("D1-airspace-hash", "a graph built for other zones accepted (Graph.check_airspace skipped)",
           (Edit("cpgplan/graph/storage.py", "        if mine != theirs:\n            raise AirspaceMismatchError(\n",
                 "        if False:\n            raise AirspaceMismatchError(\n"),),
           ("tests/test_graph.py::test_graph_for_another_airspace_is_refused",),
           rule="a stored graph is flown only in the airspace it was built for"),
    Mutant("D2-graph-header-hash", "a graph file whose stored airspace does not match its hash loaded",
           (Edit("cpgplan/graph/storage.py", "if airspace.fingerprint() != header.get(\"airspace_hash\"):",
                 "if False:"),),
           ("tests/test_graph.py::test_header_airspace_edited_without_its_hash_is_refused",),
           rule="a graph file's stored airspace is the one its hash names"),
    Mutant("E-stale-hold", "stale telemetry not detected: the loop keeps streaming from the last pose",
           (Edit("companion/core/loop.py", "        if stale:\n            return out + self._on_stale(t_ns)",
                 "        if False:\n            return out + self._on_stale(t_ns)"),),
           ("tests/test_safety.py::test_stale_telemetry_holds_in_place_and_says_so",
            "sitl_tests/test_closed_loop.py::test_stale_telemetry_leads_to_a_hold_then_the_flight_resumes"),
           rule="stale telemetry makes the loop hold where the stream stopped"),
    Mutant("F-qp-curvature-verify", "the dense curvature verification of solved QP arcs skipped",
           (Edit("cpgplan/arcs/qp.py", "        status[ok[bad]] = ArcStatus.CURVATURE", "        pass"),),
           ("tests/test_qp_arcs.py::test_arcs_failing_the_dense_check_are_rejected_not_returned",),
           rule="solved QP arcs keep the curvature limit (dense verification)"),
    Mutant("G-climb-angle", "the certified climb-angle check of 3-D arcs skipped",
           (Edit("cpgplan/graph/build3d.py", "good = slope_within(h_chord[cand], h_coef[cand], zc, tan)",
                 "good = np.ones(len(cand), bool)"),
            Edit("cpgplan/query/planner3d.py", "ok[k] = slope_within(chord[k], coef[k], zc[k], v.tan_max)", "ok[k] = True")),
           ("tests/test_3d.py::test_graph_arcs_obey_climb_limit_and_layers",),
           rule="3-D arcs keep the climb-angle limit (build and query)"),
    Mutant("H-ekf-origin", "the EKF-origin offset ignored: LOCAL_NED setpoints about the graph origin",
           (Edit("companion/frames.py", "x, y, z = geodetic_to_ekf_ned(lat, lon, alt, ekf_origin, ned_model)",
                 "x, y, z = geodetic_to_ekf_ned(lat, lon, alt, graph_origin, ned_model)"),),
           ("tests/test_frames.py::test_setpoint_about_a_different_ekf_origin_equals_the_geodetic_round_trip",),
           rule="LOCAL_NED setpoints are about the autopilot's EKF origin"),
    # beyond the list: the other limits a setpoint must keep
    Mutant("I-turn-speed", "the v²κ turn-speed limit left out of the speed profile",
           (Edit("companion/profile.py", "cap = np.minimum(limits.cruise_mps, _bend_cap(kappa, limits.lat_accel_max_mps2))",
                 "cap = np.full_like(kappa, limits.cruise_mps)"),),
           ("tests/test_streamer.py::test_profile_keeps_cruise_turn_and_acceleration_limits",),
           rule="the speed profile keeps the v²κ turn limit"),
    Mutant("J-lead-clamp", "the setpoint no longer waits for a lagging vehicle (MAX_LEAD_M clamp skipped)",
           (Edit("companion/streamer.py", "            s = max(self._s, min(s, s_v + MAX_LEAD_M))",
                 "            s = max(self._s, s)"),),
           ("tests/test_streamer.py::test_a_lagging_vehicle_holds_the_setpoint_within_the_lead_limit",),
           rule="the setpoint waits for a lagging vehicle (the lead limit)"),
    Mutant("K-other-senders", "telemetry accepted from any system/component",
           (Edit("companion/core/loop.py", "if env.src_system != self.s.target_system or "
                 "self.s.target_component not in (0, env.src_component):", "if False:"),),
           ("tests/test_signing.py::test_other_systems_and_components_reach_neither_the_link_state_nor_the_companion",),
           rule="only the configured autopilot's telemetry is used"),
    # issue 12, the companion in 3-D
    Mutant("L-band-blind", "3-D clearance blind to the zones' bands: a point in a band read as free",
           (Edit("cpgplan/airspace/volumes.py", "dv = np.maximum(self._lo[None] - z[:, None], z[:, None] - self._hi[None])",
                 "dv = np.full((len(z), self.n_zones), np.inf)"),),
           ("tests/test_companion_3d.py::test_the_gate_refuses_a_setpoint_in_a_band_and_sends_one_outside",
            "tests/test_companion_3d.py::test_signed_distance_agrees_with_the_config_read_by_shapely"),
           rule="3-D clearance sees the zones' altitude bands"),
    Mutant("M-setpoint-altitude", "3-D setpoints at the flight altitude, not the trajectory's",
           (Edit("companion/streamer.py", "up_m, v_up, a_up = z, v_along * tg,", "v_up, a_up = v_along * tg,"),),
           ("tests/test_companion_3d.py::test_streamer_setpoints_follow_the_trajectorys_altitude_and_climb",
            "tests/test_companion_3d.py::test_flies_over_a_low_building_and_under_a_ceiling"),
           rule="3-D setpoints follow the trajectory's altitude"),
    Mutant("N-replan-altitude", "a replan while tracking starts at the measured altitude (the lead's offset added each time)",
           (Edit("companion/core/replanning.py", "        on_path = self._path_vertical(xyz) if not from_escape else None",
                 "        on_path = None"),),
           ("tests/test_companion_3d.py::test_fig10_mission_with_the_papers_disturbance",),
           rule="a replan while tracking a 3-D path starts on the path's altitude"),
    Mutant("O-vertical-profile", "the climb-rate and vertical-acceleration caps left out of the speed profile",
           (Edit("companion/profile.py", "limits.cruise_mps / np.sqrt(1 + tg**2), vz,", "limits.cruise_mps / np.sqrt(1 + tg**2),"),
            Edit("companion/profile.py", "_bend_cap(np.abs(dtg), limits.vert_accel_max_mps2)])", "])")),
           ("tests/test_companion_3d.py::test_speed_profile_keeps_the_vertical_limits",),
           rule="the speed profile keeps the climb-rate and vertical-acceleration limits"),
    Mutant("P-altitude-hold", "a measured altitude beyond the graph's limits not recognised",
           (Edit("companion/core/position.py",
                 "        return self.space.altitude_problem(self.pose.up_m, self.s.altitude_limit_slack_m)",
                 "        return \"\""),),
           ("tests/test_companion_3d.py::test_a_vehicle_above_the_altitude_limits_holds_and_says_why",),
           rule="a vehicle beyond the altitude limits holds and says why"),
    # issue 15, the general cost
    Mutant("Q-cost-weights", "the stored costs left out of the search: every weight the arc's length",
           (Edit("cpgplan/graph/storage.py", "return self.length if self.cost is None else self.cost",
                 "return self.length"),),
           ("tests/test_cost.py::test_a_dear_crowd_is_flown_round_and_a_cheap_one_crossed_at_the_hand_computed_cost",),
           rule="searches weigh arcs by their stored costs"),
    Mutant("R-cost-refusal", "a graph built with other [cost] settings accepted",
           (Edit("cpgplan/graph/storage.py",
                 "        if mine != theirs:\n            raise AirspaceMismatchError(self.settings.get",
                 "        if False:\n            raise AirspaceMismatchError(self.settings.get"),),
           ("tests/test_cost.py::test_a_graph_built_with_other_costs_is_refused_and_its_costs_survive_the_file",),
           rule="a graph built with other [cost] settings is refused"),
    # issue 13, city scale
    Mutant("S-astar-heuristic", "A*'s heuristic overestimates (3x the straight line): paths no longer optimal",
           (Edit("cpgplan/query/search.py", "    return h_per_m * np.sqrt(dx * dx + dy * dy)",
                 "    return 3 * h_per_m * np.sqrt(dx * dx + dy * dy)"),),
           ("tests/test_restrictions.py::test_astar_equals_dijkstra_on_random_queries",),
           rule="A* returns the optimum (its heuristic never overestimates)"),
    # issue 27, latency
    Mutant("astar-3d-heuristic", "the 3-D A*'s plan-view heuristic overestimates (3x): legs no longer optimal",
           (Edit("cpgplan/query/planner3d.py", "        return np.tile(dist * a, self.graph.n_layers)",
                 "        return np.tile(dist * a * 3, self.graph.n_layers)"),),
           ("tests/test_3d.py::test_leg_query_by_astar_is_as_cheap_as_the_full_dijkstra",),
           rule="a 3-D leg by A* costs what Dijkstra over the whole graph gives"),
    Mutant("first-look-drops-more", "cubic start arcs: every other candidate dropped with those the first look refuses",
           (Edit("cpgplan/arcs/connect.py",
                 "    idx = idx[~surely_inadmissible(grid, x0[idx], y0[idx], theta[idx], chord[idx], batch.coef[idx])]",
                 "    idx = idx[~surely_inadmissible(grid, x0[idx], y0[idx], theta[idx], chord[idx], batch.coef[idx])"
                 " & (idx % 2 == 0)]"),),
           ("tests/test_bounds.py::test_lazy_enlargement_equals_the_full_one",),
           rule="a replan's start arc is the cheapest admissible one (only arcs the proof refuses are passed over)"),
    Mutant("T-popup-closure", "a pop-up zone's arcs left open (only poses and new arcs checked)",
           (Edit("cpgplan/query/planner.py", "        self._enabled[ids] = False\n", "        pass\n"),),
           ("tests/test_restrictions.py::test_a_zone_across_the_route_is_flown_around_and_its_expiry_restores_the_route",
            "tests/test_restrictions.py::test_every_arc_that_enters_the_grown_zone_is_closed_and_every_reopened_one_is_clear"),
           rule="a pop-up zone closes every stored arc it may touch"),
    Mutant("U-lazy-qp-stop", "a lazy full query stops when one end arc is solved, not both",
           (Edit("cpgplan/query/planner.py", "if solved[0][ks] and solved[1][kg]:", "if solved[0][ks] or solved[1][kg]:"),),
           ("tests/test_bounds.py::test_lazy_full_query_on_a_qp_graph_equals_the_full_enlargement",),
           rule="a lazy full query (QP graphs) stops only when both end arcs are solved"),
    Mutant("V-bound-too-high", "the enlargement's length lower bound lifted 5 % (no longer a bound)",
           (Edit("cpgplan/arcs/bounds.py", "    return out * (1 - 1e-9)", "    return out * 1.05"),),
           ("tests/test_bounds.py::test_the_bound_is_below_every_solved_curvature_limited_arc_and_not_just_the_chord",),
           rule="the enlargement's length bound is a lower bound"),
    Mutant("W-derived-geometry", "a stored graph's chord angle derived from the wrong end",
           (Edit("cpgplan/graph/storage.py", "d = positions[pos[dst]] - positions[pos[src]]",
                 "d = positions[pos[src]] - positions[pos[dst]]"),),
           ("tests/test_graph.py::test_save_load_round_trip",),
           rule="a stored graph's derived geometry is the built one"),
    Mutant("X-fan-chain-unproven", "the fan's chain arcs accepted without the admissibility and pop-up proofs",
           (Edit("cpgplan/query/enlargement.py", "ok = sigma_ok & self._certified(x0, y0, theta, chord, coef)",
                 "ok = sigma_ok"),),
           ("tests/test_fans.py::test_fan_chain_arcs_are_proven_and_a_mutant_that_skips_it_is_caught",),
           rule="a turning fan's chain arcs are proven admissible and clear of pop-up zones"),
    Mutant("Y-fan-chain-weightless", "a route through a fan not charged for its chain",
           (Edit("cpgplan/query/enlargement.py", "np.where(ok, self._weigh(x0, y0, theta, chord, coef, length), np.inf)",
                 "np.where(ok, 0.0, np.inf)"),),
           ("tests/test_fans.py::test_a_start_pointing_away_turns_through_a_fan_shorter_and_as_safe",),
           rule="a route through a turning fan is charged for its chain"),
    Mutant("Z-taylor-term-dropped", "the compiled Taylor bound of |p| without its last term",
           (Edit("cpgplan/arcs/polynomials.py", "        for k in range(d1):", "        for k in range(d1 - 1):"),),
           ("tests/test_arcs.py::test_abs_bound_is_never_below_the_polynomials_size_on_the_interval",),
           rule="the compiled Taylor bound of |p| is an upper bound"),
    # issue 24: the rules no mutant covered before
    Mutant("popup-gate", "FlightSpace.clearance blind to the pop-up zones (only the graph's airspace)",
           (Edit("companion/space.py", "        for r in self.restrictions:", "        for r in ():"),),
           ("tests/test_popup_gate.py::test_a_wall_no_replan_can_pass_stops_the_kept_trajectory_at_its_margin",
            "tests/test_popup_gate.py::test_the_flight_space_clearance_the_gate_reads_sees_a_pop_up_zone"),
           rule="the setpoint gate sees the pop-up zones (a setpoint in one's margin is not sent)"),
    Mutant("popup-margin", "a pop-up zone's proof airspace without the margin: arcs within it reopened, poses in it free",
           (Edit("cpgplan/query/restrictions.py", "                    template.margin_m)", "                    0.0)"),),
           ("tests/test_restrictions.py::test_every_arc_that_enters_the_grown_zone_is_closed_and_every_reopened_one_is_clear",
            "tests/test_restrictions.py::test_a_zone_across_the_route_is_flown_around_and_its_expiry_restores_the_route"),
           rule="a pop-up zone keeps the airspace's margin (its proofs and clearance)"),
    Mutant("popup-enlargement", "Enlargement._popup_clear proves nothing: start and goal arcs through a pop-up zone kept",
           (Edit("cpgplan/query/enlargement.py", "            ok &= proven_clear_columns(r, x0, y0, theta, chord, coef)",
                 "            pass"),),
           ("tests/test_popup_enlargement.py::test_start_and_goal_arcs_through_pop_up_zones_are_not_flown",),
           rule="the arcs a query makes (start, goal) are proven clear of the pop-up zones"),
    Mutant("popup-goal-table", "the cached goal table keeps its arcs through a new pop-up zone (goal.py _restrict_goal)",
           (Edit("cpgplan/query/goal.py", "            keep &= proven_clear_columns(r, g.arcs.x0,",
                 "            keep |= proven_clear_columns(r, g.arcs.x0,"),),
           ("tests/test_restrictions.py::test_goal_arcs_through_a_new_zone_are_dropped",),
           rule="a pop-up zone drops the cached goal's arcs it may touch"),
    Mutant("popup-reopen-unproven", "every arc a pop-up zone closed reopened, the proof skipped (Planner.reopen)",
           (Edit("cpgplan/query/planner.py", "ok = proven_clear(self.graph, r, r.closed)",
                 "ok = np.ones(len(r.closed), bool)"),),
           ("tests/test_restrictions.py::test_every_arc_that_enters_the_grown_zone_is_closed_and_every_reopened_one_is_clear",),
           rule="a closed arc is reopened only when proven clear of the pop-up zone"),
    Mutant("signature-unchecked", "the signature not compared: a frame with any signature and a fresh timestamp accepted",
           (Edit("companion/link/signing.py", "        if digest != bytes(msgbuf[-6:]):", "        if False:"),
            Edit("companion/link/signing.py", "if not super().check_signature(msgbuf, srcSystem, srcComponent):",
                 "if not super().check_signature(msgbuf[:-6] + digest, srcSystem, srcComponent):")),
           ("tests/test_signing.py::test_frames_signed_with_another_key_are_dropped_and_counted",
            "tests/test_signing.py::test_signed_sim_and_companion_talk_and_a_wrong_key_hears_nothing"),
           rule="a signed frame is accepted only with the key's signature (MAVLink 2 signing)"),
    Mutant("unsigned-accepted", "unsigned frames accepted (the allow_unsigned callback says yes)",
           (Edit("companion/link/signing.py", "        parser.refusal = \"unsigned_rejected\"\n    return False",
                 "        parser.refusal = \"unsigned_rejected\"\n    return True"),),
           ("tests/test_signing.py::test_signed_frames_are_accepted_and_unsigned_ones_dropped_whole_and_counted",),
           rule="with a signing key, unsigned frames are refused"),
    Mutant("fence-inclusion-swapped", "inclusion and exclusion polygons swapped",
           (Edit("cpgplan/airspace/fences.py", "            if cmd == POLYGON_INCLUSION:\n                inclusions.append",
                 "            if cmd != POLYGON_INCLUSION:\n                inclusions.append"),),
           ("tests/test_fences.py::test_two_inclusions_intersect_into_the_domain",
            "tests/test_fences.py::test_qgc_plans_give_their_inclusion_as_domain_and_exclusion_as_zone"),
           rule="an inclusion fence is the domain, an exclusion fence a zone"),
    Mutant("fence-inclusions-united", "the domain the union of the inclusions, not their intersection",
           (Edit("cpgplan/airspace/fences.py", "geom = shapely.intersection_all(", "geom = shapely.union_all("),),
           ("tests/test_fences.py::test_two_inclusions_intersect_into_the_domain",
            "tests/test_fences.py::test_inclusions_without_common_area_are_an_error"),
           rule="several inclusion fences make their intersection the domain"),
    Mutant("band-margin", "the bands not widened: the margin kept only horizontally",
           (Edit("cpgplan/airspace/volumes.py", "else b[0] - m for b in self.bands", "else b[0] for b in self.bands"),
            Edit("cpgplan/airspace/volumes.py", "else b[1] + m for b in self.bands", "else b[1] for b in self.bands")),
           ("tests/test_companion_3d.py::test_signed_distance_agrees_with_the_config_read_by_shapely",
            "tests/test_3d.py::test_banded_admissibility_against_dense_shapely"),
           rule="a 3-D zone's altitude band is widened by the margin (below its floor, above its ceiling)"),
    Mutant("undecided-admitted",
           "undecided stretches (below MIN_PIECE_M, or after MAX_ROUNDS) dropped as if proven: the arc admitted",
           (Edit("cpgplan/arcs/admissibility.py", "                blocked_a[ai[short]] = True\n",
                 "                ai, T = ai[~short], T[:, ~short]\n"),
            Edit("cpgplan/arcs/admissibility.py", "        blocked_a[ai] = True  # undecided after MAX_ROUNDS",
                 "        pass  # undecided after MAX_ROUNDS")),
           ("tests/test_admissibility.py::test_an_arc_the_proof_cannot_decide_is_refused",),
           rule="an arc the proof can neither prove in Δ nor out is refused"),
    Mutant("arrival-one-position", "one position within the tolerance taken as an arrival",
           (Edit("companion/core/loop.py", "if self._near_target >= ARRIVAL_SAMPLES:", "if self._near_target >= 1:"),),
           ("tests/test_safety.py::test_one_forged_position_at_the_target_is_not_an_arrival",),
           rule="an arrival takes ARRIVAL_SAMPLES positions in a row at the target (one forged one is none)"),
    Mutant("arrival-3d-vertical", "the distance to a 3-D target measured horizontally only",
           (Edit("companion/core/position.py", "d = math.hypot(d, self.pose.up_m - self.target.up_m)",
                 "d = math.hypot(d, 0.0)"),),
           ("tests/test_companion_3d.py::test_an_arrival_in_3d_needs_the_targets_altitude_too",),
           rule="a 3-D arrival is within the tolerance in 3-D (the altitude counts)"),
    Mutant("stale-hold-3d", "the stale hold at the flight's first altitude, not the last setpoint's",
           (Edit("companion/core/holds.py", "last.north_m, last.up_m, last.psi", "last.north_m, self._up(), last.psi"),),
           ("tests/test_companion_3d.py::test_a_stale_hold_in_3d_is_where_the_stream_stopped_at_its_altitude",),
           rule="a 3-D stale hold is where the stream stopped, at its altitude"),
    Mutant("plane-hold-radius", "the loiter-radius term left out: the plane's hold circle crosses the margin",
           (Edit("companion/core/holds.py", "clear += PLANE_HOLD_RADII * abs(", "clear += 0 * abs("),
            # and in the gate's replacement of a refused plane hold, which would otherwise restore it
            Edit("companion/core/gate.py", "clear = self.s.escape_clearance_m + (PLANE_HOLD_RADII * keep_m if keep_m > 0 else 0.0)",
                 "clear = self.s.escape_clearance_m")),
           ("tests/test_holds.py::test_a_plane_holds_its_loiter_circle_and_more_outside_every_margin",),
           rule="a plane's hold point is PLANE_HOLD_RADII loiter radii outside every margin"),
    Mutant("gate-way-unchecked", "the way from the vehicle (and from the last target) to a setpoint not checked",
           (Edit("companion/core/gate.py", "        ok = self.space.way_clearance(ways, floor) > floor",
                 "        ok = np.ones(len(ways), bool)"),
            Edit("companion/core/gate.py", "        last = self._last_target_xyz if ends is not None else None",
                 "        last = None")),
           ("tests/test_gate.py::test_a_setpoint_whose_straight_way_crosses_a_zone_is_refused_and_a_reachable_one_sent",),
           rule="the way the vehicle flies to a setpoint stays out of every margin (issue 29)"),
    Mutant("gate-last-target", "the way from the last position target to a new one not checked",
           (Edit("companion/core/gate.py", "        last = self._last_target_xyz if ends is not None else None",
                 "        last = None"),),
           ("tests/test_gate.py::test_a_new_target_across_a_zone_from_the_last_one_is_reached_by_way_of_the_vehicle",),
           rule="a new copter target is joined to the last one sent by a clear way (the autopilot shapes between them)"),
    Mutant("plane-carrot-unchecked", "the plane's carrot (and its path-point fallback) sent without the gate",
           (Edit("companion/core/output.py", "        if way_ok and ok.any():", "        if True:"),),
           ("tests/test_gate.py::test_a_plane_on_a_trajectory_through_a_zone_is_sent_no_point_in_a_zone_or_margin",),
           rule="a plane is sent no carrot inside a zone margin (issue 24)"),
    Mutant("plane-loiter-circle", "a plane's hold point checked as a point, not with its loiter circle",
           (Edit("companion/core/output.py", "keep_m=abs(self._plane_param(\"WP_LOITER_RAD\"))", "keep_m=0.0", count=2),),
           ("tests/test_gate.py::test_a_plane_hold_point_is_sent_only_with_its_loiter_circle_clear",),
           rule="a plane's hold point is sent only with its whole loiter circle outside every margin"),
    Mutant("hold-hysteresis", "a hold ends at the next retry: no dwell, no wait to be out of the margin",
           (Edit("companion/core/holds.py", "        if t_ns - self._hold_since_ns < HOLD_MIN_DWELL_S * 1e9:",
                 "        return True\n        if t_ns - self._hold_since_ns < HOLD_MIN_DWELL_S * 1e9:"),),
           ("tests/test_holds.py::test_a_vehicle_held_deep_in_a_margin_stays_in_hold_until_it_is_out",
            "tests/test_holds.py::test_a_hold_lasts_the_dwell_even_when_a_path_is_found_at_once"),
           rule="hold <-> fly has hysteresis and a minimum dwell (no chattering, issue 29)"),
    Mutant("circle-inscribed", "no-fly circles drawn as inscribed polygons (the circle pokes out between vertices)",
           (Edit("cpgplan/airspace/circles.py", "radius_m / math.cos(math.pi / n) + 1e-6, n)", "radius_m, n)"),),
           ("tests/test_gate.py::test_a_circular_pop_up_becomes_a_polygon_that_holds_the_whole_circle[1000.0]",
            "tests/test_gate.py::test_the_gate_judges_a_circular_pop_up_at_its_true_circle"),
           rule="a no-fly circle that becomes a polygon lies inside it (pop-up circles, drawings)"),
    Mutant("tracking-cap-off", "the near-margin speed cap left out whatever the tracking error",
           (Edit("companion/core/tracking.py", "        horizontal = getattr(traj, \"horizontal\", traj)\n        s = np.linspace",
                 "        return None\n        horizontal = getattr(traj, \"horizontal\", traj)\n        s = np.linspace"),),
           ("tests/test_tracking.py::test_a_large_tracking_error_slows_the_vehicle_along_margins_only",),
           rule="a tracking error beyond the allowed share of the margin slows the vehicle near margins (issue 29)"),
    Mutant("profile-no-backward-pass", "the speed profile's backward pass left out: caps met late, not before",
           (Edit("companion/profile.py", "    v2 = np.minimum((np.minimum.accumulate((v2 - k[::-1])[::-1]) + k)[::-1], v2)",
                 "    pass"),),
           ("tests/test_tracking.py::test_an_extra_cap_slows_the_profile_before_the_capped_stretch",
            "tests/test_streamer.py::test_profile_keeps_cruise_turn_and_acceleration_limits"),
           rule="the vehicle slows before a turn or a near-margin stretch, not after"),
    Mutant("mode-loss-unseen", "leaving the control mode not detected (_control_lost always False)",
           (Edit("companion/core/autopilot.py", "return self._had_control and self.autopilot.mode != self._control_mode()",
                 "return False"),),
           ("sitl_tests/test_closed_loop.py::test_a_pilot_taking_the_vehicle_out_of_guided_is_not_fought_and_the_flight_resumes",),
           rule="a vehicle taken out of GUIDED/OFFBOARD (pilot, failsafe) is not fought: the loop holds"),
    Mutant("gate-nothing-when-blocked", "no clear way out of a margin: nothing sent (the vehicle flies on to its last target)",
           (Edit("companion/core/gate.py", "            return self._least_deep(t_ns, sp, np.array(cands[-3:-1]), keep_m)",
                 "            return None"),),
           ("tests/test_gate.py::test_a_copter_blown_deep_into_a_margin_beside_a_corner_is_sent_the_least_deep_way_out",),
           rule="blown deep into a margin, the vehicle is sent the least deep way out, not left to its last target"),
    Mutant("wind-in-flight-hold-off", "a copter flies on when the wind rises above the limit in flight",
           (Edit("companion/core/wind.py",
                 '        return f"{WIND_REFUSED} {speed:.1f} m/s > {limit:.1f} m/s limit: holding" if copter else None',
                 "        return None"),),
           ("tests/test_wind_limit.py::test_a_wind_that_rises_above_the_limit_in_flight_holds_the_copter_until_it_drops",),
           rule="a copter holds when the wind rises above the limit in flight (issue 29)"),
    Mutant("trajectory-end-from-vehicle", "the end of a trajectory judged short of the target from the lagging vehicle",
           (Edit("companion/core/loop.py", "if self._trajectory_end_off_target() > 3 * self.s.target_tolerance_m:",
                 "if self._distance_to_target() > 3 * self.s.target_tolerance_m:"),),
           ("tests/test_holds.py::test_a_vehicle_lagging_its_setpoint_at_the_trajectorys_end_is_held_at_the_target",),
           rule="a vehicle lagging its setpoints is held at the target, not replanned, at the end of its trajectory"),
    Mutant("wind-limit-off", "a route is started whatever the wind (_wind_refusal never refuses)",
           (Edit("companion/core/wind.py", "        limit = self.s.max_wind_mps\n        if limit <= 0:\n            return None\n"
                 "        wind, source = self._wind(t_ns)\n        if wind is None:\n            if not self._wind_said:",
                 "        limit = self.s.max_wind_mps\n        if True:\n            return None\n"
                 "        wind, source = self._wind(t_ns)\n        if wind is None:\n            if not self._wind_said:"),),
           ("tests/test_wind_limit.py::test_a_route_is_not_started_in_a_wind_above_the_limit_and_it_is_said_before",),
           rule="a route is not started in a wind above max_wind_mps, said before the flight (issue 29)"),
    Mutant("wind-limit-no-hysteresis", "a route refused for wind starts as soon as the wind is at the limit",
           (Edit("companion/core/wind.py", "(WIND_HYSTERESIS_MPS if refused else 0.0)", "0.0"),),
           ("tests/test_wind_limit.py::test_a_refused_route_starts_only_once_the_wind_is_half_a_metre_per_second_below_the_limit",),
           rule="the wind refusal has hysteresis: no start-stop at the limit"),
    Mutant("wind-zero-taken", "ArduPilot's WIND of exactly 0 m/s (no estimate) taken as calm",
           (Edit("companion/core/wind.py", "if isinstance(msg, M.Wind) and msg.speed == 0.0:", "if False:"),),
           ("tests/test_wind_limit.py::test_without_a_wind_estimate_the_limit_is_said_unchecked_and_a_declared_wind_is_judged",),
           rule="a copter whose EKF estimates no wind is not taken to fly in calm air"),
    Mutant("worker-stale-check", "the worker's result flown without the stale check (not re-anchored, never dropped)",
           (Edit("companion/core/replanning.py", "why, s_v = self._stale(t_ns, req, res)", 'why, s_v = "", 0.0'),),
           ("tests/test_worker.py::test_a_result_taken_late_is_flown_from_where_the_vehicle_is_by_then",
            "tests/test_worker.py::test_a_result_too_old_or_too_far_is_dropped_and_asked_again_and_a_worker_never_in_time_holds"),
           rule="a replan taken late is flown from where the vehicle is by then, or dropped and asked again"),
    Mutant("worker-stall-hold", "a stalled planner said but the vehicle flies on its older trajectory",
           (Edit("companion/core/replanning.py", 'return self._enter_hold(t_ns, f"{text}: holding")', "return []"),),
           ("tests/test_worker.py::test_a_stuck_planner_is_said_once_and_the_loop_holds_until_it_is_back",),
           rule="a planner that does not answer within planner_stall_s makes the loop hold"),
    Mutant("worker-lead-lost", "a replan taken a tick late measures the lead from the last setpoint, not advanced to now",
           (Edit("companion/streamer.py", "lead = self._s_advanced(t_ns) - self.nearest_s(",
                 "lead = self.last.s_m - self.nearest_s("),),
           ("tests/test_streamer.py::test_a_trajectory_taken_over_a_tick_late_keeps_the_lead_the_setpoint_would_have_now",
            "tests/test_worker.py::test_the_setpoint_keeps_its_lead_over_the_vehicle_across_the_workers_replans_and_a_leg_switch"),
           rule="a replan taken at a later tick keeps the setpoint's lead over the vehicle"),
)


# -- the pytest plugin of the runs (``-p tools.mutants``): every test's outcome, a JSON line each ---------
def pytest_runtest_logreport(report) -> None:
    _record(report.nodeid, report.when, report.outcome)


def pytest_collectreport(report) -> None:
    if report.failed:
        _record(report.nodeid, "collect", "failed")


def _record(nodeid: str, when: str, outcome: str) -> None:
    path = os.environ.get(REPORT_ENV)
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(json.dumps({"id": nodeid, "when": when, "outcome": outcome}) + "\n")


def read_report(path: Path) -> tuple[dict[str, str], list[str]]:
    """({node id: 'passed' | 'failed' | 'skipped'} of the tests that ran, the ids that failed to collect).

    A test failed if any of its phases (setup, call, teardown) failed (an error counts)."""
    tests: dict[str, str] = {}
    broken: list[str] = []
    lines = path.read_text(encoding="utf-8").splitlines() if path.is_file() else []
    for line in lines:
        r = json.loads(line)
        if r["when"] == "collect":
            broken.append(r["id"])
            continue
        seen = {tests.get(r["id"], "passed"), r["outcome"]}
        tests[r["id"]] = "failed" if "failed" in seen else "skipped" if "skipped" in seen else "passed"
    return tests, broken


def covers(named: str, nodeid: str) -> bool:
    """Whether pytest's ``nodeid`` is (a case of) the test ``named``."""
    return nodeid == named or nodeid.startswith((named + "[", named + "::"))


def status(named: str, tests: dict[str, str]) -> str:
    """'failed' (a case failed), 'passed' (one passed, none failed), 'skipped' or 'not run'."""
    got = {o for i, o in tests.items() if covers(named, i)}
    return "failed" if "failed" in got else "passed" if "passed" in got else "skipped" if got else "not run"


# -- running -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    code: int  # pytest's exit status; -1: timed out
    seconds: float
    tail: str  # the output's last lines
    tests: dict  # node id → outcome
    broken: tuple  # test files that failed to collect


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


def selection(mutants) -> list[str]:
    """The named and ``also`` tests of ``mutants``, once each (ids inside an ``also`` file left to it)."""
    items = list(dict.fromkeys(t for m in mutants for t in (*m.tests, *m.also)))
    files = [t for t in items if "::" not in t]
    return [t for t in items if t in files or not any(t.startswith(f + "::") for f in files)]


def run_tests(copy: Path, args: list[str], timeout_s: float) -> Run:
    """pytest on ``args`` in ``copy``, every test's outcome recorded by the plugin above."""
    report = copy.with_name(copy.name + ".report.jsonl")  # beside the copy, not in it
    report.unlink(missing_ok=True)
    # the copy is not beside ../shared: point the tests at the real-world data where it is
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1",
               CPG_SHARED_DATA=str(ROOT.parent / "shared" / "data"), **{REPORT_ENV: str(report)})
    env.pop("ARDUPILOT_SITL_BIN", None)  # the SITL tests are not what kills these mutants
    env.pop("PX4_SITL_BUILD", None)
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "tools.mutants",
                            *args], cwd=copy, env=env, capture_output=True, text=True, timeout=timeout_s)
        code, out = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as e:
        code, out = -1, f"{e.stdout or ''}\ntimed out after {timeout_s:.0f} s"
    tests, broken = read_report(report)
    return Run(code, time.perf_counter() - t0, "\n".join(out.strip().splitlines()[-8:]), tests, tuple(broken))


def judge(m: Mutant, run: Run, baseline: dict[str, str]) -> dict:
    """The mutant's outcome from its run: killed only by its named tests (see the module docstring)."""
    named = {t: status(t, run.tests) for t in m.tests}
    killers = sorted(i for i, o in run.tests.items() if o == "failed" and any(covers(t, i) for t in m.tests))
    others = sorted(i for i, o in run.tests.items() if o == "failed" and not any(covers(t, i) for t in m.tests)
                    and baseline.get(i) != "failed")
    if killers:
        outcome = "killed"
    elif run.code == -1:
        outcome = "error: timed out"
    elif run.broken:
        outcome = f"error: not collected: {', '.join(run.broken)}"
    elif all(s == "passed" for s in named.values()):
        outcome = "survived"
    else:
        outcome = "error: " + ", ".join(f"{t} {s}" for t, s in named.items() if s != "passed")
    return {"outcome": outcome, "killed_by": killers, "also_failed": others, "seconds": round(run.seconds, 1),
            "detail": run.tail}


def check_imports_from(copy: Path) -> None:
    """The copy, not the installed tree, must be what the tests import."""
    env = dict(os.environ, PYTHONPATH=str(copy))
    got = subprocess.run([sys.executable, "-c", "import companion, cpgplan; print(companion.__file__, cpgplan.__file__)"],
                         cwd=copy, env=env, capture_output=True, text=True, check=True).stdout.split()
    if not all(Path(g).resolve().is_relative_to(copy.resolve()) for g in got):
        raise SystemExit(f"the copy's packages are not the ones imported ({got}): is an installed copy shadowing them?")


def git_state() -> tuple[str, bool]:
    """(HEAD's commit, whether the work tree differs from it)."""
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                           text=True).stdout.strip()
    return head, bool(dirty)


def run_mutants(chosen: list[Mutant], timeout_s: float) -> tuple[list[dict], float]:
    """Baseline, then each mutant in its own copy; (one result per mutant, baseline seconds)."""
    files = tracked_files()
    results = []
    with tempfile.TemporaryDirectory(prefix="cpg-mutants-") as tmp:
        base = Path(tmp) / "baseline"
        make_copy(base, files)
        check_imports_from(base)
        args = selection(chosen)
        print(f"baseline: {' '.join(args)} ...", flush=True)
        b = run_tests(base, args, timeout_s)
        shutil.rmtree(base)
        unfit = {t: s for t in dict.fromkeys(t for m in chosen for t in m.tests) if (s := status(t, b.tests)) != "passed"}
        print(f"baseline in {b.seconds:.0f} s: " + ("every named test passes" if not unfit else
              "named tests that do not pass: " + ", ".join(f"{t} {s}" for t, s in unfit.items())), flush=True)
        if unfit and b.tail:
            print(b.tail, flush=True)
        for i, m in enumerate(chosen, 1):
            r = {"name": m.name, "key": m.key, "rule": m.rule, "fault": m.fault, "tests": list(m.tests),
                 "also": list(m.also)}
            bad = [t for t in m.tests if t in unfit]
            problem = None
            if bad:
                r.update(outcome="error: on the baseline " + ", ".join(f"{t} {unfit[t]}" for t in bad))
            else:
                copy = Path(tmp) / m.name
                make_copy(copy, files)
                problem = apply(copy, m)
                if problem:
                    r.update(outcome="stale", detail=problem)
                else:
                    r.update(judge(m, run_tests(copy, selection([m]), timeout_s), b.tests))
                shutil.rmtree(copy)
            results.append(r)
            extra = f" by {', '.join(r['killed_by'])}" if r.get("killed_by") else f": {problem}" if problem else ""
            also = f"; other tests failed: {', '.join(r['also_failed'])}" if r.get("also_failed") else ""
            print(f"[{i}/{len(chosen)}] {m.name}: {r['outcome']}{extra}{also}"
                  + (f" ({r['seconds']:.0f} s)" if "seconds" in r else ""), flush=True)
    return results, b.seconds


# -- docs/testing.md's table -----------------------------------------------------------------------------
def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def split_row(line: str) -> list[str]:
    """The cells of a markdown table row, unescaped."""
    cells = re.split(r"(?<!\\)\|", line.strip())[1:-1]
    return [c.strip().replace("\\|", "|") for c in cells]


def named_cell(cell: str) -> list[str]:
    """The test ids of a table's named-tests cell."""
    return [t.strip().strip("`") for t in cell.split("<br>") if t.strip()]


def outcome_text(r: dict) -> str:
    also = r.get("also_failed") or []
    return r["outcome"] + (f" (other tests failed too: {len(also)})" if also else "")


def table_lines(mutants, outcomes: dict[str, str], header: str) -> list[str]:
    lines = [TABLE_BEGIN, header, "",
             "| safety rule | mutant: fault | named tests (one failing is a kill) | last full run |", "|---|---|---|---|"]
    for m in mutants:
        tests = "<br>".join(f"`{t}`" for t in m.tests)
        lines.append(f"| {_cell(m.rule)} | `{m.name}`: {_cell(m.fault)} | {tests} | "
                     f"{_cell(outcomes.get(m.name, 'not run yet'))} |")
    return lines + [TABLE_END]


def table_block(text: str) -> tuple[int, int, list[str]]:
    """(first line, line after the last, the lines) of the marked table in ``text``."""
    lines = text.splitlines()
    try:
        a, b = lines.index(TABLE_BEGIN), lines.index(TABLE_END)
    except ValueError:
        raise SystemExit(f"{DOCS.relative_to(ROOT)} has no marked mutants table ({TABLE_BEGIN} ... {TABLE_END})")
    return a, b + 1, lines[a:b + 1]


def table_rows(block: list[str]) -> list[list[str]]:
    """The body rows of the table in ``block`` (header and rule lines left out), as cells."""
    rows = [split_row(ln) for ln in block if ln.startswith("|")]
    return rows[2:]


def write_table(mutants=MUTANTS, docs: Path = DOCS, results: Path = FULL_JSON) -> None:
    """docs/testing.md's table from ``mutants``, with the outcomes of the last full run (``results``):
    a mutant changed since (or not in it) keeps the outcome the table showed, if its tests are unchanged."""
    text = docs.read_text(encoding="utf-8")
    a, b, old = table_block(text)
    before = {row[1].split("`")[1]: row for row in table_rows(old) if "`" in row[1]}
    header = next((ln for ln in old[1:] if ln.startswith("Last full run")), "Last full run: none yet.")
    outcomes = {}
    run = json.loads(results.read_text()) if results.is_file() else None
    for m in mutants:
        prev = before.get(m.name)
        if prev is not None and named_cell(prev[2]) == list(m.tests):
            outcomes[m.name] = prev[3]
    if run is not None:
        header = (f"Last full run: {run['date']}, commit {run['commit'][:10]}"
                  + (" with uncommitted changes" if run["changes"] else "") + f", baseline {run['baseline_s']:.0f} s.")
        for r in run["mutants"]:
            m = next((m for m in mutants if m.name == r["name"]), None)
            if m is not None:
                outcomes[m.name] = outcome_text(r) if r["key"] == m.key else "not run since it changed"
    lines = text.splitlines()
    lines[a:b] = table_lines(mutants, outcomes, header)
    docs.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-k", default="", help="run only the mutants whose name contains this text "
                    "(several: comma-separated)")
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests; run nothing")
    ap.add_argument("--table", action="store_true", help=f"write the table in {DOCS.relative_to(ROOT)} "
                    f"(outcomes from {FULL_JSON.relative_to(ROOT)}); run nothing")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run (default 900)")
    ap.add_argument("--json", type=Path, help=f"where to write the results (default {FULL_JSON.relative_to(ROOT)}, "
                    f"with -k {PARTIAL_JSON.relative_to(ROOT)})")
    args = ap.parse_args(argv)
    if args.table:
        write_table()
        return 0
    chosen = [m for m in MUTANTS if any(k in m.name for k in args.k.split(","))]
    if not chosen:
        ap.error(f"no mutant name contains {args.k!r}; names: {', '.join(m.name for m in MUTANTS)}")
    if args.list:
        for m in chosen:
            print(f"{m.name}: {m.rule}\n    fault: {m.fault}\n    named tests: {' '.join(m.tests)}"
                  + (f"\n    also: {' '.join(m.also)}" if m.also else ""))
        return 0
    head, changes = git_state()
    date = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    results, baseline_s = run_mutants(chosen, args.timeout)
    print("\n| mutant | outcome | killed by | other tests failed |\n|---|---|---|---|")
    for r in results:
        print(f"| {r['name']} | {_cell(r['outcome'])} | {' '.join(r.get('killed_by', []))} | "
              f"{' '.join(r.get('also_failed', []))} |")
    out = args.json or (PARTIAL_JSON if args.k else FULL_JSON)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"date": date, "commit": head, "changes": changes, "full": not args.k,
                               "baseline_s": round(baseline_s, 1), "mutants": results}, indent=1))
    print(f"results in {out}" + ("; `python tools/mutants.py --table` puts them in the docs" if not args.k else ""))
    if any(r["outcome"] == "stale" or r["outcome"].startswith("error: on the baseline") for r in results):
        return 2
    return 0 if all(r["outcome"] == "killed" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
