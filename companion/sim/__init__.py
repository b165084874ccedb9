"""A kinematic stand-in for SITL that speaks real MAVLink over UDP.

The simulator is the autopilot (system 1, component 1, ArduPilot copter or
plane). It talks through :mod:`companion.link` like any other peer, so the
companion under test cannot tell it from SITL at the message level.

Frames and units
----------------
* Truth state is kept in ENU metres about ``SimConfig.origin`` (the planner's
  graph origin when the two are the same), velocities m/s, ``psi`` rad from
  east CCW. Home is the start point at ground level (``origin.alt_m``).
* The EKF origin (GPS_GLOBAL_ORIGIN, the frame of SET_POSITION_TARGET_LOCAL_NED)
  is ``SimConfig.ekf_origin`` and may differ from ``origin``. LOCAL_NED x, y are
  read as ArduCopter reads them, metres north/east of the EKF origin in
  ArduPilot's ``Location`` arithmetic (:mod:`companion.ap_location`, which the
  companion does not use), not the WGS84 tangent plane.
* Telemetry: GLOBAL_POSITION_INT vx/vy/vz are the ground velocity in NED axes;
  hdg is the yaw (nose), not the course.

Modules
-------
* :mod:`~companion.sim.simulator`: :class:`Simulator` (truth state, stepping, pushes), :class:`SimThread`;
* :mod:`~companion.sim.vehicles`: the copter and plane models and their parameters;
* :mod:`~companion.sim.wind`: the disturbances;
* :mod:`~companion.sim.face`: the MAVLink face, what it obeys and streams;
* :mod:`~companion.sim.missions`: the mission protocol's server side;
* :mod:`~companion.sim.cli`: ``companion sim`` (also ``python -m companion.sim``).

Stepping, time and lock-step runs: :mod:`companion.sim.simulator`.
"""

from companion.sim.cli import build_parser, config_from_args, sim_main
from companion.sim.simulator import DEFAULT_ORIGIN, SimConfig, Simulator, SimThread, VehicleState
from companion.sim.vehicles import CopterParams, PlaneParams
from companion.sim.wind import WindConfig

__all__ = ["Simulator", "SimConfig", "WindConfig", "CopterParams", "PlaneParams", "VehicleState", "SimThread",
           "sim_main", "build_parser", "config_from_args", "DEFAULT_ORIGIN"]
