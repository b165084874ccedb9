"""`companion`: fly CPG trajectories beside an autopilot over MAVLink.

* ``companion run``: beside a real autopilot (or SITL) on a MAVLink link;
* ``companion sim``: the internal kinematic simulator (a SITL stand-in);
* ``companion demo``: both on loopback, the paper's wind-disturbed urban mission (Fig. 9).

Targets are ``EAST,NORTH,HEADING`` (local ENU metres, compass degrees) or,
with ``--target-geo``, ``LAT,LON,HEADING`` (WGS84 degrees). On a 3-D graph they
carry an altitude: ``EAST,NORTH,UP,HEADING`` (UP m above the config origin's
altitude, the graph's reference) or ``LAT,LON,ALT_MSL,HEADING`` (m above sea level).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from companion.cli_demo import DEFAULT_CONFIG, cmd_demo
from companion.cli_run import cmd_run
from companion.errors import CompanionError
from cpgplan.cliargs import fix_negative_values
from cpgplan.errors import CpgError

log = logging.getLogger("companion")
LIVE_HELP = ("serve the flight live to Foxglove (WebSocket, ws://HOST:PORT; default 127.0.0.1:8765, loopback "
             "only); needs the [live] extra (foxglove-sdk): pip install 'cpg-companion[live]'")
POSE_FLAGS = ("--target", "--target-geo")  # values may start with '-' (west, south)
POPUP_HELP = ("watch this folder for pop-up no-fly zones: each airspace file (GeoJSON, .plan fence, ...) "
              "written into it (atomically: write a dot-file, then rename it) closes the graph's arcs its zones "
              "touch, with the margin, and the companion replans around them at once; deleting the file lifts them")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description=__doc__.split("\n\n")[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log every event")
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="fly beside an autopilot over MAVLink")
    r.add_argument("--config", required=True, help="TOML config (airspace, [companion] settings)")
    r.add_argument("--zones", action="append", default=[], metavar="FILE", help="as for `cpgplan build`")
    r.add_argument("--graph", help="graph file built for the same airspace (optional with --fence-from-autopilot "
                                   "--build-if-needed)")
    r.add_argument("--fence-from-autopilot", action="store_true",
                   help="download the fence (MAV_MISSION_TYPE_FENCE) and use it as the airspace: its inclusion polygon "
                        "is the domain, its exclusions the zones (the config gives origin, margin, node and arc rules); "
                        "a graph built for another fence is refused")
    r.add_argument("--build-if-needed", action="store_true",
                   help="with --fence-from-autopilot: build (and cache in --graph-cache) a graph for the fence when "
                        "--graph is missing or was built for another one")
    r.add_argument("--graph-cache", default="graphs", metavar="DIR",
                   help="where --build-if-needed keeps graphs, named by the fence's airspace hash (default ./graphs)")
    r.add_argument("--mission-from-autopilot", action="store_true",
                   help="fly the autopilot's mission (its NAV_WAYPOINT items, in order) instead of --target")
    r.add_argument("--mission", metavar="FILE", help="fly the NAV_WAYPOINT items of a QGroundControl .plan or a "
                                                      "QGC WPL 110 .waypoints mission")
    r.add_argument("--skip-blocked-items", action="store_true",
                   help="leave out mission waypoints inside a zone's margin (default: refuse the mission)")
    r.add_argument("--connect", default="udpin:127.0.0.1:14550",
                   help="udpin:HOST:PORT | udpout:HOST:PORT | tcp:HOST:PORT | /dev/ttyX[,BAUD] (default "
                        "udpin:127.0.0.1:14550: loopback only; udpin:0.0.0.0:14550 listens on every interface)")
    r.add_argument("--target", metavar="E,N[,U],HDG", help="target pose: east m, north m, compass heading deg; on a "
                   "3-D graph also up m (above the config origin's altitude)")
    r.add_argument("--target-geo", metavar="LAT,LON[,ALT],HDG", help="target pose in WGS84 degrees; on a 3-D graph "
                   "also the altitude, m above sea level")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a [companion] setting of the config, e.g. --set cruise_speed_mps=22 (repeatable)")
    r.add_argument("--clock", choices=("wall", "autopilot"), help="loop clock (default: the config's, wall)")
    r.add_argument("--request-mode", action="store_true", help="ask for GUIDED (ArduPilot) / OFFBOARD (PX4)")
    r.add_argument("--arm", action="store_true", help="arm and take off if disarmed (implies --request-mode)")
    r.add_argument("--duration", type=float, help="stop after this many seconds of loop time")
    r.add_argument("--exit-on-arrival", action="store_true", help="exit once the target is reached")
    r.add_argument("--record", metavar="FILE.mcap",
                   help="flight recording (default: flights/flight-YYYYmmdd-HHMMSS.mcap)")
    r.add_argument("--no-record", action="store_true", help="do not record the flight")
    r.add_argument("--live", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                   help=LIVE_HELP)
    r.add_argument("--popup-dir", metavar="DIR", help=POPUP_HELP)
    r.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign every frame sent and refuse unsigned or wrongly signed ones; "
                        "FILE holds the 32-byte key as 64 hex digits or one passphrase line (hashed with SHA-256, "
                        "as MAVProxy's `signing setup` does). Overrides the config's signing_key_file "
                        "(relative to the config's folder); the link id is signing_link_id (0)")
    r.set_defaults(func=cmd_run)

    for name, text in (("sim", "the internal kinematic simulator (SITL stand-in); see `companion sim -h`"),
                       ("convert", "convert a .tlog into a companion MCAP; see `companion convert -h`"),
                       ("replay", "replay an MCAP or tlog through the planner; see `companion replay -h`")):
        sub.add_parser(name, help=text, add_help=False).set_defaults(func=None)

    d = sub.add_parser("demo", help="simulator + companion on loopback: the wind-disturbed urban mission")
    d.add_argument("--config", default=None, help="config whose first [[query]] is flown "
                   f"(default: the shipped configs/{DEFAULT_CONFIG}.toml)")
    d.add_argument("--scenario", metavar="NAME", help="the shipped config configs/NAME.toml, e.g. paper_3d: the paper's "
                   "Fig. 10 waypoints on the 3-D graph (writes out/demo_flight_NAME.png)")
    d.add_argument("--out", default="out", help="output folder (default ./out)")
    d.add_argument("--wind", choices=("paper", "none"), default="paper",
                   help="paper: -0.1 m per metre flown on east and north, uncompensated along the path")
    d.add_argument("--time-scale", type=float, default=10.0, help="simulated seconds per wall second")
    d.add_argument("--timeout", type=float, default=None, help="give up after this many simulated seconds "
                   "(default 400; 3-D: twice the plan's flight time at cruise speed + 300)")
    d.add_argument("--no-replan", action="store_true", help="fly the first plan only (shows the drift)")
    d.add_argument("--no-record", action="store_true", help="do not write out/demo_flight.mcap")
    d.add_argument("--popup-dir", metavar="DIR", help=POPUP_HELP)
    d.add_argument("--live", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                   help=LIVE_HELP)
    d.set_defaults(func=cmd_demo)
    return p


def _stop_on_sigterm(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:
        from companion.sim.cli import sim_main

        return sim_main(argv[1:])
    if argv[:1] == ["convert"]:
        from companion.cli_mcap import convert_main

        return convert_main(argv[1:])
    if argv[:1] == ["replay"]:
        from companion.cli_mcap import replay_main

        return replay_main(argv[1:])
    args = build_parser().parse_args(fix_negative_values(argv, POSE_FLAGS))
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(message)s")
    signal.signal(signal.SIGTERM, _stop_on_sigterm)  # `kill`, systemd: stop as Ctrl-C does, closing the log
    try:
        return args.func(args)
    except (CpgError, CompanionError) as e:
        print(f"companion: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
