"""Lower bounds of arc lengths, known before an arc is solved: they let the enlargement solve
only the QPs that can still win (:func:`cpgplan.arcs.connect.connect_best`, lazy full queries).

* **Dubins** (Dubins, 1957): any arc whose curvature stays within 1/R (Σ1, as every admissible
  arc of a graph with ``min_radius_m`` = R) and whose end tangents are fixed is at least as long
  as the Dubins path between its end poses. The six words (LSL, RSR, LSR, RSL, RLR, LRL) in the
  closed form of Shkel and Lumelsky (2001), vectorized: poses (0, 0, α) → (d, 0, β) in units of
  R, angles in radians from the chord (CCW).
* **Detours**: an admissible arc keeps the margin from every zone, so it avoids each disk inside
  a zone grown by the margin (a circle zone itself; a polygon's largest inscribed circle). The
  shortest curve from A to B around a disk that the segment AB crosses is tangent, arc, tangent.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi
EPS = 1e-9  # rounding slack of the words' existence tests (a word just at its limit exists)


def _mod(a):
    return np.mod(a, TWO_PI)


def dubins_length(chord_m, alpha, beta, radius_m: float) -> np.ndarray:
    """Length (n,) m of the Dubins path from (0, 0, α) to (L, 0, β) with turn radius R (> 0).

    ``chord_m`` (n,) L; ``alpha``, ``beta`` (n,) the start and end headings, rad from the chord."""
    R = float(radius_m)
    d = np.asarray(chord_m, float) / R
    a, b = _mod(np.asarray(alpha, float)), _mod(np.asarray(beta, float))
    sa, sb, ca, cb = np.sin(a), np.sin(b), np.cos(a), np.cos(b)
    cab = np.cos(a - b)
    best = np.full(np.shape(d), np.inf)
    with np.errstate(invalid="ignore"):
        # LSL
        p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
        tmp = np.arctan2(cb - ca, d + sa - sb)
        total = _mod(-a + tmp) + np.sqrt(np.maximum(p2, 0.0)) + _mod(b - tmp)
        best = np.where(p2 >= -EPS, np.minimum(best, total), best)
        # RSR
        p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
        tmp = np.arctan2(ca - cb, d - sa + sb)
        total = _mod(a - tmp) + np.sqrt(np.maximum(p2, 0.0)) + _mod(-b + tmp)
        best = np.where(p2 >= -EPS, np.minimum(best, total), best)
        # LSR
        p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
        p = np.sqrt(np.maximum(p2, 0.0))
        tmp = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
        total = _mod(-a + tmp) + p + _mod(-b + tmp)
        best = np.where(p2 >= -EPS, np.minimum(best, total), best)
        # RSL
        p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
        p = np.sqrt(np.maximum(p2, 0.0))
        tmp = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
        total = _mod(a - tmp) + p + _mod(b - tmp)
        best = np.where(p2 >= -EPS, np.minimum(best, total), best)
        # RLR
        c = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
        p = _mod(TWO_PI - np.arccos(np.clip(c, -1, 1)))
        t = _mod(a - np.arctan2(ca - cb, d - sa + sb) + p / 2)
        total = t + p + _mod(a - b - t + p)
        best = np.where(np.abs(c) <= 1 + EPS, np.minimum(best, total), best)
        # LRL
        c = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
        p = _mod(TWO_PI - np.arccos(np.clip(c, -1, 1)))
        t = _mod(-a - np.arctan2(ca - cb, d + sa - sb) + p / 2)
        total = t + p + _mod(b - a - t + p)
        best = np.where(np.abs(c) <= 1 + EPS, np.minimum(best, total), best)
    return best * R


def arc_length_lower_bound(chord_m, m0, m1, radius_m: float, ends=None, disks=None) -> np.ndarray:
    """A lower bound (n,) m of the length of any admissible arc with end slopes m0, m1 (chord frame)
    and curvature within 1/R: the largest of the chord, the Dubins length (R > 0) and, with ``ends``
    = (ax, ay, bx, by) ENU m and ``disks`` (:func:`zone_disks`), the detour around the zones.
    Shaved by a relative 1e-9 so that rounding never lifts it above a true length."""
    out = np.asarray(chord_m, float)
    if radius_m > 0:
        out = np.maximum(out, dubins_length(out, np.arctan(m0), np.arctan(m1), radius_m))
    if ends is not None and disks is not None and len(disks):
        out = np.maximum(out, detour_length(*ends, disks))
    return out * (1 - 1e-9)


def detour_length(ax, ay, bx, by, disks: np.ndarray) -> np.ndarray:
    """The longest (n,) m, over ``disks`` (m, 3) = (east, north, radius) m, of the shortest curve
    from A to B (ENU m, (n,) each) around the disk; |AB| where no disk crosses the segment.
    Ends inside a disk are left at |AB| (no admissible arc has one)."""
    ax, ay, bx, by = (np.asarray(v, float) for v in (ax, ay, bx, by))
    out = np.hypot(bx - ax, by - ay)
    for cx, cy, r in np.asarray(disks, float).reshape(-1, 3):
        pa, pb = np.hypot(ax - cx, ay - cy), np.hypot(bx - cx, by - cy)
        outside = (pa > r) & (pb > r)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos_g = ((ax - cx) * (bx - cx) + (ay - cy) * (by - cy)) / (pa * pb)
            phi = np.arccos(np.clip(cos_g, -1, 1)) - np.arccos(np.clip(r / pa, -1, 1)) - np.arccos(np.clip(r / pb, -1, 1))
            around = np.sqrt(np.maximum(pa * pa - r * r, 0)) + np.sqrt(np.maximum(pb * pb - r * r, 0)) + r * phi
        out = np.where(outside & (phi > 0), np.maximum(out, around), out)
    return out


def zone_disks(airspace) -> np.ndarray:
    """(m, 3) disks (east, north, radius) m that every admissible arc avoids: each circle zone and
    each polygon's largest inscribed circle, grown by the margin."""
    import shapely

    rows = [(c.east_m, c.north_m, c.radius_m + airspace.margin_m) for c in airspace.circles]
    for z in airspace.polygons:
        line = shapely.maximum_inscribed_circle(z.polygon, tolerance=max(0.01, 1e-3 * z.polygon.length))
        (x, y), (x1, y1) = line.coords[0], line.coords[-1]
        rows.append((x, y, float(np.hypot(x1 - x, y1 - y)) * (1 - 1e-9) + airspace.margin_m))
    return np.array(rows, float).reshape(-1, 3)
