"""The dialogue with the autopilot: its parameters, the speed limits they give, the telemetry streams
and the mode (GUIDED / OFFBOARD, arm, takeoff) the loop asks for, and the profile it flies."""

from __future__ import annotations

import dataclasses

from companion import messages as M
from companion.core.base import (
    COPTER_ACCEL_SHARE,
    COPTER_LAT_ACCEL_SHARE,
    COPTER_PARAMS,
    COPTER_SPEED_SHARE,
    COPTER_VERT_ACCEL_SHARE,
    OFFBOARD_PRESTREAM_S,
    PARAM_RETRY_S,
    PLANE_PARAMS,
)
from companion.errors import LinkError
from companion.link.commands import arm_command, set_mode_command, takeoff_command
from companion.profile import SpeedLimits


class AutopilotDialogue:
    """What :class:`~companion.core.loop.Companion` asks of the autopilot (a mixin)."""

    def _plane_param(self, name: str) -> float:
        return self.autopilot_params.get(name, getattr(self.s, PLANE_PARAMS[name]))

    def _wanted_params(self) -> tuple[str, ...]:
        if self.autopilot.autopilot != "ardupilot":
            return ()
        return tuple(PLANE_PARAMS) if self._profile() == "plane" else COPTER_PARAMS

    def _param_requests(self, t_ns: int) -> list:
        """Ask ArduPilot for the parameters the profiles use (see :meth:`speed_limits`,
        :meth:`carrot_point`), until all have come."""
        ap = self.autopilot
        missing = [name for name in self._wanted_params() if name not in self.autopilot_params]
        if not missing or (self._param_asked_ns is not None and t_ns - self._param_asked_ns < PARAM_RETRY_S * 1e9):
            return []
        self._param_asked_ns = t_ns
        return [M.ParamRequestRead(ap.system_id, ap.component_id, name) for name in missing]

    def speed_limits(self) -> SpeedLimits:
        """The speed profile's limits: the settings, and for an ArduCopter within a share of
        the WPNAV_SPEED / WPNAV_ACCEL its position controller shapes targets with (and of
        WPNAV_SPEED_UP / _DN / WPNAV_ACCEL_Z, its GUIDED vertical limits)."""
        s = self.s
        lim = SpeedLimits(s.cruise_speed_mps, s.accel_max_mps2, s.lat_accel_max_mps2, climb_max_mps=s.climb_max_mps,
                          descent_max_mps=s.descent_max_mps, vert_accel_max_mps2=s.vert_accel_max_mps2)
        if self._profile() != "copter":
            return lim
        ap = {k: v / 100.0 for k, v in self.autopilot_params.items() if k in COPTER_PARAMS}  # m/s, m/s²
        share = {"WPNAV_SPEED": ("cruise_mps", COPTER_SPEED_SHARE), "WPNAV_SPEED_UP": ("climb_max_mps", COPTER_SPEED_SHARE),
                 "WPNAV_SPEED_DN": ("descent_max_mps", COPTER_SPEED_SHARE),
                 "WPNAV_ACCEL_Z": ("vert_accel_max_mps2", COPTER_VERT_ACCEL_SHARE)}
        kw = {f: min(getattr(lim, f), k * ap[name]) for name, (f, k) in share.items() if name in ap}
        if "WPNAV_ACCEL" in ap:
            kw["accel_max_mps2"] = min(lim.accel_max_mps2, COPTER_ACCEL_SHARE * ap["WPNAV_ACCEL"])
            kw["lat_accel_max_mps2"] = min(lim.lat_accel_max_mps2, COPTER_LAT_ACCEL_SHARE * ap["WPNAV_ACCEL"])
        return dataclasses.replace(lim, **kw)

    def _telemetry_requests(self, t_ns: int) -> list:
        """Ask for the streams the loop reads until they come (see :mod:`companion.telemetry`)."""
        if not self.s.request_telemetry:
            return []
        out, notes = self.telemetry.tick(t_ns, self.autopilot)
        for note in notes:
            self._event(t_ns, "status", note.text)
            out.append(self._statustext(note.severity, note.status))
        return out

    def _mode_requests(self, t_ns: int) -> list:
        ap = self.autopilot
        if not self.s.request_mode or ap is None:
            return []
        out = []
        want = self._control_mode()
        if ap.autopilot == "px4" and want == "OFFBOARD":
            ready = self._stream_start_ns is not None and (t_ns - self._stream_start_ns) * 1e-9 >= OFFBOARD_PRESTREAM_S
        else:
            ready = True
        if ready and ap.mode != want and not self._mode_requested:
            self._mode_requested = True
            try:
                out.append(set_mode_command(ap, want))
                self._event(t_ns, "mode", f"requested mode {want}")
            except LinkError as e:  # the HEARTBEAT names a vehicle type without an ArduPilot mode table
                self._event(t_ns, "mode", f"cannot request mode {want}: {e}")
        if self.s.arm and not ap.armed and not self._armed_requested and ap.mode == want:
            out.append(arm_command(ap, True))
            if self._profile() == "copter" and ap.autopilot != "px4":
                # PX4 in OFFBOARD climbs to the streamed setpoint once armed: no NAV_TAKEOFF (which would
                # need the home altitude, PX4 reading param7 as AMSL)
                out.append(takeoff_command(ap, self.s.takeoff_alt_m))
            self._armed_requested = True
            self._event(t_ns, "mode", "requested arm and takeoff")
        return out

    def _control_mode(self) -> str:
        """The mode the companion flies the vehicle in: OFFBOARD (PX4 multicopter) or GUIDED."""
        ap = self.autopilot
        return "OFFBOARD" if ap is not None and ap.autopilot == "px4" and self._profile() == "copter" else "GUIDED"

    def _control_lost(self) -> bool:
        return self._had_control and self.autopilot.mode != self._control_mode()

    def _profile(self) -> str:
        if self.s.profile != "auto":
            return self.s.profile
        return "plane" if self.autopilot is not None and self.autopilot.vehicle == "plane" else "copter"

    def _ned_model(self) -> str:
        """How this autopilot maps its EKF NED to lat/lon: its own model (see companion.frames)."""
        if self.s.ned_model != "auto":
            return self.s.ned_model
        kind = self.autopilot.autopilot if self.autopilot is not None else "other"
        return {"ardupilot": "ardupilot", "px4": "px4"}.get(kind, "wgs84")
