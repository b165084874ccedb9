"""The stored 3-D Core Paths Graph (paper Sec. V.C).

A 3-D node is a 2-D node (position × direction, :class:`~cpgplan.graph.nodes.Nodes`)
on an altitude layer: node id = layer · N2 + 2-D node id. A 3-D arc is a 2-D
*horizontal arc* (stored once, shared by every layer pair it serves) plus the
altitude profile between the two nodes' layers (:mod:`cpgplan.arcs.vertical`; it is a
function of the two altitudes and the profile, so it is not stored). Arc
arrays are columns: ``src``, ``dst``, ``harc`` (index into the horizontal
table) and ``length`` (the 3-D length, the weight), sorted by (src, dst).

Storage: the same ``.npz`` + JSON header as :class:`~cpgplan.graph.storage.CoreGraph`
(no pickle, SHA-256 of every array), with ``"dims": 3``, the 3-D airspace
(bands, altitude limits) and the vertical settings in the header.
:func:`load_graph` opens either kind.

Why a module of its own beside :mod:`cpgplan.graph.storage`: the 3-D arc is a different object
(a shared horizontal arc × a layer pair, its altitude profile derived, not stored) and the file
another container (``.npz``, not memory-mapped). What is the same is shared: the weights and
search arrays (:class:`~cpgplan.graph.storage.Weighted`), the settings hash and the container
code (:mod:`cpgplan.graph.container`). The 3-D trajectory is
:class:`cpgplan.query.trajectory.Trajectory3D`.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from cpgplan.airspace.volumes import Airspace3D
from cpgplan.airspace.clearance import ClearanceGrid
from cpgplan.errors import AirspaceMismatchError, GraphFileError
from cpgplan.graph.container import FORMAT, FORMAT_VERSION, array_checksum, write_graph_file
from cpgplan.graph.container import MAGIC as MAPPED_MAGIC
from cpgplan.graph.storage import Weighted, settings_hash
from cpgplan.graph.nodes import Nodes
from cpgplan.arcs.vertical import VerticalSettings, profile_coef

_ARRAYS = ("positions", "pos", "psi", "node_ok", "h_src", "h_dst", "h_theta", "h_chord", "h_length", "h_coef",
           "src", "dst", "harc", "length", "grid_values")


@dataclass(frozen=True)
class CoreGraph3D(Weighted):
    """A read-only 3-D CPG; ``nodes`` are the 2-D nodes replicated on ``vertical.layers_m``."""

    airspace: Airspace3D
    vertical: VerticalSettings
    nodes: Nodes  # 2-D nodes: positions (P, 2) m, pos (N2,), psi (N2,) rad
    node_ok: np.ndarray  # (n_layers, N2) bool: the node exists (Δ-compatible at that altitude)
    h_src: np.ndarray  # (n_h,) int32 2-D node ids
    h_dst: np.ndarray
    h_theta: np.ndarray  # (n_h,) chord angle, rad
    h_chord: np.ndarray  # (n_h,) m
    h_length: np.ndarray  # (n_h,) horizontal arc length, m
    h_coef: np.ndarray  # (n_h, l+1) chord-frame polynomial, m
    src: np.ndarray  # (n_arcs,) int32 3-D node ids
    dst: np.ndarray
    harc: np.ndarray  # (n_arcs,) int32 index into the horizontal table
    length: np.ndarray  # (n_arcs,) 3-D arc length (the weight), m
    grid: ClearanceGrid  # clearance grid of the zones that block at every altitude
    settings: dict
    cost: np.ndarray | None = None  # (n_arcs,) eq. (5) cost of each 3-D arc (cpgplan.graph.cost); None: the length

    dims = 3

    def __post_init__(self):
        for name in _ARRAYS[:-1]:
            a = self._array(name)
            a.setflags(write=False)
        if self.cost is not None:
            self.cost.setflags(write=False)

    def _array(self, name: str) -> np.ndarray:
        if name in ("positions", "pos", "psi"):
            return getattr(self.nodes, name)
        if name == "grid_values":
            return self.grid.values
        return getattr(self, name)

    # -- views -----------------------------------------------------------------------
    @property
    def n_layers(self) -> int:
        return len(self.vertical.layers_m)

    @property
    def n_nodes_2d(self) -> int:
        return len(self.nodes)

    @property
    def n_nodes(self) -> int:
        return self.n_layers * self.n_nodes_2d

    @property
    def n_arcs(self) -> int:
        return len(self.src)

    @property
    def layers(self) -> np.ndarray:
        return np.asarray(self.vertical.layers_m, float)

    def node_xyz(self, ids) -> np.ndarray:
        """(n, 3) ENU m of 3-D nodes ``ids``."""
        ids = np.asarray(ids, np.int64)
        xy = self.nodes.xy[ids % self.n_nodes_2d]
        return np.column_stack([xy, self.layers[ids // self.n_nodes_2d]])

    @cached_property
    def _arc_keys(self) -> np.ndarray:
        return self.src.astype(np.int64) * self.n_nodes + self.dst

    def arc_ids(self, i, j) -> np.ndarray:
        return np.searchsorted(self._arc_keys, np.asarray(i, np.int64) * self.n_nodes + j)

    def arc_columns(self, ids) -> tuple:
        """(x0, y0, theta, chord, coef, zcoef) of graph arcs ``ids`` (for trajectories and plots)."""
        ids = np.asarray(ids, np.int64)
        h = self.harc[ids]
        xy = self.nodes.xy[self.h_src[h]]
        z0 = self.layers[self.src[ids] // self.n_nodes_2d]
        z1 = self.layers[self.dst[ids] // self.n_nodes_2d]
        return (xy[:, 0], xy[:, 1], self.h_theta[h], self.h_chord[h], self.h_coef[h],
                profile_coef(self.vertical.profile, z0, z1))

    def check_airspace(self, airspace, source: str = "the configuration") -> None:
        mine, theirs = self.airspace.fingerprint(), airspace.fingerprint()
        if mine != theirs:
            raise AirspaceMismatchError(
                self.settings.get("path", "graph"),
                f"built for 3-D airspace {mine[:12]} but {source} describes airspace {theirs[:12]}; "
                "rebuild it with `cpgplan build CONFIG -o GRAPH`")

    # -- storage ---------------------------------------------------------------------
    def save(self, path) -> Path:
        path = Path(path)
        arrays = {k: self._array(k) for k in _ARRAYS}
        names = _ARRAYS
        if self.cost is not None:
            arrays["cost"], names = self.cost, _ARRAYS + ("cost",)
        settings = {k: v for k, v in self.settings.items() if k != "path"}
        header = {
            "format": FORMAT, "version": FORMAT_VERSION, "dims": 3,
            "airspace": self.airspace.to_dict(), "airspace_hash": self.airspace.fingerprint(),
            "vertical": self.vertical.as_dict(),
            "settings": settings, "settings_hash": settings_hash(settings),
            "grid": {"x0": self.grid.x0, "y0": self.grid.y0, "cell_m": self.grid.cell_m},
            "has_cost": self.cost is not None,
        }
        return write_graph_file(path, header, arrays, names)

    @classmethod
    def load(cls, path) -> "CoreGraph3D":
        path = Path(path)
        header, arrays = _read(path)
        if header.get("dims", 2) != 3:
            raise GraphFileError(path, "is a 2-D graph; plan on it with E,N,HDG poses (no altitude)")
        names = _ARRAYS + (("cost",) if header.get("has_cost") else ())
        missing = [k for k in names if k not in arrays]
        if missing:
            raise GraphFileError(path, f"graph file lacks arrays {missing}: truncated or corrupted")
        if array_checksum(arrays, names) != header.get("checksum"):
            raise GraphFileError(path, "checksum mismatch: the graph file is corrupted; rebuild it")
        a3 = Airspace3D.from_dict(header["airspace"])
        if a3.fingerprint() != header.get("airspace_hash"):
            raise GraphFileError(path, "airspace hash mismatch: the header is corrupted; rebuild it")
        g = header["grid"]
        return cls(
            airspace=a3, vertical=VerticalSettings.from_dict(header["vertical"]),
            nodes=Nodes(arrays["positions"], arrays["pos"], arrays["psi"]), node_ok=arrays["node_ok"],
            h_src=arrays["h_src"], h_dst=arrays["h_dst"], h_theta=arrays["h_theta"], h_chord=arrays["h_chord"],
            h_length=arrays["h_length"], h_coef=arrays["h_coef"], src=arrays["src"], dst=arrays["dst"],
            harc=arrays["harc"], length=arrays["length"],
            grid=ClearanceGrid(g["x0"], g["y0"], g["cell_m"], arrays["grid_values"]),
            settings=dict(header["settings"], path=str(path)), cost=arrays.get("cost"))


def _read(path: Path) -> tuple[dict, dict]:
    if not path.is_file():
        raise GraphFileError(path, "no such graph file; build one with `cpgplan build CONFIG -o GRAPH`")
    with open(path, "rb") as f:
        if f.read(len(MAPPED_MAGIC)) == MAPPED_MAGIC:
            raise GraphFileError(path, "is a 2-D graph; plan on it with E,N,HDG poses (no altitude)")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "header" not in z.files:
                raise GraphFileError(path, "not a CPG graph file (no header)")
            header = json.loads(bytes(z["header"]).decode())
            if header.get("format") != FORMAT:
                raise GraphFileError(path, "not a CPG graph file")
            if header.get("version") != FORMAT_VERSION:
                raise GraphFileError(path, f"graph format version {header.get('version')} is not supported; rebuild it")
            arrays = {k: z[k] for k in z.files if k != "header"}
    except GraphFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, UnicodeDecodeError) as e:
        raise GraphFileError(path, f"cannot read graph file (truncated or corrupted: {e}); rebuild it") from None
    return header, arrays


def graph_dims(path) -> int:
    """2 or 3: the dimension of the graph stored in ``path`` (reads the header only)."""
    path = Path(path)
    if not path.is_file():
        raise GraphFileError(path, "no such graph file; build one with `cpgplan build CONFIG -o GRAPH`")
    with open(path, "rb") as f:
        if f.read(len(MAPPED_MAGIC)) == MAPPED_MAGIC:
            return 2
    try:
        with np.load(path, allow_pickle=False) as z:
            if "header" not in z.files:
                raise GraphFileError(path, "not a CPG graph file (no header)")
            return int(json.loads(bytes(z["header"]).decode()).get("dims", 2))
    except GraphFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, UnicodeDecodeError) as e:
        raise GraphFileError(path, f"cannot read graph file (truncated or corrupted: {e}); rebuild it") from None


def load_graph(path):
    """A :class:`~cpgplan.graph.storage.CoreGraph` or a :class:`CoreGraph3D`, whichever the file holds."""
    if graph_dims(path) == 3:
        return CoreGraph3D.load(path)
    from cpgplan.graph.storage import CoreGraph

    return CoreGraph.load(path)
