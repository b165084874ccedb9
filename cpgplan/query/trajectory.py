"""A C1 trajectory made of CPG polynomial arcs, evaluated by arc length; in 2-D and 3-D.

Every query returns a :class:`Trajectory`: a chain of chord-frame polynomials
(paper Sec. IV). Position, unit tangent, heading and curvature are functions
of the arc length ``s`` (m) from the start; all accept arrays of ``s``.
Inverting s → u uses a per-arc table of the exact arc length with cubic
Hermite interpolation (du/ds = 1/speed is known at every knot), accurate to
well below a millimetre for CPG arcs. A 3-D query returns a :class:`Trajectory3D`: the
horizontal :class:`Trajectory` (the same arcs and the same s, the horizontal arc length) plus an
altitude polynomial per arc; one concept, the altitude added as data.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

import numpy as np

from cpgplan.geodesy import GeoOrigin
from cpgplan.arcs.polynomials import polyder, polyval, to_world
from cpgplan.arcs.vertical import arc_length_3d

TABLE_INTERVALS = 64
_GX, _GW = np.polynomial.legendre.leggauss(5)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Piecewise polynomial path; arc arrays are (k,) except ``coef`` (k, l+1)."""

    x0: np.ndarray  # chord origin east, m
    y0: np.ndarray  # chord origin north, m
    theta: np.ndarray  # chord angle, rad from east, CCW
    chord: np.ndarray  # chord length, m
    coef: np.ndarray  # chord-frame polynomial on u ∈ [0, 1], m
    _s_tab: np.ndarray = field(init=False, repr=False)  # (k, T+1) arc length at table knots, m
    _cum: np.ndarray = field(init=False, repr=False)  # (k+1,) arc length at the joints, m

    def __post_init__(self):
        k = len(self.chord)
        u = np.linspace(0, 1, TABLE_INTERVALS + 1)
        # exact (5-point Gauss) arc length of each table interval
        a, b = u[:-1], u[1:]
        q = (a[:, None] + b[:, None]) / 2 + (b - a)[:, None] / 2 * _GX[None, :]  # (T, 5)
        sp = self._speed(np.broadcast_to(q.ravel(), (k, q.size))).reshape(k, TABLE_INTERVALS, 5)
        seg = (sp * _GW).sum(-1) * ((b - a) / 2)
        s_tab = np.concatenate([np.zeros((k, 1)), np.cumsum(seg, axis=1)], axis=1)
        cum = np.concatenate([[0.0], np.cumsum(s_tab[:, -1])])
        object.__setattr__(self, "_s_tab", s_tab)
        object.__setattr__(self, "_cum", cum)

    # -- construction ----------------------------------------------------------
    @classmethod
    def concat(cls, parts: list["Trajectory"]) -> "Trajectory":
        order = max(p.coef.shape[1] for p in parts)
        pad = [np.pad(p.coef, ((0, 0), (0, order - p.coef.shape[1]))) for p in parts]
        cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
        return cls(cat("x0"), cat("y0"), cat("theta"), cat("chord"), np.concatenate(pad))

    # -- geometry by arc length --------------------------------------------------
    @property
    def length_m(self) -> float:
        return float(self._cum[-1])

    @property
    def n_arcs(self) -> int:
        return len(self.chord)

    @property
    def joints_s(self) -> np.ndarray:
        """Arc length (m) at the start of each arc and at the end: (k+1,)."""
        return self._cum

    def _speed(self, u):
        """|dP/du| (m per unit u) for every arc at u (k, m)."""
        dy = polyval(polyder(self.coef), u)
        return np.sqrt(self.chord[:, None] ** 2 + dy**2)

    def locate(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Arc index (n,) and chord-frame abscissa u (n,) of arc lengths ``s`` (n,), m."""
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.length_m)
        i = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, self.n_arcs - 1)
        r = s - self._cum[i]
        tab = self._s_tab[i]
        j = np.clip((tab <= r[:, None]).sum(axis=1) - 1, 0, TABLE_INTERVALS - 1)
        rows = np.arange(len(s))
        sa, sb = tab[rows, j], tab[rows, j + 1]
        du = 1.0 / TABLE_INTERVALS
        ua = j * du
        # cubic Hermite interpolation of u(s) with du/ds = 1/speed at both knots
        ka = 1.0 / self._speed_at(i, ua)
        kb = 1.0 / self._speed_at(i, ua + du)
        hs = sb - sa
        t = np.where(hs > 0, (r - sa) / np.where(hs > 0, hs, 1), 0.0)
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        u = h00 * ua + h10 * hs * ka + h01 * (ua + du) + h11 * hs * kb
        return i, np.clip(u, 0.0, 1.0)

    def _speed_at(self, i, u):
        dy = polyval(polyder(self.coef[i]), u[:, None])[:, 0]
        return np.sqrt(self.chord[i] ** 2 + dy**2)

    def position(self, s) -> np.ndarray:
        """ENU points (n, 2), m, at arc lengths ``s``."""
        i, u = self.locate(s)
        return to_world(self.x0[i], self.y0[i], self.theta[i], self.chord[i], self.coef[i], u[:, None])[:, 0, :]

    def tangent(self, s) -> np.ndarray:
        """Unit tangents (n, 2) in ENU at arc lengths ``s``."""
        i, u = self.locate(s)
        dy = polyval(polyder(self.coef[i]), u[:, None])[:, 0]
        L = self.chord[i]
        c, sn = np.cos(self.theta[i]), np.sin(self.theta[i])
        t = np.stack([c * L - sn * dy, sn * L + c * dy], axis=-1)
        return t / np.linalg.norm(t, axis=-1, keepdims=True)

    def psi(self, s) -> np.ndarray:
        """Direction ψ (rad from east, CCW) at arc lengths ``s``."""
        t = self.tangent(s)
        return np.arctan2(t[:, 1], t[:, 0])

    def curvature(self, s) -> np.ndarray:
        """Signed curvature κ (1/m, positive = turning left) at arc lengths ``s``."""
        i, u = self.locate(s)
        L = self.chord[i]
        d1 = polyval(polyder(self.coef[i], 1), u[:, None])[:, 0] / L
        d2 = polyval(polyder(self.coef[i], 2), u[:, None])[:, 0] / L**2
        return d2 / (1 + d1**2) ** 1.5

    def evaluate(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n, 2) m, unit tangent (n, 2) and signed curvature (n,) 1/m at ``s``, one lookup."""
        i, u = self.locate(s)
        c = self.coef[i]
        L, th = self.chord[i], self.theta[i]
        uu = u[:, None]
        y = polyval(c, uu)[:, 0]
        d1 = polyval(polyder(c, 1), uu)[:, 0]
        d2 = polyval(polyder(c, 2), uu)[:, 0]
        cs, sn = np.cos(th), np.sin(th)
        xl = L * u
        pos = np.stack([self.x0[i] + cs * xl - sn * y, self.y0[i] + sn * xl + cs * y], axis=-1)
        t = np.stack([cs * L - sn * d1, sn * L + cs * d1], axis=-1)
        t /= np.linalg.norm(t, axis=-1, keepdims=True)
        k1, k2 = d1 / L, d2 / L**2
        return pos, t, k2 / (1 + k1**2) ** 1.5

    def sample_s(self, spacing_m: float) -> np.ndarray:
        """Arc lengths (m) from 0 to the end, at most ``spacing_m`` apart, ends included."""
        n = max(1, int(np.ceil(self.length_m / spacing_m)))
        return np.linspace(0.0, self.length_m, n + 1)

    def sample(self, spacing_m: float) -> np.ndarray:
        """ENU points (n, 2) at most ``spacing_m`` apart along the path."""
        return self.position(self.sample_s(spacing_m))

    def dense_points(self, per_arc: int = 64) -> np.ndarray:
        """Points (k·per_arc+1, 2) uniform in each arc's u, for plots and independent checks."""
        u = np.linspace(0, 1, per_arc + 1)
        pts = to_world(self.x0, self.y0, self.theta, self.chord, self.coef, u)
        return np.concatenate([pts[:, :-1].reshape(-1, 2), pts[-1:, -1]])

    # -- export ------------------------------------------------------------------
    def to_geojson(self, origin: GeoOrigin, spacing_m: float = 5.0, properties: dict | None = None) -> dict:
        """A GeoJSON Feature with a LineString in WGS84 [lon, lat]."""
        pts = self.sample(spacing_m)
        lat, lon, _ = origin.to_geodetic(pts[:, 0], pts[:, 1], 0.0)
        return {
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": np.column_stack([lon, lat]).round(8).tolist()},
            "properties": {"length_m": round(self.length_m, 3), **(properties or {})},
        }

    def to_csv(self, origin: GeoOrigin | None = None, spacing_m: float = 5.0) -> str:
        """CSV text: s_m, east_m, north_m, heading_deg, curvature_1pm (+ lat, lon)."""
        from cpgplan.poses import psi_to_compass_deg

        s = self.sample_s(spacing_m)
        p = self.position(s)
        hdg = psi_to_compass_deg(self.psi(s))
        kappa = self.curvature(s)
        out = io.StringIO()
        w = csv.writer(out)
        cols = ["s_m", "east_m", "north_m", "heading_deg", "curvature_1pm"]
        if origin is not None:
            lat, lon, _ = origin.to_geodetic(p[:, 0], p[:, 1], 0.0)
            cols += ["lat_deg", "lon_deg"]
        w.writerow(cols)
        for k in range(len(s)):
            row = [f"{s[k]:.3f}", f"{p[k, 0]:.3f}", f"{p[k, 1]:.3f}", f"{hdg[k]:.3f}", f"{kappa[k]:.6g}"]
            if origin is not None:
                row += [f"{lat[k]:.8f}", f"{lon[k]:.8f}"]
            w.writerow(row)
        return out.getvalue()


# -- 3-D trajectories ------------------------------------------------------------------
class Trajectory3D:
    """A horizontal :class:`Trajectory` plus an altitude polynomial per arc.

    Functions of ``s`` take the *horizontal* arc length (m) from the start;
    ``length_m`` is the 3-D length. ``zcoef`` (k, 4): z(u) per arc, m.
    """

    def __init__(self, x0, y0, theta, chord, coef, zcoef):
        self.horizontal = Trajectory(np.asarray(x0, float), np.asarray(y0, float), np.asarray(theta, float),
                                     np.asarray(chord, float), np.asarray(coef, float))
        zc = np.zeros((len(chord), 4))
        zc[:, :np.shape(zcoef)[1]] = zcoef
        self.zcoef = zc
        self.arc_lengths_3d = arc_length_3d(self.horizontal.chord, self.horizontal.coef, zc)

    @classmethod
    def concat(cls, parts: list["Trajectory3D"]) -> "Trajectory3D":
        h = Trajectory.concat([p.horizontal for p in parts])
        return cls(h.x0, h.y0, h.theta, h.chord, h.coef, np.concatenate([p.zcoef for p in parts]))

    @property
    def length_m(self) -> float:
        """3-D length, m."""
        return float(self.arc_lengths_3d.sum())

    @property
    def horizontal_length_m(self) -> float:
        return self.horizontal.length_m

    @property
    def n_arcs(self) -> int:
        return self.horizontal.n_arcs

    @property
    def joints_s(self) -> np.ndarray:
        return self.horizontal.joints_s

    def up(self, s) -> np.ndarray:
        """Altitude (n,) m at horizontal arc lengths ``s``."""
        i, u = self.horizontal.locate(s)
        return polyval(self.zcoef[i], u[:, None])[:, 0]

    def position(self, s) -> np.ndarray:
        """ENU points (n, 3) m at horizontal arc lengths ``s``."""
        return np.column_stack([self.horizontal.position(s), self.up(s)])

    def tan_gamma(self, s) -> np.ndarray:
        """tan of the flight-path angle (n,) at ``s``: dz/ds_h."""
        h = self.horizontal
        i, u = h.locate(s)
        zu = polyval(polyder(self.zcoef[i]), u[:, None])[:, 0]
        yu = polyval(polyder(h.coef[i]), u[:, None])[:, 0]
        return zu / np.hypot(h.chord[i], yu)

    def vertical(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Altitude z (n,) m, tan γ = dz/ds_h (n,) and d(tan γ)/ds_h (n,) 1/m at ``s``, one lookup.

        With σ(u) = hypot(chord, y'(u)) = ds_h/du: tan γ = z'/σ and
        d(tan γ)/ds_h = (z''·σ − z'·y'·y''/σ) / σ³ (primes: d/du).
        """
        h = self.horizontal
        i, u = h.locate(s)
        uu = u[:, None]
        zc, yc = self.zcoef[i], h.coef[i]
        z = polyval(zc, uu)[:, 0]
        z1, z2 = polyval(polyder(zc), uu)[:, 0], polyval(polyder(zc, 2), uu)[:, 0]
        y1, y2 = polyval(polyder(yc), uu)[:, 0], polyval(polyder(yc, 2), uu)[:, 0]
        sig = np.hypot(h.chord[i], y1)
        return z, z1 / sig, (z2 * sig - z1 * y1 * y2 / sig) / sig**3

    def psi(self, s) -> np.ndarray:
        return self.horizontal.psi(s)

    def sample_s(self, spacing_m: float, max_tan: float = 0.0) -> np.ndarray:
        """Horizontal arc lengths such that 3-D sample spacing is ≤ ``spacing_m`` when |tan γ| ≤ ``max_tan``."""
        return self.horizontal.sample_s(spacing_m / np.sqrt(1 + max_tan**2))

    def sample(self, spacing_m: float) -> np.ndarray:
        """ENU points (n, 3) at most ``spacing_m`` apart (3-D distance)."""
        s = self.horizontal.sample_s(spacing_m)
        tg = np.abs(self.tan_gamma(s)).max() if len(s) else 0.0
        return self.position(self.sample_s(spacing_m, float(tg) * 1.05 + 1e-3))

    def dense(self, per_arc: int = 64) -> np.ndarray:
        """Points (k·per_arc+1, 3) uniform in each arc's u."""
        h = self.horizontal
        xy = h.dense_points(per_arc)
        u = np.linspace(0, 1, per_arc + 1)
        z = polyval(self.zcoef, u)
        zz = np.concatenate([z[:, :-1].ravel(), z[-1:, -1]])
        return np.column_stack([xy, zz])
