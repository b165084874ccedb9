"""The active trajectory as cubic Bézier curves, for a ground station to draw.

A CPG arc is a polynomial y(u) of order l in its chord frame, x(u) = L·u, so in
ENU it is a planar polynomial curve P(u) of degree l. For l ≤ 3 it *is* a cubic
Bézier curve with control points

    b0 = P(0), b1 = P(0) + P'(0)/3, b2 = P(1) − P'(1)/3, b3 = P(1)

(the Hermite form). An arc of higher order (QP arcs) is split at u-midpoints
until that Hermite cubic of each piece stays within ``tol_m`` of the arc
(checked on 16 interior points per piece, by parameter: a bound on the
geometric distance). A 3-D trajectory's altitude is a cubic z(u) per arc
(:class:`cpgplan.query.trajectory.Trajectory3D`), so its pieces are 3-D cubics in the
same Hermite form: the control points get z, and the check measures in 3-D.

The MAVLink form is TRAJECTORY_REPRESENTATION_BEZIER (id 333): up to five
control points in MAV_FRAME_LOCAL_NED (x north, y east, z down, m, about the
EKF origin), one message per cubic piece here (``valid_points`` = 4), ``delta``
the time (s) the speed profile gives the piece, ``pos_yaw`` NaN (unchanged).
"""

from __future__ import annotations

import math

import numpy as np

from companion import messages as M
from cpgplan.query.trajectory import Trajectory

CHECK_POINTS = 16  # interior points per piece where the cubic is compared with the arc
MAX_SPLITS = 12  # an arc is split into at most 2^12 pieces


def _arc_points(traj: Trajectory, i: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ENU positions (n, m, 2) and dP/du (n, m, 2) of arcs ``i`` (n,) at ``u`` (n, m)."""
    c = traj.coef[i]  # (n, l+1), ascending powers of u
    powers = u[..., None] ** np.arange(c.shape[1])  # (n, m, l+1)
    y = np.einsum("nmk,nk->nm", powers, c)
    dc = c[:, 1:] * np.arange(1, c.shape[1])
    dy = np.einsum("nmk,nk->nm", powers[..., :-1], dc)
    L = traj.chord[i][:, None]
    cs, sn = np.cos(traj.theta[i])[:, None], np.sin(traj.theta[i])[:, None]
    xl = L * u
    pos = np.stack([traj.x0[i][:, None] + cs * xl - sn * y, traj.y0[i][:, None] + sn * xl + cs * y], axis=-1)
    der = np.stack([cs * L - sn * dy, sn * L + cs * dy], axis=-1)
    return pos, der


def _hermite(p0, d0, p1, d1, h):
    """Cubic Bézier control points (n, 4, d) with ends p0, p1 and end derivatives d·h."""
    return np.stack([p0, p0 + d0 * h[:, None] / 3, p1 - d1 * h[:, None] / 3, p1], axis=1)


def _bezier_eval(ctrl: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points (n, m, d) of cubic Béziers ``ctrl`` (n, 4, d) at ``t`` (m,)."""
    w = np.stack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3], axis=-1)  # (m, 4)
    return np.einsum("mk,nkd->nmd", w, ctrl)


def _arc_points_3d(traj, zcoef, i, u):
    """As :func:`_arc_points` with the altitude: (n, m, 3) each (``zcoef`` None: 2-D, (n, m, 2))."""
    pos, der = _arc_points(traj, i, u)
    if zcoef is None:
        return pos, der
    c = zcoef[i]
    powers = u[..., None] ** np.arange(c.shape[1])
    z = np.einsum("nmk,nk->nm", powers, c)
    dz = np.einsum("nmk,nk->nm", powers[..., :-1], c[:, 1:] * np.arange(1, c.shape[1]))
    return np.concatenate([pos, z[..., None]], -1), np.concatenate([der, dz[..., None]], -1)


def cubic_pieces(traj, tol_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bézier pieces of ``traj`` (2-D or 3-D): control points (p, 4, 2 or 3) ENU m and the
    horizontal arc-length span (p, 2) m of each, in path order; within ``tol_m`` of the trajectory."""
    if tol_m <= 0:
        raise ValueError(f"tol_m must be > 0, got {tol_m}")
    zcoef = getattr(traj, "zcoef", None)
    traj = getattr(traj, "horizontal", traj)
    arc = np.arange(traj.n_arcs)
    ua, ub = np.zeros(traj.n_arcs), np.ones(traj.n_arcs)
    exact = traj.coef.shape[1] <= 4 or not np.any(traj.coef[:, 4:])
    t = np.linspace(0, 1, CHECK_POINTS + 2)[1:-1]
    done_arc, done_ua, done_ub, done_ctrl = [], [], [], []
    for _ in range(MAX_SPLITS + 1):
        h = ub - ua
        ends, der = _arc_points_3d(traj, zcoef, arc, np.stack([ua, ub], axis=1))
        ctrl = _hermite(ends[:, 0], der[:, 0], ends[:, 1], der[:, 1], h)
        if exact:
            ok = np.ones(len(arc), bool)
        else:
            true, _ = _arc_points_3d(traj, zcoef, arc, ua[:, None] + h[:, None] * t)
            ok = np.linalg.norm(true - _bezier_eval(ctrl, t), axis=-1).max(axis=1) <= tol_m
        done_arc.append(arc[ok]), done_ua.append(ua[ok]), done_ub.append(ub[ok]), done_ctrl.append(ctrl[ok])
        if ok.all():
            break
        arc, lo, hi = arc[~ok], ua[~ok], ub[~ok]
        mid = (lo + hi) / 2
        arc, ua, ub = np.repeat(arc, 2), np.stack([lo, mid], 1).ravel(), np.stack([mid, hi], 1).ravel()
    else:
        raise ValueError(f"cannot approximate the trajectory within {tol_m} m by {2 ** MAX_SPLITS} pieces per arc")
    arc, ua, ub = np.concatenate(done_arc), np.concatenate(done_ua), np.concatenate(done_ub)
    ctrl = np.concatenate(done_ctrl)
    order = np.lexsort((ua, arc))
    arc, ua, ub, ctrl = arc[order], ua[order], ub[order], ctrl[order]
    span = np.stack([_arc_s(traj, arc, ua), _arc_s(traj, arc, ub)], axis=1)
    return ctrl, span


_GX, _GW = np.polynomial.legendre.leggauss(16)


def _arc_s(traj: Trajectory, arc: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Arc length (m) from the trajectory start to abscissa ``u`` of arcs ``arc``: the
    joint's arc length plus 16-point Gauss–Legendre of |dP/du| on [0, u]."""
    q = (u[:, None] / 2) * (_GX + 1)  # (n, 16) nodes on [0, u]
    _, der = _arc_points(traj, arc, q)
    return traj.joints_s[arc] + (np.hypot(der[..., 0], der[..., 1]) * _GW).sum(axis=1) * u / 2


def bezier_messages(ctrl_ned: np.ndarray, durations_s: np.ndarray, time_usec: int) -> list:
    """TRAJECTORY_REPRESENTATION_BEZIER messages, one per cubic piece.

    ``ctrl_ned`` (p, 4, 3): control points in MAV_FRAME_LOCAL_NED (x north, y east,
    z down, m); ``durations_s`` (p,): the time the speed profile gives each piece
    (NaN: not known), written to ``delta``; unused slots are NaN.
    """
    nan = math.nan
    out = []
    for c, d in zip(ctrl_ned, durations_s):
        pad = [nan]
        out.append(M.TrajectoryRepresentationBezier(
            int(time_usec), [float(v) for v in c[:, 0]] + pad, [float(v) for v in c[:, 1]] + pad,
            [float(v) for v in c[:, 2]] + pad, [float(d)] * 4 + pad, [nan] * 5, 4))
    return out
