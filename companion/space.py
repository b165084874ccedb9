"""The operational space Δ as the loop sees it: a 2-D graph's (one flight altitude) or a 3-D graph's
(zones with altitude bands, altitude limits; paper Sec. V.C).

One interface for :mod:`companion.core`: signed clearances of ENU points (n, 3) m about the
graph origin, the nearest point with a wanted clearance, and the planner's pose type. In 2-D
the altitude of a point is ignored; in 3-D it is metres above the config origin's altitude, the
graph's altitude reference (:mod:`cpgplan.airspace.volumes`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cpgplan.airspace.planar import Airspace
from cpgplan.airspace.volumes import Airspace3D
from cpgplan.graph.storage3d import CoreGraph3D
from cpgplan.poses import Pose2D, Pose3D

CLEARANCE_REACH_M = 1000.0  # 3-D clearances are exact below this (larger ones are lower bounds), m
ESCAPE_RING_POINTS = 48
WAY_STRIDE = 16  # a way's clearance is measured at every 16th sample first (see FlightSpace.way_clearance)


@dataclass(frozen=True, eq=False)
class FlightSpace:
    """Δ of one stored graph; ``airspace`` is the plan view (every zone's footprint: plots, records)."""

    graph: object
    airspace: Airspace
    airspace3d: Airspace3D | None
    restrictions: tuple = ()  # pop-up zones (cpgplan.query.restrictions.Restriction), 2-D graphs

    @classmethod
    def of(cls, graph) -> "FlightSpace":
        if isinstance(graph, CoreGraph3D):
            return cls(graph, graph.airspace.base, graph.airspace)
        return cls(graph, graph.airspace, None)

    @property
    def dims(self) -> int:
        return 2 if self.airspace3d is None else 3

    @property
    def origin(self):
        return self.airspace.origin

    @property
    def margin_m(self) -> float:
        return self.airspace.margin_m

    def clearance(self, xyz) -> np.ndarray:
        """Signed clearance (n,) m of ENU points ``xyz`` (n, 3) (or (3,)): > 0 free.

        2-D: the plan-view clearance, a certified lower bound from the graph's grid where
        that proves the point free, else exact. 3-D: :meth:`Airspace3D.signed_distance`
        (zones above and below count; negative = minus the depth)."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        if self.airspace3d is not None:
            return self.airspace3d.signed_distance(xyz, CLEARANCE_REACH_M)
        lo, _ = self.graph.grid.bounds(xyz[:, :2])
        out = lo.astype(float, copy=True)
        exact = lo <= 0
        if exact.any():
            out[exact] = self.airspace.clearance(xyz[exact, :2])
        for r in self.restrictions:
            out = np.minimum(out, r.clearance(xyz[:, :2]))
        return out

    def way_clearance(self, ways, floor=-np.inf, stride: int = WAY_STRIDE) -> np.ndarray:
        """Certified lower bounds (m,) m of the clearance along polylines ``ways`` (m, k, 3) ENU m, good
        enough to tell whether each is above ``floor`` (m, scalar or (m,)).

        The clearance is 1-Lipschitz (a signed distance less a margin), so along a polyline of length Λ
        between samples a and b it is at least (c(a) + c(b) − Λ) / 2. It is measured first at every
        ``stride``-th sample; only the stretches whose bound is not above ``floor`` are measured at every
        sample (near zones), so a way through the open costs a few clearances. One call per level."""
        ways = np.asarray(ways, float)
        m, k = ways.shape[:2]
        floor = np.broadcast_to(np.asarray(floor, float), (m,))
        if k == 1:
            return self.clearance(ways.reshape(-1, 3))
        step = np.linalg.norm(np.diff(ways, axis=1), axis=2)  # (m, k-1)
        run = np.concatenate([np.zeros((m, 1)), np.cumsum(step, axis=1)], axis=1)  # polyline length, (m, k)
        idx = np.unique(np.r_[np.arange(0, k, max(stride, 1)), k - 1])
        c = self.clearance(ways[:, idx].reshape(-1, 3)).reshape(m, len(idx))
        bound = 0.5 * (c[:, 1:] + c[:, :-1] - (run[:, idx[1:]] - run[:, idx[:-1]]))  # (m, segments)
        wi, si = np.nonzero(bound <= floor[:, None])
        if len(wi):  # measure those stretches at every sample
            lo, hi = idx[si], idx[si + 1]
            counts = hi - lo + 1
            rows = np.repeat(wi, counts)
            cols = np.repeat(lo, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
            cf = self.clearance(ways[rows, cols])
            fine = 0.5 * (cf[1:] + cf[:-1] - step[rows[:-1], np.minimum(cols[:-1], k - 2)])
            last = np.cumsum(counts) - 1  # each stretch's last sample: no segment starts there (set below)
            fine[last[:-1]] = np.inf
            seg = np.repeat(np.arange(len(wi)), counts)[:-1]
            refined = np.full(len(wi), np.inf)
            np.minimum.at(refined, seg, fine)
            bound[wi, si] = refined
        return bound.min(axis=1)

    def within_limits(self, xyz, slack_m: float) -> np.ndarray:
        """``xyz`` (n, 3) with altitudes up to ``slack_m`` m beyond the altitude limits moved onto
        them (3-D; 2-D: unchanged): a measured altitude that far out is the autopilot's tracking
        error on a path that runs along a limit, not a flight out of Δ."""
        xyz = np.array(xyz, float).reshape(-1, 3)
        a3 = self.airspace3d
        if a3 is not None and slack_m > 0:
            z = xyz[:, 2]
            near = (z >= a3.floor_m - slack_m) & (z <= a3.ceiling_m + slack_m)
            xyz[near, 2] = np.clip(z[near], a3.floor_m, a3.ceiling_m)
        return xyz

    def escape_point(self, xyz, clearance_m: float) -> np.ndarray:
        """``xyz`` (3,) if its clearance is at least ``clearance_m`` m, else the point with the
        largest clearance among the first ones that have it on spheres of growing radius:
        a ring at the same altitude, and (3-D) straight above and below."""
        xyz = np.asarray(xyz, float).reshape(3)
        if self.clearance(xyz)[0] >= clearance_m:
            return xyz
        ang = np.linspace(0, 2 * np.pi, ESCAPE_RING_POINTS, endpoint=False)
        dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)
        if self.dims == 3:
            dirs = np.vstack([dirs, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
        for r in np.geomspace(0.5, 4 * (self.margin_m + clearance_m) + 50, 24):
            pts = xyz + r * dirs
            c = self.clearance(pts)
            ok = c >= clearance_m
            if ok.any():
                return pts[ok][np.argmax(c[ok])]
        return xyz

    def pose(self, east_m: float, north_m: float, up_m: float, psi: float, gamma: float = 0.0):
        """The planner's pose: Pose2D (2-D graph) or Pose3D (ψ rad from east CCW, γ rad up > 0)."""
        if self.dims == 2:
            return Pose2D(float(east_m), float(north_m), float(psi))
        return Pose3D(float(east_m), float(north_m), float(up_m), float(psi), float(gamma))

    def altitude_problem(self, up_m: float, slack_m: float = 0.0) -> str:
        """Why a vehicle at ``up_m`` (m above the origin) cannot be planned from: beyond the altitude
        limits by more than ``slack_m`` (3-D); '' if it can."""
        a3 = self.airspace3d
        if a3 is None or a3.floor_m - slack_m <= up_m <= a3.ceiling_m + slack_m:
            return ""
        return (f"altitude {up_m:.0f} m outside the graph's altitude limits "
                f"[{a3.floor_m:g}, {a3.ceiling_m:g}] m")

    @property
    def max_climb_tan(self) -> float:
        """tan of the graph's climb/descent limit (inf in 2-D)."""
        return np.inf if self.dims == 2 else float(self.graph.vertical.tan_max)
