"""The companion's control loop as a pure state machine (paper Sec. III.B steps 1–5).

Inputs are typed MAVLink messages with their receive time and the loop time;
outputs are typed messages to send and :class:`Event` records. The same
object runs beside a real autopilot (:mod:`companion.runner`), in lock step
with the simulator, and in replay, so all three behave identically.

Per tick (``setpoint_rate_hz``):

1. telemetry older than ``stale_telemetry_s`` → HOLD (stop advancing) or
   stop streaming, announced with STATUSTEXT;
2. every ``replan_distance_m`` flown (and at start, and after a hold): the
   measured pose, predicted forward by ``planning_latency_s``, is joined to the
   cached goal through the stored graph (:meth:`cpgplan.query.planner.Planner.replan`);
   no admissible path → HOLD at a point outside every margin, retry;
3. a setpoint sampled from the trajectory is checked against the airspace and
   sent through the output profile (copter: position+velocity+acceleration
   targets; plane: a DO_REPOSITION carrot ahead on the path);
4. within ``target_tolerance_m`` of the target → HOLD at the target.

On a 3-D graph (:class:`cpgplan.query.planner3d.Planner3D`, paper Sec. V.C) the same loop flies in 3-D:
the measured pose has its altitude (GLOBAL_POSITION_INT ``alt`` minus the config origin's
altitude: the graph's altitude reference) and flight-path angle, setpoints take the
trajectory's altitude, climb rate and vertical acceleration, every check is against the zones
at their altitude bands (:mod:`companion.space`), and distances (arrival, replanning) are 3-D.

Modules
-------
* :mod:`~companion.core.loop`: :class:`Companion`: its inputs, the tick (steps 1-4) and the work after it;
* :mod:`~companion.core.replanning`: replans (step 2), failed replans, pop-up zones;
* :mod:`~companion.core.holds`: holds and recovery (stale telemetry, margins, arrival);
* :mod:`~companion.core.gate`: the one check of every point sent and of the way the vehicle flies to it;
* :mod:`~companion.core.tracking`: the measured tracking error and the near-margin speed cap;
* :mod:`~companion.core.wind`: the wind limit: a route is not started in a wind above ``max_wind_mps``;
* :mod:`~companion.core.output`: the setpoint check and the copter / plane output profiles (step 3);
* :mod:`~companion.core.autopilot`: parameters, speed limits, telemetry and mode requests;
* :mod:`~companion.core.targets`: mission legs, targets from the ground station;
* :mod:`~companion.core.position`: the vehicle in the flight space (clearances, altitudes);
* :mod:`~companion.core.base`: the states, events and tuning constants.
"""

from companion.core.base import HOVER_DEPARTURES, PARAM_RANGES, Event, State
from companion.core.loop import Companion

__all__ = ["Companion", "Event", "State", "HOVER_DEPARTURES", "PARAM_RANGES"]
