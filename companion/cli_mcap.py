"""``companion convert`` and ``companion replay``: argparse front ends of :mod:`companion.replay`.

Exit codes: 0 success; 1 ``replay --expect-identical`` and the outputs differ;
2 bad arguments or unreadable files (the message says what to do).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from companion.errors import CompanionError
from cpgplan.errors import CpgError


def _graph(path: str):
    """A stored 2-D or 3-D graph."""
    from cpgplan.graph.storage3d import load_graph

    return load_graph(path)


def _target(text: str):
    """``E,N,HDG`` (a 2-D graph) or ``E,N,U,HDG`` (a 3-D one): m in the graph's ENU frame, compass degrees."""
    from cpgplan.poses import Pose2D, Pose3D

    try:
        v = [float(x) for x in text.split(",")]
        if len(v) not in (3, 4):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"--target: expected EAST_M,NORTH_M,HEADING_DEG (or EAST_M,NORTH_M,UP_M,"
                                         f"HEADING_DEG on a 3-D graph), got {text!r}") from None
    return Pose2D.from_compass(*v) if len(v) == 3 else Pose3D.from_compass(*v)


def _override(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--set: expected KEY=VALUE (e.g. replan_distance_m=30), got {text!r}")
    try:
        return key.strip(), json.loads(value)
    except json.JSONDecodeError:
        return key.strip(), value  # bare strings: --set profile=plane


def build_convert_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion convert", description=(
        "Convert a MAVLink telemetry log (.tlog: 8-byte big-endian µs timestamp + raw frame per record) into a "
        "companion MCAP. Every frame passes through unchanged on /mavlink/in; key messages get JSON and "
        "Foxglove channels."))
    p.add_argument("tlog", help="input .tlog file")
    p.add_argument("-o", "--output", required=True, help="output .mcap file (overwritten)")
    p.add_argument("--graph", default=None,
                   help="optional stored graph (.cpg.npz) whose airspace is added to the file (zones on the map)")
    return p


def convert_main(argv: list[str] | None = None) -> int:
    """Entry point for ``companion convert``; returns the exit code."""
    from companion.replay import convert

    args = build_convert_parser().parse_args(argv)
    try:
        airspace = _graph(args.graph).airspace if args.graph else None
        res = convert(args.tlog, args.output, airspace=airspace)
    except (CompanionError, CpgError, OSError) as e:
        print(f"companion convert: {e}", file=sys.stderr)
        return 2
    if not res:
        print(f"companion convert: {res.status.error}", file=sys.stderr)
        return 2
    span = (res.last_t_ns - res.first_t_ns) * 1e-9 if res.frames else 0.0
    print(f"{res.tlog}: {res.frames} frames over {span:.1f} s -> {res.mcap}")
    return 0


def build_replay_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion replay", description=(
        "Replay the telemetry of a companion MCAP (a recorded flight or a converted tlog) through a fresh "
        "companion on a simulated clock, as fast as the CPU allows, and compare its outputs and plans with the "
        "recorded ones."))
    p.add_argument("file", help="companion .mcap (from the recorder or `companion convert`)")
    p.add_argument("--graph", help="stored graph (.cpg.npz) to plan on; another graph than the "
                                                  "recorded one shows where the plans differ")
    p.add_argument("--target", type=_target, default=None,
                   help="target pose EAST_M,NORTH_M,HEADING_DEG, or EAST_M,NORTH_M,UP_M,HEADING_DEG on a 3-D graph "
                        "(m in the graph's ENU frame, UP above the origin's altitude; compass degrees); "
                        "default: the recorded target (required for a converted tlog)")
    p.add_argument("--set", dest="overrides", type=_override, action="append", default=[], metavar="KEY=VALUE",
                   help="override one companion setting (units in the key name, e.g. replan_distance_m=30, "
                        "cruise_speed_mps=8); repeatable")
    p.add_argument("-o", "--output", default=None, help="write the replayed run to this new .mcap")
    p.add_argument("--expect-identical", action="store_true",
                   help="exit 1 unless every non-heartbeat frame sent equals the recorded one")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of text")
    p.add_argument("--live", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                   help="play the recording into a Foxglove live view (default 127.0.0.1:8765) at --speed instead "
                        "of replanning it; needs the [live] extra (foxglove-sdk): pip install 'cpg-companion[live]'")
    p.add_argument("--speed", type=float, default=1.0, help="with --live: times the recorded pace (default 1)")
    return p


def replay_main(argv: list[str] | None = None) -> int:
    """Entry point for ``companion replay``; returns the exit code."""
    from companion.replay import read_recording, replay
    from companion.settings import CompanionSettings

    parser = build_replay_parser()
    args = parser.parse_args(argv)
    if args.live is not None:
        return _replay_live(args)
    if not args.graph:
        parser.error("the following arguments are required: --graph (or --live to watch the recording)")
    try:
        rec = read_recording(args.file)
        graph = _graph(args.graph)
        settings = rec.settings or CompanionSettings()
        if args.overrides:
            valid = CompanionSettings.from_dict(dict(args.overrides), source="--set")
            settings = dataclasses.replace(settings, **{k: getattr(valid, k) for k, _ in args.overrides})
        res = replay(args.file, graph, target=args.target, settings=settings, out=args.output, recording=rec)
    except (CompanionError, CpgError, OSError, ValueError) as e:
        print(f"companion replay: {e}", file=sys.stderr)
        return 2
    if args.json:
        t0 = rec.inbound[0][0] if rec.inbound else 0
        fd = res.first_divergence_ns
        print(json.dumps({
            "file": rec.path, "identical": res.identical, "ticks": res.ticks, "simulated_s": res.sim_s,
            "wall_s": res.wall_s, "speedup": res.speedup, "truncated": rec.truncated,
            "airspace_changed": res.airspace_changed,
            "first_divergence_s": None if fd is None else (fd - t0) * 1e-9,
            "replans_recorded": len(res.recorded_replans), "replans_replayed": len(res.replans),
            "replans_changed": [dataclasses.asdict(d) | {"delta_m": d.delta_m} for d in res.replan_diffs()],
        }, indent=1))
    else:
        print(res.summary())
    if res.recorder_status is not None and not res.recorder_status:
        print(f"companion replay: {res.recorder_status.error}", file=sys.stderr)
    if args.expect_identical and not res.identical:
        return 1
    return 0


def _replay_live(args) -> int:
    """``companion replay FILE --live``: the recording's channels into a live view, at --speed."""
    from companion.live import open_live, parse_address, replay_live
    from companion.replay import read_recording

    try:
        rec = read_recording(args.file)  # refuses what is not a companion MCAP, with the reason
        view = open_live(parse_address(args.live))
    except (CompanionError, CpgError, OSError, ValueError) as e:
        print(f"companion replay: {e}", file=sys.stderr)
        return 2
    print(f"live view: {view.url}; playing {rec.path} at x{args.speed:g} (Ctrl-C to stop)")
    try:
        n = replay_live(args.file, view, speed=args.speed)
        print(f"played {n} messages")
    except KeyboardInterrupt:
        print("stopped")
    except CompanionError as e:
        print(f"companion replay: {e}", file=sys.stderr)
        return 2
    finally:
        view.close()
    return 0


__all__ = ["convert_main", "replay_main", "build_convert_parser", "build_replay_parser"]
