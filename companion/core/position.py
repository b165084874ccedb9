"""Where the vehicle is in the flight space: clearances, altitudes, flight-path angles, distance to the target."""

from __future__ import annotations

import math

import numpy as np

from companion.core.base import (
    START_GAMMA_SHARE,
    State,
)
from companion.streamer import Setpoint


class Position:
    """The geometry helpers of :class:`~companion.core.loop.Companion` (a mixin)."""

    # -- helpers -----------------------------------------------------------------
    def _clearance(self, xyz: np.ndarray) -> float:
        """Signed clearance (m) of one ENU point (3,) (see :meth:`FlightSpace.clearance`: its sign is
        always right; 2-D ignores the altitude)."""
        return float(self.space.clearance(xyz)[0])

    def _vehicle_xyz(self) -> np.ndarray:
        """The measured position (3,) ENU m; in 2-D at the flight altitude; in 3-D within
        ``altitude_limit_slack_m`` of an altitude limit, on it (see :meth:`FlightSpace.within_limits`)."""
        p = self.pose
        xyz = np.array([p.east_m, p.north_m, p.up_m if self.space.dims == 3 else self._up()])
        return self.space.within_limits(xyz, self.s.altitude_limit_slack_m)[0]

    def _setpoint_xyz(self, sp: Setpoint) -> np.ndarray:
        return np.array([sp.east_m, sp.north_m, sp.up_m])

    def _path_vertical(self, xyz: np.ndarray) -> tuple[float, float] | None:
        """(altitude m, flight-path angle rad) of the 3-D trajectory being flown at the vehicle's
        projection, when the vehicle is within half a margin of that altitude; else None.

        A replan while tracking starts there, not at the measured altitude: the setpoint leads
        the vehicle along the path (up to ``MAX_LEAD_M``), so on a climb the vehicle is about
        lead · tan γ above the path where it is, and a start at the measured altitude would add
        that offset at every replan (the flown path steepening replan after replan). The
        autopilot's own altitude loop takes out what is left."""
        st = self.streamer
        if self.space.dims == 2 or st.traj3 is None or self.state is not State.FLYING or st.last is None \
                or st.last.hold:
            return None
        s_v = st.nearest_s(xyz[:2])
        z, tg, _ = st.traj3.vertical([s_v])
        if abs(xyz[2] - float(z[0])) > self.space.margin_m / 2:
            return None
        return float(z[0]), self._start_gamma(math.atan(float(tg[0])))

    def _altitude_problem(self) -> str:
        """Why the measured altitude cannot be planned from (3-D: beyond the graph's altitude limits by
        more than ``altitude_limit_slack_m``), '' if it can."""
        return self.space.altitude_problem(self.pose.up_m, self.s.altitude_limit_slack_m)

    def _measured_gamma(self) -> float:
        """The measured flight-path angle (rad, up > 0) for a 3-D start pose: atan(v_up / ground
        speed), within ``START_GAMMA_SHARE`` of the graph's climb limit (the planner refuses
        steeper starts, and a copter's climb in place says nothing of its path); 0 below the
        course speed or in 2-D."""
        p = self.pose
        if self.space.dims == 2 or p.ground_speed_mps < self.s.min_course_speed_mps:
            return 0.0
        return self._start_gamma(math.atan2(p.v_up_mps, p.ground_speed_mps))

    def _start_gamma(self, gamma: float) -> float:
        """``gamma`` (rad) within ``START_GAMMA_SHARE`` of the graph's climb limit: a start pose's angle."""
        lim = START_GAMMA_SHARE * math.atan(self.space.max_climb_tan)
        return float(min(lim, max(-lim, gamma)))

    def _target_up(self) -> float:
        """The target's altitude (m): its own on a 3-D graph, the flight altitude on a 2-D one."""
        return float(self.target.up_m) if self.space.dims == 3 else self._up()

    def _up(self) -> float:
        return self._up_m if self._up_m is not None else 0.0

    def _distance_to_target(self) -> float:
        """Distance (m) from the vehicle to the target: 3-D on a 3-D graph, horizontal on a 2-D one."""
        d = math.hypot(self.pose.east_m - self.target.east_m, self.pose.north_m - self.target.north_m)
        if self.space.dims == 3:
            d = math.hypot(d, self.pose.up_m - self.target.up_m)
        return float(d)

    def _trajectory_end_off_target(self) -> float:
        """Distance (m) from the end of the trajectory being flown to the target (3-D on a 3-D graph):
        a trajectory that ends short of the target, whatever the lag of the vehicle behind its setpoint."""
        traj = self.streamer.traj
        end = self._path_xyz(np.array([traj.length_m]))[0]
        d = math.hypot(end[0] - self.target.east_m, end[1] - self.target.north_m)
        if self.space.dims == 3:
            d = math.hypot(d, end[2] - self.target.up_m)
        return float(d)

    def _on_final_leg(self) -> bool:
        """Less than a replan distance of the trajectory left, and it ends at the target: no distance
        replan then. One made a few metres before arrival starts from a pose whose heading is a little
        off the target's and can only join it by a loop (the small scenario: 666 m, flown for minutes
        instead of the last 10 m); the margin checks still replan when the vehicle drifts."""
        st = self.streamer
        return bool(st.active and st.remaining_m() < self.s.replan_distance_m
                    and self._trajectory_end_off_target() <= self.s.target_tolerance_m)

