"""Poses E = (s, ṡ) of the paper and the one place where headings are converted.

Conventions
-----------
* ``east_m``, ``north_m``, ``up_m``: local ENU metres about the airspace origin.
* ``psi``: the paper's direction angle ψ, radians, measured from the x (east)
  axis, counter-clockwise, wrapped to (-π, π].
* compass heading: degrees from north, clockwise, in [0, 360) — what pilots,
  ground stations and MAVLink ``hdg`` use.

``psi = π/2 - radians(compass)`` and back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cpgplan.errors import CpgError


def wrap_angle(a):
    """Wrap radians to (-π, π]; works on scalars and arrays."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    w = np.where(w == -np.pi, np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def compass_deg_to_psi(hdg_deg):
    """Compass heading (deg, from north, clockwise) → ψ (rad, from east, CCW)."""
    return wrap_angle(np.pi / 2.0 - np.radians(hdg_deg))


def psi_to_compass_deg(psi):
    """ψ (rad, from east, CCW) → compass heading in degrees, [0, 360)."""
    h = np.mod(90.0 - np.degrees(psi), 360.0)
    return float(h) if np.ndim(h) == 0 else h


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A 2-D position-direction pair E = (s, ṡ/|ṡ|) in the local ENU frame."""

    east_m: float
    north_m: float
    psi: float  # rad, from east, counter-clockwise

    @classmethod
    def from_compass(cls, east_m: float, north_m: float, heading_deg: float) -> "Pose2D":
        return cls(float(east_m), float(north_m), compass_deg_to_psi(heading_deg))

    @classmethod
    def from_paper(cls, x_m: float, y_m: float, psi_deg: float) -> "Pose2D":
        """From the paper's (x, y, ψ) with ψ in degrees from the x axis, CCW."""
        return cls(float(x_m), float(y_m), wrap_angle(math.radians(psi_deg)))

    @property
    def heading_deg(self) -> float:
        """Compass heading in degrees (from north, clockwise)."""
        return psi_to_compass_deg(self.psi)

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.east_m, self.north_m])

    def __str__(self) -> str:
        return f"(E {self.east_m:.1f} m, N {self.north_m:.1f} m, hdg {self.heading_deg:.1f}°)"


@dataclass(frozen=True, slots=True)
class Pose3D:
    """A 3-D pose: ENU position (m), direction ψ (rad from east, CCW) and flight-path angle γ (rad, up > 0)."""

    east_m: float
    north_m: float
    up_m: float
    psi: float
    gamma: float = 0.0

    @classmethod
    def from_compass(cls, east_m: float, north_m: float, up_m: float, heading_deg: float,
                     gamma_deg: float = 0.0) -> "Pose3D":
        return cls(float(east_m), float(north_m), float(up_m), compass_deg_to_psi(heading_deg),
                   math.radians(gamma_deg))

    @classmethod
    def from_paper(cls, x_m: float, y_m: float, z_m: float, psi_deg: float) -> "Pose3D":
        """From the paper's (x, y, z, ψ): ψ in degrees from the x axis, CCW."""
        return cls(float(x_m), float(y_m), float(z_m), wrap_angle(math.radians(psi_deg)))

    @property
    def horizontal(self) -> Pose2D:
        return Pose2D(self.east_m, self.north_m, self.psi)

    @property
    def heading_deg(self) -> float:
        return psi_to_compass_deg(self.psi)

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.east_m, self.north_m])

    def __str__(self) -> str:
        g = f", γ {math.degrees(self.gamma):.1f}°" if self.gamma else ""
        return (f"(E {self.east_m:.1f} m, N {self.north_m:.1f} m, U {self.up_m:.1f} m, "
                f"hdg {self.heading_deg:.1f}°{g})")


# -- text: the poses of the command lines (`cpgplan --from`, `companion --target`) --------------
def parse_pose(text: str, geo: bool = False, origin=None) -> Pose2D:
    """``E,N,HDG`` (m, m, compass deg) or, with ``geo``, ``LAT,LON,HDG`` → Pose2D."""
    try:
        a, b, h = (float(v) for v in text.split(","))
    except ValueError:
        what = "LAT,LON,HEADING" if geo else "EAST,NORTH,HEADING"
        raise CpgError(f"pose {text!r}: expected {what} as three comma-separated numbers") from None
    if not all(np.isfinite([a, b, h])):
        raise CpgError(f"pose {text!r}: values must be finite numbers")
    if geo:
        if not (-90 <= a <= 90 and -180 <= b <= 180):
            raise CpgError(f"pose {text!r}: latitude must be in [-90, 90] and longitude in [-180, 180]")
        e, n, _ = origin.to_enu(a, b)
        a, b = float(e), float(n)
    return Pose2D.from_compass(a, b, h)


def parse_pose_nd(text: str, dims: int, geo: bool = False, origin=None):
    """A pose for a ``dims``-D graph: ``E,N,HDG`` → Pose2D, ``E,N,U,HDG`` → Pose3D (``geo``: LAT,LON first)."""
    parts = text.split(",")
    if dims == 2:
        if len(parts) == 4:
            raise CpgError(f"pose {text!r}: this is a 2-D graph (no altitude layers): give EAST,NORTH,HEADING, "
                           "or build a 3-D graph (a config with [vertical]) for EAST,NORTH,UP,HEADING")
        return parse_pose(text, geo, origin)
    if len(parts) != 4:
        what = "LAT,LON,UP,HEADING" if geo else "EAST,NORTH,UP,HEADING"
        raise CpgError(f"pose {text!r}: this is a 3-D graph: expected {what} as four comma-separated numbers "
                       "(UP in m above the origin's altitude)")
    try:
        a, b, u, h = (float(v) for v in parts)
    except ValueError:
        raise CpgError(f"pose {text!r}: expected four comma-separated numbers") from None
    if not all(np.isfinite([a, b, u, h])):
        raise CpgError(f"pose {text!r}: values must be finite numbers")
    p2 = parse_pose(f"{a},{b},{h}", geo, origin)
    return Pose3D(p2.east_m, p2.north_m, u, p2.psi)
