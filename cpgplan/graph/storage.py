"""The stored Core Paths Graph: nodes, arcs as columns of arrays, a CSR weight matrix.

Arcs are kept sorted by (src, dst), so the CSR matrix of weights W[i, j] (the
true arc length, m, or its eq. (5) cost) is the arc table itself: the k-th
stored entry *is* arc k, and ``indptr`` gives every node's outgoing arcs.

**Storage** (format 3, 2-D): one file — a magic line, a JSON header (format,
version, the airspace it was built for, the build settings, their hashes, and
for every array its dtype, shape, offset and SHA-256), then the raw arrays,
64-byte aligned, opened by memory-mapping (``np.memmap``), so opening does not
grow with the file. Nothing is pickled. Only what cannot be derived is kept:

* per arc: ``dst`` (int32), ``length`` (float64, m), ``cost`` (float64, only with a
  [cost] table), ``box`` (int16 ×4: the certified box of the arc relative to its
  source node, in quanta of ``box_quantum_m``, rounded outwards: the pop-up zones'
  index), and for orders > 3 the polynomial ``coef`` (float64: the QP's solution, which
  the admissibility proof was run on). 20 B per arc for a cubic graph;
* derived on demand: ``src`` (from ``indptr``), the chord angle θ and length L (from the
  node positions, by the build's own expressions: ``arctan2`` and ``hypot`` of the
  position difference) and, for cubic graphs, the closed-form ``coef`` (eq. 14, from the
  nodes' ψ). On the machine that built the graph these are bit-identical to the build's
  (tested); elsewhere a libm may round θ and L differently by an ulp or two, which moves
  an arc by < 1e-12 m over 5 km — below the admissibility proof's rounding guard (which
  is ≥ 1e-9 m, see :mod:`cpgplan.airspace.clearance`) by three orders, so the proof stands.

**Integrity**: the header and the node-sized arrays are checked at open; the arc arrays
(hundreds of MB at city scale) by a thread started at open, so the first query does not
wait for them. :meth:`CoreGraph.verify` joins it and raises on a mismatch: the CLI and
the companion call it before they use a plan.
"""

from __future__ import annotations

import hashlib
import threading
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from cpgplan.airspace.planar import Airspace, canonical_json
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.graph.cost import CostSettings
from cpgplan.errors import AirspaceMismatchError, GraphFileError
from cpgplan.graph.nodes import Nodes
from cpgplan.arcs.polynomials import arc_boxes, cubic_coef
from cpgplan.poses import wrap_angle
from cpgplan.graph.container import FORMAT, FORMAT_VERSION, open_mapped, write_mapped

BOX_QUANTA = 32_000  # int16 box offsets: the quantum is the largest |offset| / BOX_QUANTA, a power of 2


def settings_hash(settings: dict) -> str:
    return hashlib.sha256(canonical_json(settings).encode()).hexdigest()


class Weighted:
    """The weights of a stored graph (2-D or 3-D): its arcs' eq. (5) costs when it was built with a
    [cost] table, else their lengths. Needs ``src``, ``dst``, ``length``, ``cost``, ``n_nodes`` and
    ``settings``."""

    def verify(self, timeout_s: float | None = None) -> None:
        """Raise GraphFileError if the file this graph was read from is corrupted (a .npz graph is
        checked whole when it is read: nothing is left to do)."""

    @property
    def weight(self) -> np.ndarray:
        """(n_arcs,) the search's weight of each arc: its cost, or its length (m)."""
        return self.length if self.cost is None else self.cost

    def weights(self) -> sp.csr_matrix:
        """CSR matrix (N, N): W[i, j] = the weight of arc i → j; entry k is arc k."""
        return csr_weights(self.src, self.dst, self.weight, self.n_nodes)

    @property
    def cost_settings(self) -> CostSettings:
        """The cost settings the weights were computed with (defaults: pure length)."""
        return CostSettings.from_dict(self.settings.get("cost"))

    def check_cost(self, cost: CostSettings | None, source: str = "the configuration") -> None:
        """Refuse (AirspaceMismatchError) a graph whose weights were computed with other cost settings."""
        mine = canonical_json(self.cost_settings.as_dict())
        theirs = canonical_json((cost or CostSettings()).as_dict())
        if mine != theirs:
            raise AirspaceMismatchError(self.settings.get("path", "graph"), f"its weights were computed with other "
                                        f"[cost] settings than {source} gives; rebuild it with `cpgplan build CONFIG -o GRAPH`")


def arc_geometry(positions: np.ndarray, pos: np.ndarray, src: np.ndarray, dst: np.ndarray):
    """Chord angle θ (rad from east, CCW) and length L (m) of arcs src → dst, by the build's own
    expressions (:func:`cpgplan.graph.build.candidate_arcs`)."""
    d = positions[pos[dst]] - positions[pos[src]]
    return np.arctan2(d[:, 1], d[:, 0]), np.hypot(d[:, 0], d[:, 1])


def end_slopes(psi_src: np.ndarray, psi_dst: np.ndarray, theta: np.ndarray):
    """Chord-frame end slopes (m0, m1) of arcs whose ends point along ψ (rad), as the build makes them."""
    return np.tan(wrap_angle(psi_src - theta)), np.tan(wrap_angle(psi_dst - theta))


class CoreGraph(Weighted):
    """A read-only CPG. Arc arrays are (n_arcs,) unless noted; lengths in metres.

    Made by :func:`cpgplan.graph.build.build_graph` (with θ, L and the coefficients in memory) or
    opened by :meth:`load` (memory-mapped; θ, L, src and cubic coefficients derived when asked
    for, per arc by :meth:`arc_columns` or whole by the properties)."""

    def __init__(self, airspace: Airspace, nodes: Nodes, dst: np.ndarray, length: np.ndarray, grid: ClearanceGrid,
                 settings: dict, cost: np.ndarray | None = None, *, src: np.ndarray | None = None,
                 indptr: np.ndarray | None = None, theta: np.ndarray | None = None, chord: np.ndarray | None = None,
                 coef: np.ndarray | None = None, box: np.ndarray | None = None, box_quantum_m: float | None = None,
                 box_reach_m: float | None = None, verifier: threading.Thread | None = None):
        if (src is None) == (indptr is None):
            raise ValueError("CoreGraph needs exactly one of src (sorted) and indptr")
        self.airspace, self.nodes, self.grid, self.settings = airspace, nodes, grid, settings
        self.dst, self.length, self.cost = dst, length, cost
        self.order = int(settings.get("arcs", {}).get("order", 3)) if coef is None else coef.shape[1] - 1
        if coef is None and self.order != 3:
            raise ValueError("a graph of order > 3 needs its coefficients")
        self._given = {"src": src, "indptr": indptr, "theta": theta, "chord": chord, "coef": coef, "box": box}
        self.box_quantum_m = box_quantum_m
        if box_reach_m is not None:
            self.box_reach_m = box_reach_m
        self._verifier, self._verify_error = verifier, None
        self._components: np.ndarray | None = None  # (N,) int32: components(), stored or labelled once
        for a in (dst, length, nodes.positions, nodes.pos, nodes.psi, *(a for a in self._given.values() if a is not None),
                  *(() if cost is None else (cost,))):
            if isinstance(a, np.ndarray) and a.flags.writeable:
                a.setflags(write=False)

    # -- derived views ---------------------------------------------------------
    def components(self) -> np.ndarray:
        """(N,) int32: each node's weakly connected component (no arc joins two of them, so no path
        does): read from the graph file, else labelled here once (scipy; ~0.1 s per million arcs)."""
        if self._components is None:
            from scipy.sparse.csgraph import connected_components

            labels = connected_components(self.weights(), directed=True, connection="weak")[1]
            self._components = labels.astype(np.int32)
            self._components.setflags(write=False)
        return self._components

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def n_arcs(self) -> int:
        return len(self.dst)

    @cached_property
    def indptr(self) -> np.ndarray:
        """(N+1,) int64: the arcs leaving node i are ``indptr[i]:indptr[i+1]`` (arcs sorted by src)."""
        if self._given["indptr"] is not None:
            return self._given["indptr"]
        out = np.zeros(self.n_nodes + 1, np.int64)
        np.cumsum(np.bincount(self._given["src"], minlength=self.n_nodes), out=out[1:])
        return out

    @cached_property
    def src(self) -> np.ndarray:
        """(n_arcs,) int32 source node of each arc."""
        if self._given["src"] is not None:
            return self._given["src"]
        out = np.repeat(np.arange(self.n_nodes, dtype=np.int32), np.diff(self.indptr))
        out.setflags(write=False)
        return out

    def arc_columns(self, ids: np.ndarray) -> tuple:
        """(x0, y0, θ, L, coef) of arcs ``ids``: chord origin (m, ENU), angle (rad), length (m) and the
        chord-frame polynomial (k, l+1) — the columns of a :class:`~cpgplan.query.trajectory.Trajectory`."""
        ids = np.asarray(ids, np.int64)
        s = self.src_of(ids)
        xy = self.nodes.positions[self.nodes.pos[s]]
        g = self._given
        if g["theta"] is not None:
            theta, chord = g["theta"][ids], g["chord"][ids]
        else:
            theta, chord = arc_geometry(self.nodes.positions, self.nodes.pos, s, self.dst[ids])
        if g["coef"] is not None:
            coef = np.asarray(g["coef"][ids])
        else:
            coef = cubic_coef(chord, *end_slopes(self.nodes.psi[s], self.nodes.psi[self.dst[ids]], theta))
        return xy[:, 0], xy[:, 1], theta, chord, coef

    def src_of(self, ids: np.ndarray) -> np.ndarray:
        """Source nodes of arcs ``ids`` (a binary search in ``indptr``; no (n_arcs,) array)."""
        if self._given["src"] is not None:
            return self._given["src"][ids].astype(np.int64)
        return np.searchsorted(self.indptr, ids, side="right") - 1

    @cached_property
    def _columns_all(self) -> tuple:
        """(x0, y0, θ, L, coef) of every arc, derived once (the whole-graph properties share it)."""
        cols = self.arc_columns(np.arange(self.n_arcs))
        for a in cols:
            a.setflags(write=False)
        return cols

    def _all(self, k: int):
        return self._columns_all[k]

    @cached_property
    def theta(self) -> np.ndarray:
        """(n_arcs,) chord angle, rad from east, CCW."""
        return self._given["theta"] if self._given["theta"] is not None else self._all(2)

    @cached_property
    def chord(self) -> np.ndarray:
        """(n_arcs,) chord length L, m."""
        return self._given["chord"] if self._given["chord"] is not None else self._all(3)

    @cached_property
    def coef(self) -> np.ndarray:
        """(n_arcs, l+1) chord-frame polynomial on u ∈ [0, 1], m."""
        return self._given["coef"] if self._given["coef"] is not None else self._all(4)

    @cached_property
    def _arc_keys(self) -> np.ndarray:
        return self.src.astype(np.int64) * self.n_nodes + self.dst

    def arc_ids(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Arc indices of node pairs i → j (which must be arcs): a search within each row of ``indptr``."""
        i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
        out = np.empty(len(i), np.int64)
        ip, dst = self.indptr, self.dst
        for k, (a, b) in enumerate(zip(i.tolist(), j.tolist())):  # a route's few dozen arcs
            lo = int(ip[a])
            out[k] = lo + int(np.searchsorted(dst[lo:int(ip[a + 1])], b))
        return out

    def boxes(self, ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Boxes (lo (k, 2), hi (k, 2)) m, ENU, that contain arcs ``ids`` (all: None): the stored
        quantized ones, rounded outwards (made once for a graph built in memory)."""
        ids = np.arange(self.n_arcs) if ids is None else np.asarray(ids, np.int64)
        box = self._given["box"]
        if box is None:  # a graph made in memory: its boxes once, as the file would hold them
            box, self.box_quantum_m, self.box_reach_m = self._quantized_boxes()
            box.setflags(write=False)
            self._given["box"] = box
        xy = self.nodes.positions[self.nodes.pos[self.src_of(ids)]]
        q = self.box_quantum_m
        b = np.asarray(box[ids], np.float64) * q
        return xy + b[:, :2], xy + b[:, 2:]

    def arcs_meeting(self, nodes: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        """Ids (int64, ascending) of the arcs leaving ``nodes`` (ascending) whose stored box meets the
        rectangle [x0, x1] × [y0, y1] (ENU m): per node, the rectangle in box quanta; per arc, four
        int16 comparisons (no per-arc float work: a pop-up zone tests millions of arcs this way)."""
        nodes = np.asarray(nodes, np.int64)
        if len(nodes) == 0:
            return np.zeros(0, np.int64)
        self.boxes(np.zeros(0, np.int64))  # (made once for a graph built in memory)
        box, q = self._given["box"], self.box_quantum_m
        xy = self.nodes.positions[self.nodes.pos[nodes]]
        # box lo ≤ x1 ⟺ b0 ≤ (x1 − x_src)/q, box hi ≥ x0 ⟺ b2 ≥ (x0 − x_src)/q (and in y)
        lim = np.column_stack([(x1 - xy[:, 0]) / q, (y1 - xy[:, 1]) / q, (x0 - xy[:, 0]) / q, (y0 - xy[:, 1]) / q])
        lim = np.clip(np.column_stack([np.floor(lim[:, :2]), np.ceil(lim[:, 2:])]), -32768, 32767).astype(np.int16)
        ip = self.indptr
        a, b = ip[nodes], ip[nodes + 1]
        n = b - a
        ids = np.repeat(a, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
        bx = box[ids]
        lim = np.repeat(lim, n, axis=0)
        hit = (bx[:, 0] <= lim[:, 0]) & (bx[:, 1] <= lim[:, 1]) & (bx[:, 2] >= lim[:, 2]) & (bx[:, 3] >= lim[:, 3])
        return ids[hit]

    @cached_property
    def box_reach_m(self) -> float:
        """How far (m) any arc's box reaches from its source node (stored with the boxes)."""
        self.boxes(np.zeros(0, np.int64))  # made with the boxes
        return self.__dict__["box_reach_m"]

    @property
    def fingerprint(self) -> str:
        return self.airspace.fingerprint()

    def check_airspace(self, airspace: Airspace, source: str = "the configuration") -> None:
        """Refuse to use this graph for a different airspace."""
        mine, theirs = self.airspace.fingerprint(), airspace.fingerprint()
        if mine != theirs:
            raise AirspaceMismatchError(
                self.settings.get("path", "graph"),
                f"built for airspace {mine[:12]} but {source} describes airspace {theirs[:12]}; "
                "rebuild it with `cpgplan build CONFIG -o GRAPH` for this airspace",
            )

    def verify(self, timeout_s: float | None = None) -> None:
        """Wait for the check of the arc arrays started at :meth:`load`; GraphFileError if one of
        them does not match its stored SHA-256 (a graph made in memory has nothing to check)."""
        if self._verifier is not None:
            self._verifier.join(timeout_s)
            if self._verifier.is_alive():
                raise GraphFileError(self.settings.get("path", "graph"), "its check did not finish in time")
        if self._verify_error is not None:
            raise GraphFileError(self.settings.get("path", "graph"), self._verify_error)

    # -- storage ---------------------------------------------------------------
    def _quantized_boxes(self) -> tuple[np.ndarray, float, float]:
        """(n_arcs, 4) int16 boxes relative to each arc's source node, their quantum (m) and reach (m)."""
        n = self.n_arcs
        out = np.zeros((n, 4), np.int16)
        xy_all = self.nodes.positions[self.nodes.pos]
        step = 1 << 20
        los, his = [], []
        for a in range(0, n, step):
            ids = np.arange(a, min(n, a + step))
            lo, hi = arc_boxes(*self.arc_columns(ids))
            xy = xy_all[self.src_of(ids)]
            los.append(lo - xy)
            his.append(hi - xy)
        lo = np.concatenate(los) if los else np.zeros((0, 2))
        hi = np.concatenate(his) if his else np.zeros((0, 2))
        biggest = float(max(np.abs(lo).max(initial=1.0), np.abs(hi).max(initial=1.0)))
        q = 2.0 ** np.ceil(np.log2(biggest / BOX_QUANTA))
        out[:, :2] = np.floor(lo / q) - 1  # outwards, one quantum more for the subtraction's rounding
        out[:, 2:] = np.ceil(hi / q) + 1
        far = np.maximum(np.abs(out[:, :2]), np.abs(out[:, 2:])).astype(np.float64) * q
        return out, float(q), float(np.hypot(far[:, 0], far[:, 1]).max(initial=0.0))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        if self._given["box"] is not None:
            box, q, reach = self._given["box"], self.box_quantum_m, self.box_reach_m
        else:
            box, q, reach = self._quantized_boxes()
        arrays = {"positions": self.nodes.positions, "pos": self.nodes.pos, "psi": self.nodes.psi,
                  "grid_values": self.grid.values, "indptr": self.indptr, "dst": self.dst, "length": self.length,
                  "box": box, "components": self.components()}
        if self.cost is not None:
            arrays["cost"] = self.cost
        if self.order != 3:
            arrays["coef"] = self.coef
        settings = {k: v for k, v in self.settings.items() if k != "path"}
        header = {
            "format": FORMAT, "version": FORMAT_VERSION, "dims": 2,
            "airspace": self.airspace.to_dict(), "airspace_hash": self.airspace.fingerprint(),
            "settings": settings, "settings_hash": settings_hash(settings),
            "grid": {"x0": self.grid.x0, "y0": self.grid.y0, "cell_m": self.grid.cell_m},
            "order": self.order, "box_quantum_m": q, "box_reach_m": reach, "n_nodes": self.n_nodes, "n_arcs": self.n_arcs,
        }
        if self.order > 3:  # the curvature screen's LP constants: a new process's first query need not solve them
            from cpgplan.arcs.qp import curvature_constants

            c = curvature_constants(self.order, int(settings["arcs"]["curvature_samples"]))
            header["curvature"], header["curvature_hash"] = c, settings_hash(c)
        return write_mapped(path, header, arrays)

    @classmethod
    def load(cls, path: str | Path) -> "CoreGraph":
        """Open a graph file by memory-mapping its arrays (see the module docstring)."""
        path = Path(path)
        header, arrays, verifier, errors = open_mapped(path)
        need = {"positions", "pos", "psi", "grid_values", "indptr", "dst", "length", "box"}
        need |= {"cost"} if "cost" in header["arrays"] else set()
        need |= {"coef"} if header.get("order", 3) != 3 else set()
        missing = sorted(need - set(arrays))
        if missing:
            raise GraphFileError(path, f"graph file lacks arrays {missing}: truncated or corrupted; rebuild it")
        airspace = Airspace.from_dict(header["airspace"])
        if airspace.fingerprint() != header.get("airspace_hash"):
            raise GraphFileError(path, "airspace hash mismatch: the header is corrupted; rebuild it")
        if settings_hash(header["settings"]) != header.get("settings_hash"):
            raise GraphFileError(path, "settings hash mismatch: the header is corrupted; rebuild it")
        n, m = len(arrays["pos"]), len(arrays["dst"])
        ip = arrays["indptr"]
        if len(ip) != n + 1 or ip[0] != 0 or ip[-1] != m or any(len(arrays[k]) != m for k in need - {
                "positions", "pos", "psi", "grid_values", "indptr"}):
            raise GraphFileError(path, "array sizes do not agree: the graph file is corrupted; rebuild it")
        c = header.get("curvature")
        if isinstance(c, dict) and settings_hash(c) == header.get("curvature_hash"):
            from cpgplan.arcs.qp import seed_curvature_constants

            seed_curvature_constants(c)  # (malformed: ignored, made again when needed)
        g = header["grid"]
        graph = cls(airspace, Nodes(arrays["positions"], arrays["pos"], arrays["psi"]), arrays["dst"], arrays["length"],
                    ClearanceGrid(g["x0"], g["y0"], g["cell_m"], arrays["grid_values"]),
                    dict(header["settings"], path=str(path)), arrays.get("cost"), indptr=ip,
                    coef=arrays.get("coef"), box=arrays["box"], box_quantum_m=float(header["box_quantum_m"]),
                    box_reach_m=float(header["box_reach_m"]),
                    verifier=verifier)
        comp = arrays.get("components")  # (older files: labelled at the first query that needs them)
        if comp is not None and comp.shape == (n,) and comp.dtype == np.int32:
            graph._components = comp
        errors.append(graph)  # the verifier thread reports into the graph
        return graph


def csr_weights(src: np.ndarray, dst: np.ndarray, length: np.ndarray, n: int) -> sp.csr_matrix:
    """CSR (n, n) of arcs sorted by (src, dst): the k-th stored entry is arc k (no copy, no sort)."""
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    return sp.csr_matrix((length, dst, indptr), shape=(n, n))
