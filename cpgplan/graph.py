"""The stored Core Paths Graph: nodes, arcs as columns of arrays, a CSR weight matrix.

Arcs are kept sorted by (src, dst), so the CSR matrix of weights W[i, j] (the
true arc length, m) is the arc table itself: the k-th stored entry *is* arc k.
Nothing is pickled: a graph file is an ``.npz`` of plain arrays plus one JSON
header (format, version, the airspace it was built for, the build settings,
their hashes and a SHA-256 of every array), loaded with ``allow_pickle=False``.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from cpgplan.airspace import Airspace, canonical_json
from cpgplan.clearance import ClearanceGrid
from cpgplan.cost import CostSettings
from cpgplan.errors import AirspaceMismatchError, GraphFileError
from cpgplan.nodes import Nodes

FORMAT = "cpg-graph"
FORMAT_VERSION = 2  # 2: the margin keeps arcs off the domain's edge too (graphs of version 1 were proven without)

_ARRAYS = ("positions", "pos", "psi", "src", "dst", "theta", "chord", "length", "coef", "grid_values")


def settings_hash(settings: dict) -> str:
    return hashlib.sha256(canonical_json(settings).encode()).hexdigest()


class Weighted:
    """The weights of a stored graph (2-D or 3-D): its arcs' eq. (5) costs when it was built with a
    [cost] table, else their lengths. Needs ``src``, ``dst``, ``length``, ``cost``, ``n_nodes`` and
    ``settings``."""

    def weights(self) -> sp.csr_matrix:
        """CSR matrix (N, N): W[i, j] = the weight of arc i → j; entry k is arc k."""
        return csr_weights(self.src, self.dst, self.length if self.cost is None else self.cost, self.n_nodes)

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


@dataclass(frozen=True)
class CoreGraph(Weighted):
    """A read-only CPG. Arc arrays are (n_arcs,) unless noted; lengths in metres."""

    airspace: Airspace
    nodes: Nodes
    src: np.ndarray  # int32
    dst: np.ndarray  # int32
    theta: np.ndarray  # chord angle, rad from east, CCW
    chord: np.ndarray  # chord length L, m
    length: np.ndarray  # true arc length (the weight), m
    coef: np.ndarray  # (n_arcs, l+1) chord-frame polynomial on u ∈ [0, 1], m
    grid: ClearanceGrid
    settings: dict
    cost: np.ndarray | None = None  # (n_arcs,) eq. (5) cost of each arc (cpgplan.cost); None: the length

    def __post_init__(self):
        for a in (self.src, self.dst, self.theta, self.chord, self.length, self.coef,
                  self.nodes.positions, self.nodes.pos, self.nodes.psi, *(() if self.cost is None else (self.cost,))):
            a.setflags(write=False)

    # -- derived views ---------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def n_arcs(self) -> int:
        return len(self.src)

    @property
    def order(self) -> int:
        return self.coef.shape[1] - 1

    @cached_property
    def _arc_keys(self) -> np.ndarray:
        return self.src.astype(np.int64) * self.n_nodes + self.dst

    def arc_ids(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Arc indices of node pairs i → j (which must be arcs)."""
        return np.searchsorted(self._arc_keys, np.asarray(i, np.int64) * self.n_nodes + j)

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

    # -- storage ---------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        arrays = {
            "positions": self.nodes.positions, "pos": self.nodes.pos, "psi": self.nodes.psi,
            "src": self.src, "dst": self.dst, "theta": self.theta, "chord": self.chord,
            "length": self.length, "coef": self.coef, "grid_values": self.grid.values,
        }
        names = _ARRAYS
        if self.cost is not None:
            arrays["cost"], names = self.cost, _ARRAYS + ("cost",)
        header = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "airspace": self.airspace.to_dict(),
            "airspace_hash": self.airspace.fingerprint(),
            "settings": {k: v for k, v in self.settings.items() if k != "path"},
            "settings_hash": settings_hash({k: v for k, v in self.settings.items() if k != "path"}),
            "grid": {"x0": self.grid.x0, "y0": self.grid.y0, "cell_m": self.grid.cell_m},
            "has_cost": self.cost is not None,
        }
        return write_graph_file(path, header, arrays, names)

    @classmethod
    def load(cls, path: str | Path) -> "CoreGraph":
        path = Path(path)
        if not path.is_file():
            raise GraphFileError(path, "no such graph file; build one with `cpgplan build CONFIG -o GRAPH`")
        try:
            with np.load(path, allow_pickle=False) as z:
                names = set(z.files)
                if "header" not in names:
                    raise GraphFileError(path, "not a CPG graph file (no header)")
                header = json.loads(bytes(z["header"]).decode())
                if header.get("format") != FORMAT:
                    raise GraphFileError(path, "not a CPG graph file")
                if header.get("version") != FORMAT_VERSION:
                    raise GraphFileError(
                        path, f"graph format version {header.get('version')} is not supported "
                        f"(this cpgplan reads version {FORMAT_VERSION}); rebuild it with `cpgplan build`")
                if header.get("dims", 2) != 2:
                    raise GraphFileError(path, "is a 3-D graph: load it with cpgplan.graph3d.load_graph and plan "
                                               "with E,N,U,HDG poses")
                wanted = _ARRAYS + (("cost",) if header.get("has_cost") else ())
                missing = [k for k in wanted if k not in names]
                if missing:
                    raise GraphFileError(path, f"graph file lacks arrays {missing}: truncated or corrupted")
                arrays = {k: z[k] for k in wanted}
        except GraphFileError:
            raise
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, UnicodeDecodeError) as e:
            raise GraphFileError(path, f"cannot read graph file (truncated or corrupted: {e}); rebuild it") from None
        if array_checksum(arrays, wanted) != header.get("checksum"):
            raise GraphFileError(path, "checksum mismatch: the graph file is corrupted; rebuild it")
        airspace = Airspace.from_dict(header["airspace"])
        if airspace.fingerprint() != header.get("airspace_hash"):
            raise GraphFileError(path, "airspace hash mismatch: the header is corrupted; rebuild it")
        g = header["grid"]
        settings = dict(header["settings"], path=str(path))
        return cls(
            airspace=airspace,
            nodes=Nodes(arrays["positions"], arrays["pos"], arrays["psi"]),
            src=arrays["src"], dst=arrays["dst"], theta=arrays["theta"], chord=arrays["chord"],
            length=arrays["length"], coef=arrays["coef"],
            grid=ClearanceGrid(g["x0"], g["y0"], g["cell_m"], arrays["grid_values"]),
            settings=settings, cost=arrays.get("cost"),
        )


def csr_weights(src: np.ndarray, dst: np.ndarray, length: np.ndarray, n: int) -> sp.csr_matrix:
    """CSR (n, n) of arcs sorted by (src, dst): the k-th stored entry is arc k (no copy, no sort)."""
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    return sp.csr_matrix((length, dst, indptr), shape=(n, n))


def write_graph_file(path: Path, header: dict, arrays: dict, names=_ARRAYS) -> Path:
    """Write ``arrays`` and the JSON ``header`` (plus the checksum of ``names``) atomically."""
    header = dict(header, checksum=array_checksum(arrays, names))
    blob = np.frombuffer(json.dumps(header).encode(), np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, header=blob, **arrays)
    tmp.replace(path)
    return path


def array_checksum(arrays: dict, names=_ARRAYS) -> str:
    h = hashlib.sha256()
    for k in names:
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()
