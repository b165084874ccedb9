"""The graph files' containers: the memory-mapped format-3 file of 2-D graphs and the ``.npz`` of
3-D graphs, with their headers and array checksums.

What a container holds (the arrays and the header's keys) is :mod:`cpgplan.graph.storage`'s and
:mod:`cpgplan.graph.storage3d`'s business; this module only writes, reads and checks the bytes.
Split from :mod:`cpgplan.graph.storage` (issue 17), which keeps the graph itself.
"""


from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import numpy as np

from cpgplan.errors import GraphFileError

FORMAT = "cpg-graph"
FORMAT_VERSION = 3  # 3: memory-mapped 2-D graphs with derived θ, L and cubic coefficients (3-D: .npz)
MAGIC = b"CPG-GRAPH\n"
ALIGN = 64
EAGER_CHECK_BYTES = 8 << 20  # arrays up to this size are hashed at open; larger ones in a thread


# -- the memory-mapped container (2-D graphs) ---------------------------------------------
def _sha256(a: np.ndarray) -> str:
    h = hashlib.sha256()
    flat = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    for i in range(0, len(flat), 64 << 20):
        h.update(flat[i:i + (64 << 20)])
    return h.hexdigest()


def write_mapped(path: Path, header: dict, arrays: dict) -> Path:
    """Write ``header`` + ``arrays`` (little-endian, 64-byte aligned) atomically to ``path``."""
    descr, offset = {}, 0
    for k, a in arrays.items():
        a = np.ascontiguousarray(a)
        arrays[k] = a.astype(a.dtype.newbyteorder("<"), copy=False)
        descr[k] = {"dtype": arrays[k].dtype.str, "shape": list(a.shape), "offset": offset, "sha256": _sha256(arrays[k])}
        offset += -(-a.nbytes // ALIGN) * ALIGN
    header = dict(header, arrays=descr)
    blob = json.dumps(header).encode()
    head = MAGIC + len(blob).to_bytes(8, "little") + blob
    start = -(-len(head) // ALIGN) * ALIGN
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(head + b"\0" * (start - len(head)))
        for k, a in arrays.items():
            f.seek(start + descr[k]["offset"])
            f.write(memoryview(a.reshape(-1).view(np.uint8)))
        f.truncate(start + offset)
    tmp.replace(path)
    return path


def read_header(path: Path) -> tuple[dict, int]:
    """(header, offset of the first array) of a mapped graph file; GraphFileError if it is none."""
    if not path.is_file():
        raise GraphFileError(path, "no such graph file; build one with `cpgplan build CONFIG -o GRAPH`")
    try:
        with open(path, "rb") as f:
            magic = f.read(len(MAGIC))
            if magic != MAGIC:
                raise GraphFileError(path, _not_mapped(path, magic))
            n = int.from_bytes(f.read(8), "little")
            if not 0 < n < 1 << 28:
                raise GraphFileError(path, "the graph file's header is corrupted; rebuild it")
            blob = f.read(n)
        header = json.loads(blob.decode())
    except GraphFileError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise GraphFileError(path, f"cannot read graph file (truncated or corrupted: {e}); rebuild it") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise GraphFileError(path, "not a CPG graph file")
    if header.get("version") != FORMAT_VERSION:
        raise GraphFileError(path, f"graph format version {header.get('version')} is not supported (this cpgplan reads "
                                   f"version {FORMAT_VERSION}); rebuild it with `cpgplan build`")
    return header, -(-(len(MAGIC) + 8 + n) // ALIGN) * ALIGN


def _not_mapped(path: Path, magic: bytes) -> str:
    """Why a file without the magic line is not a 2-D graph: a 3-D or an older graph (.npz), or no graph."""
    if magic.startswith(b"PK"):
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["header"]).decode()) if "header" in z.files else {}
        except Exception:  # noqa: BLE001 - any failure: it is no graph of ours
            header = {}
        if header.get("format") == FORMAT and header.get("dims", 2) == 3:
            return "is a 3-D graph: load it with cpgplan.graph.storage3d.load_graph and plan with E,N,U,HDG poses"
        if header.get("format") == FORMAT:
            return (f"is a 2-D graph of format version {header.get('version')} (this cpgplan reads version "
                    f"{FORMAT_VERSION}); rebuild it with `cpgplan build CONFIG -o GRAPH`")
    return "not a CPG graph file (no header)"


def open_mapped(path: Path):
    """(header, arrays memory-mapped read-only, the thread checking the large ones, the list the
    thread reports into). Small arrays are checked here (GraphFileError on a mismatch)."""
    header, start = read_header(path)
    size = path.stat().st_size
    arrays, large = {}, []
    try:
        for k, d in header["arrays"].items():
            dt, shape, off = np.dtype(d["dtype"]), tuple(int(v) for v in d["shape"]), int(d["offset"])
            nbytes = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            if off < 0 or start + off + nbytes > size:
                raise GraphFileError(path, "the graph file is truncated; rebuild it")
            a = (np.memmap(path, dt, "r", start + off, shape) if nbytes else np.zeros(shape, dt))
            a = np.asarray(a) if nbytes else a  # an ndarray view on the map
            arrays[k] = a
            if nbytes <= EAGER_CHECK_BYTES:
                if _sha256(a) != d["sha256"]:
                    raise GraphFileError(path, f"checksum mismatch in {k!r}: the graph file is corrupted; rebuild it")
            else:
                large.append((k, d["sha256"]))
    except GraphFileError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise GraphFileError(path, f"the graph file's array table is corrupted ({e}); rebuild it") from None
    sink: list = []

    def check():
        for k, digest in large:
            if _sha256(arrays[k]) != digest:
                msg = f"checksum mismatch in {k!r}: the graph file is corrupted; rebuild it"
                while not sink:  # the graph is made right after the thread starts
                    threading.Event().wait(0.001)
                sink[0]._verify_error = msg
                return

    verifier = threading.Thread(target=check, name=f"verify {path.name}", daemon=True) if large else None
    if verifier is not None:
        verifier.start()
    return header, arrays, verifier, sink


# -- the .npz container (3-D graphs, cpgplan.graph.storage3d) ---------------------------------------
def write_graph_file(path: Path, header: dict, arrays: dict, names) -> Path:
    """Write ``arrays`` and the JSON ``header`` (plus the checksum of ``names``) atomically as .npz."""
    header = dict(header, checksum=array_checksum(arrays, names))
    blob = np.frombuffer(json.dumps(header).encode(), np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, header=blob, **arrays)
    tmp.replace(path)
    return path


def array_checksum(arrays: dict, names) -> str:
    h = hashlib.sha256()
    for k in names:
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()
