"""``companion sim``: the simulator as a process (arguments, configuration, the real-time run)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from companion.errors import CompanionError
from companion.link import signing
from companion.sim.simulator import DEFAULT_ORIGIN, STREAM_POLICIES, SimConfig, Simulator
from companion.sim.vehicles import PlaneParams
from companion.sim.wind import WindConfig
from cpgplan.cliargs import fix_negative_values
from cpgplan.geodesy import GeoOrigin


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def _wind_arg(text: str) -> WindConfig:
    if text == "paper":
        return WindConfig.paper()
    if text == "none":
        return WindConfig()
    e, n = _floats(text, 2, "--wind")
    return WindConfig(constant_enu_mps=(e, n))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion sim", description=(
        "Kinematic ArduPilot copter/plane that speaks MAVLink 2 over UDP (system 1, component 1)."))
    p.add_argument("--connect", default="udpout:127.0.0.1:14550",
                   help="where to send MAVLink (default udpout:127.0.0.1:14550; the companion listens with udpin)")
    p.add_argument("--vehicle", choices=("copter", "plane"), default="copter", help="vehicle model")
    p.add_argument("--origin", default=f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg},{DEFAULT_ORIGIN.alt_m}",
                   help="local frame origin LAT,LON,ALT (deg, deg, m MSL); home is at its altitude")
    p.add_argument("--ekf-origin", default=None,
                   help="EKF origin LAT,LON,ALT (deg, deg, m MSL) sent as GPS_GLOBAL_ORIGIN (default: --origin)")
    p.add_argument("--start", default="0,0,0",
                   help="start E,N,HDG: metres east and north of the origin, compass heading in degrees")
    p.add_argument("--alt", type=float, default=50.0, help="start altitude above home, m (0 = on the ground)")
    p.add_argument("--mode", default="GUIDED", help="initial flight mode name (ArduCopter/ArduPlane), e.g. GUIDED")
    p.add_argument("--disarmed", action="store_true", help="start disarmed (default: armed)")
    p.add_argument("--wind", default="none",
                   help="paper (-0.1 m per m flown on E and N) | none | E,N constant wind in m/s (ENU)")
    p.add_argument("--gust-seed", type=int, default=None, help="enable seeded gusts with this seed (deterministic)")
    p.add_argument("--gust-sigma", type=float, default=1.0, help="gust RMS per axis in m/s (with --gust-seed)")
    p.add_argument("--gust-up-sigma", type=float, default=0.0,
                   help="vertical gust RMS in m/s (with --gust-seed; default 0: horizontal gusts only)")
    p.add_argument("--rate", type=float, default=20.0, help="GLOBAL_POSITION_INT and ATTITUDE rate, Hz (>= 10)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="simulated seconds per real second (> 1 runs faster than real time)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--airspeed", type=float, default=PlaneParams().airspeed_mps, help="plane airspeed, m/s")
    p.add_argument("--max-bank", type=float, default=PlaneParams().max_bank_deg, help="plane bank limit, degrees")
    p.add_argument("--streams", choices=STREAM_POLICIES, default="requested",
                   help="requested: GLOBAL_POSITION_INT/ATTITUDE only once asked, as on an ArduPilot secondary "
                        "port (default); always: streamed unasked, as on PX4's onboard link")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: sign what the sim sends and refuse unsigned or wrongly signed frames; "
                        "FILE holds the 32-byte key as 64 hex digits or one passphrase line (hashed with SHA-256, "
                        "as MAVProxy's `signing setup` does)")
    return p


def config_from_args(args: argparse.Namespace) -> SimConfig:
    origin = GeoOrigin(*_floats(args.origin, 3, "--origin"))
    ekf = GeoOrigin(*_floats(args.ekf_origin, 3, "--ekf-origin")) if args.ekf_origin else None
    e, n, hdg = _floats(args.start, 3, "--start")
    wind = _wind_arg(args.wind)
    if args.gust_seed is not None:
        wind = replace(wind, gust_sigma_mps=args.gust_sigma, gust_seed=args.gust_seed, gust_up_sigma_mps=args.gust_up_sigma)
    return SimConfig(vehicle=args.vehicle, origin=origin, ekf_origin=ekf, start_east_m=e, start_north_m=n,
                     start_heading_deg=hdg, start_alt_m=args.alt, armed=not args.disarmed, mode=args.mode.upper(),
                     position_rate_hz=args.rate, wind=wind, streams=args.streams,
                     plane=PlaneParams(airspeed_mps=args.airspeed, max_bank_deg=args.max_bank))


def sim_main(argv: list[str] | None = None) -> int:
    """Entry point for ``companion sim``; returns the process exit code."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(fix_negative_values(argv, ("--start", "--origin", "--ekf-origin", "--wind")))
    if args.rate < 10.0:
        parser.error(f"--rate {args.rate} Hz is too slow: the replanner needs GLOBAL_POSITION_INT at >= 10 Hz")
    try:
        cfg = config_from_args(args)
    except argparse.ArgumentTypeError as e:
        parser.error(str(e))
    try:
        key = signing.read_signing_key(args.signing_key) if args.signing_key else None
        with Simulator.open(args.connect, cfg, signing_key=key) as sim:
            print(f"sim: {cfg.vehicle} in {cfg.mode} at E{cfg.start_east_m:.0f} N{cfg.start_north_m:.0f} "
                  f"alt {cfg.start_alt_m:.0f} m, sending to {args.connect} (x{args.time_scale} real time"
                  f"{', signed' if key else ''})", file=sys.stderr)
            sim.run_realtime(args.time_scale, args.duration)
    except KeyboardInterrupt:
        return 0
    except CompanionError as e:
        print(f"companion sim: {e}", file=sys.stderr)
        return 2
    return 0
