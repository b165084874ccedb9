"""Exact point-to-segment-set distances near the segments, with a bucket grid.

A private kernel of :meth:`cpgplan.airspace.planar.Airspace.clearance`. The plane is
cut into square buckets of side ``bucket_m``; a bucket lists every segment that
comes within ``reach_m`` of it. For a point in a bucket, the nearest listed
segment is therefore the nearest of *all* segments whenever its distance is
``<= reach_m``: any unlisted segment is farther than ``reach_m`` from the whole
bucket. Farther points only learn that their distance exceeds ``reach_m``; the
caller decides whether that is enough or falls back to shapely.

Distances are computed in numpy on the few listed segments, as the minimum of
squared distances to the clamped projections, one square root per point.
"""

from __future__ import annotations

import numpy as np
import shapely

# Buckets listing more segments than this are not indexed (their points fall back).
MAX_PER_BUCKET = 48
MAX_BUCKETS = 250_000
MAX_TABLE = 20_000_000  # float64 entries of the bucket table (160 MB) at most


def rings_segments(geom) -> np.ndarray:
    """All non-degenerate boundary segments (m, 4) [ax, ay, bx, by] of a (multi)polygon."""
    polys = getattr(geom, "geoms", [geom])
    out = []
    for p in polys:
        for ring in [p.exterior, *p.interiors]:
            c = np.asarray(ring.coords, float)[:, :2]
            out.append(np.column_stack([c[:-1], c[1:]]))
    seg = np.concatenate(out) if out else np.zeros((0, 4))
    # A zero-length segment is a vertex shared with its neighbours: dropping it changes no distance.
    return seg[(seg[:, 0] != seg[:, 2]) | (seg[:, 1] != seg[:, 3])]


class SegmentBuckets:
    """Exact distance to a fixed set of segments for points within ``reach_m`` of them.

    :meth:`contains` also answers point-in-polygon for the (prepared) shapely
    area whose boundary the segments are: square cells of side ``status_m``
    that the boundary does not cross are wholly inside or wholly outside,
    which is learnt once per cell (lazily) from its centre; only points in
    cells crossed by the boundary go to ``shapely.contains_xy``.
    """

    def __init__(self, segments: np.ndarray, reach_m: float, bucket_m: float, status_m: float | None = None):
        seg = np.asarray(segments, float).reshape(-1, 4)
        self.reach_m = float(reach_m)
        if len(seg) == 0:
            self.nbx = self.nby = 0
            return
        lo = np.minimum(seg[:, :2], seg[:, 2:]).min(axis=0) - reach_m
        hi = np.maximum(seg[:, :2], seg[:, 2:]).max(axis=0) + reach_m
        span = hi - lo
        bucket_m = max(float(bucket_m), float(np.sqrt(span[0] * span[1] / MAX_BUCKETS)))
        self.bucket_m = bucket_m
        self.ox, self.oy = float(lo[0]), float(lo[1])
        self.nbx = int(np.ceil(span[0] / bucket_m)) + 1
        self.nby = int(np.ceil(span[1] / bucket_m)) + 1
        # Candidate (segment, bucket) pairs from the segment's bounding box grown by reach_m ...
        smin = (np.minimum(seg[:, :2], seg[:, 2:]) - reach_m - lo) / bucket_m
        smax = (np.maximum(seg[:, :2], seg[:, 2:]) + reach_m - lo) / bucket_m
        i0 = np.clip(np.floor(smin).astype(np.int64), 0, [self.nbx - 1, self.nby - 1])
        i1 = np.clip(np.floor(smax).astype(np.int64), 0, [self.nbx - 1, self.nby - 1])
        wx, wy = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
        cnt = wx * wy
        sid = np.repeat(np.arange(len(seg)), cnt)
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        bx = i0[sid, 0] + k % wx[sid]
        by = i0[sid, 1] + k // wx[sid]
        # ... kept when the segment is within reach_m + half a bucket diagonal of the bucket centre
        # (a superset of the segments within reach_m of the bucket: extra entries cost time only).
        cx = self.ox + (bx + 0.5) * bucket_m
        cy = self.oy + (by + 0.5) * bucket_m
        d2 = _seg_dist2(cx, cy, seg[sid])
        keep = d2 <= (reach_m + bucket_m * (0.5 * np.sqrt(2.0) + 1e-9)) ** 2 * (1 + 1e-9)
        sid, b = sid[keep], (by * self.nbx + bx)[keep]
        nb = self.nbx * self.nby
        per = np.bincount(b, minlength=nb)
        cap = int(min(MAX_PER_BUCKET, max(4, MAX_TABLE // (5 * (nb + 1)))))
        self.full = per > cap  # not indexed: points there fall back
        sid, b = sid[~self.full[b]], b[~self.full[b]]
        per[self.full] = 0
        K = max(1, int(per.max()))
        o = np.argsort(b, kind="stable")
        sid, b = sid[o], b[o]
        slot = np.arange(len(b)) - (np.cumsum(per) - per)[b]
        # Table (nb + 1, K, 5) of [ax, ay, dx, dy, 1/|d|²]; the padding (and the extra
        # "outside" bucket nb) is a segment so far away that it never wins.
        tab = np.zeros((nb + 1, K, 5))
        tab[..., 0] = tab[..., 1] = 1e150
        tab[..., 2] = 1.0
        tab[..., 4] = 1.0
        d = seg[:, 2:] - seg[:, :2]
        rows = np.column_stack([seg[:, :2], d, 1.0 / (d[:, 0] ** 2 + d[:, 1] ** 2)])
        tab[b, slot] = rows[sid]
        self.K = K
        self._tab = tab
        self._full = np.append(self.full, False)
        # Slots a point must look at: its bucket's segments, rounded up to a power of two (>= 1).
        self._width = np.minimum(K, 1 << np.ceil(np.log2(np.maximum(np.append(per, 0), 1))).astype(np.int64))
        # Containment status cells over the same extent: -1 crossed by the boundary,
        # 0 outside, 1 inside, 2 not yet known; a last cell stands for "off the extent".
        sm = min(float(status_m or bucket_m), self.reach_m)  # a cell's half diagonal <= reach ...
        sm = max(sm, float(np.sqrt(span[0] * span[1] / MAX_BUCKETS)))  # ... unless the extent is vast (_learn)
        self.status_m = sm
        self.nsx = int(np.ceil(span[0] / sm)) + 1
        self.nsy = int(np.ceil(span[1] / sm)) + 1
        self._status = np.full(self.nsx * self.nsy + 1, 2, np.int8)
        self._status[-1] = 0  # off the extent, i.e. off the bounding box of a bounded area: outside
        self._boundary = None  # the area's boundary, for cells wider than the reach (_learn)

    def contains(self, area, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``shapely.contains_xy(area, x, y)`` for points (n,), from cached cell status where possible.

        ``area`` must be the polygon (or multipolygon) whose boundary the segments are.
        """
        if self.nbx == 0:
            return shapely.contains_xy(area, x, y)
        fx = np.floor((x - self.ox) / self.status_m)
        fy = np.floor((y - self.oy) / self.status_m)
        on = (fx >= 0) & (fx < self.nsx) & (fy >= 0) & (fy < self.nsy)
        cell = np.where(on, fy * self.nsx + fx, self.nsx * self.nsy).astype(np.intp)
        st = self._status.take(cell)
        todo = st == 2
        if todo.any():
            self._learn(area, np.unique(cell[todo]))
            st = self._status.take(cell)
        out = st == 1
        mixed = st < 0
        if mixed.any():
            out[mixed] = shapely.contains_xy(area, x[mixed], y[mixed])
        return out

    def _learn(self, area, cells: np.ndarray):
        """Status of ``cells`` (indices < nsx·nsy) from their centres."""
        cx = self.ox + (cells % self.nsx + 0.5) * self.status_m
        cy = self.oy + (cells // self.nsx + 0.5) * self.status_m
        d, known, unindexed = self.distance(cx, cy)
        # Not crossed: no boundary point within the half diagonal of the centre (an
        # unknown distance is > reach, which is >= the half diagonal unless the cells had to be
        # made wider over a vast extent, e.g. zones 500 km apart: then it is measured); a tiny
        # guard for rounding.
        half = self.status_m * (0.5 * np.sqrt(2.0)) * (1 + 1e-9) + 1e-9 * self.status_m
        if half > self.reach_m:
            far = np.flatnonzero(~unindexed & ~known)
            if len(far):
                if self._boundary is None:
                    self._boundary = shapely.boundary(area)
                    shapely.prepare(self._boundary)
                d, known = d.copy(), known.copy()
                d[far] = shapely.distance(self._boundary, shapely.points(cx[far], cy[far]))
                known[far] = True
        clear = ~unindexed & (~known | (d > half))
        st = np.full(len(cells), -1, np.int8)
        st[clear] = shapely.contains_xy(area, cx[clear], cy[clear]).astype(np.int8)
        self._status[cells] = st

    def distance(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d, known, unindexed) for points (n,): ``d`` is the exact distance where ``known``.

        Where not ``known``, the distance is certainly greater than ``reach_m``
        (``d`` is then meaningless), except at the ``unindexed`` points (in
        overfull buckets), which must be evaluated otherwise.
        """
        n = len(x)
        if self.nbx == 0:
            return np.full(n, np.inf), np.zeros(n, bool), np.zeros(n, bool)
        fx = np.floor((x - self.ox) / self.bucket_m)
        fy = np.floor((y - self.oy) / self.bucket_m)
        inside = (fx >= 0) & (fx < self.nbx) & (fy >= 0) & (fy < self.nby)
        b = np.where(inside, fy * self.nbx + fx, self.nbx * self.nby).astype(np.intp)
        unindexed = self._full[b]
        # Points by the slots of their bucket (a power of two): a padding slot never wins the
        # minimum, so leaving the rest out changes no distance and saves most of the work.
        width = self._width[b]
        widths = np.unique(width)
        if len(widths) == 1:
            d = self._nearest(x, y, b, int(widths[0]))
        else:
            d = np.empty(n)
            for w in widths:
                i = np.flatnonzero(width == w)
                d[i] = self._nearest(x[i], y[i], b[i], int(w))
        return d, d <= self.reach_m, unindexed

    def _nearest(self, x: np.ndarray, y: np.ndarray, b: np.ndarray, w: int) -> np.ndarray:
        """Distance (m) of points (n,) to the first ``w`` segments listed in their buckets ``b``."""
        t = self._tab[b, :w]
        wx = x[:, None] - t[..., 0]
        wy = y[:, None] - t[..., 1]
        dx, dy = t[..., 2], t[..., 3]
        r = (wx * dx + wy * dy) * t[..., 4]
        np.clip(r, 0.0, 1.0, out=r)
        wx -= r * dx
        wy -= r * dy
        wx *= wx
        wy *= wy
        wx += wy
        return np.sqrt(wx.min(axis=1))


def _seg_dist2(px, py, seg):
    """Squared distances of points (m,) to segments (m, 4), row by row."""
    ax, ay = seg[:, 0], seg[:, 1]
    dx, dy = seg[:, 2] - ax, seg[:, 3] - ay
    r = np.clip(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    ex, ey = px - ax - r * dx, py - ay - r * dy
    return ex * ex + ey * ey
