"""The stored graph: round trip, and refusal of mismatched, truncated, corrupted or foreign files."""

import json
import zipfile

import numpy as np
import pytest

from cpgplan.errors import AirspaceMismatchError, GraphFileError
from cpgplan.graph import CoreGraph

from scenarios import small_airspace


def test_save_load_round_trip(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    g2 = CoreGraph.load(p)
    for name in ("src", "dst", "theta", "chord", "length", "coef"):
        np.testing.assert_array_equal(getattr(g2, name), getattr(graph, name))
    np.testing.assert_array_equal(g2.nodes.xy, graph.nodes.xy)
    np.testing.assert_array_equal(g2.grid.values, graph.grid.values)
    assert g2.airspace.fingerprint() == graph.airspace.fingerprint()
    assert (g2.weights() != graph.weights()).nnz == 0
    assert not g2.src.flags.writeable


def test_csr_entries_are_the_arcs(graph):
    w = graph.weights()
    assert w.nnz == graph.n_arcs  # no duplicate (i, j) summed away, no stored zeros
    assert (w.data > 0).all()
    k = np.random.default_rng(0).integers(0, graph.n_arcs, 50)
    np.testing.assert_array_equal(w[graph.src[k], graph.dst[k]].A1, graph.length[k])
    np.testing.assert_array_equal(graph.arc_ids(graph.src[k], graph.dst[k]), k)


def test_graph_for_another_airspace_is_refused(graph):
    other = small_airspace(margin_m=11.0)
    with pytest.raises(AirspaceMismatchError, match="rebuild"):
        graph.check_airspace(other)
    graph.check_airspace(small_airspace(margin_m=10.0))  # the same airspace passes


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.5, 0.9, 0.999])
def test_truncated_file_is_refused(graph, tmp_path, frac):
    p = graph.save(tmp_path / "g.npz")
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * frac)])
    with pytest.raises(GraphFileError, match="truncated|corrupt|not a CPG"):
        CoreGraph.load(p)


def test_flipped_byte_is_refused(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    data = bytearray(p.read_bytes())
    with zipfile.ZipFile(p) as z:
        info = z.getinfo("length.npy")
    off = info.header_offset + 30 + len(info.filename) + 200  # inside the stored array
    data[off] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(GraphFileError, match="corrupt|checksum"):
        CoreGraph.load(p)


def test_edited_array_with_valid_zip_is_refused(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["length"] = arrays["length"] * 0.5
    with open(p, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(GraphFileError, match="checksum"):
        CoreGraph.load(p)


def test_unknown_version_is_refused(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["header"]).decode())
    header["version"] = 99
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    with open(p, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(GraphFileError, match="version 99"):
        CoreGraph.load(p)


def test_foreign_and_missing_files_are_refused(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(p, a=np.arange(3))
    with pytest.raises(GraphFileError, match="not a CPG"):
        CoreGraph.load(p)
    with pytest.raises(GraphFileError, match="no such graph file"):
        CoreGraph.load(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(GraphFileError):
        CoreGraph.load(tmp_path / "text.npz")


def test_object_arrays_are_never_unpickled(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["coef"] = np.array([object()], dtype=object)
    with open(p, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(GraphFileError):
        CoreGraph.load(p)


def test_header_airspace_edited_without_its_hash_is_refused(graph, tmp_path):
    """A header whose zones were edited (here: circle C shrunk to 20 m) no longer matches the
    hash stored beside them: the graph's arcs were proven for other zones."""
    p = graph.save(tmp_path / "g.npz")
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(bytes(arrays["header"]).decode())
    circles = header["airspace"]["circles"]
    assert circles and circles[0]["radius_m"] == 120.0
    circles[0]["radius_m"] = 20.0
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    with open(p, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(GraphFileError, match="airspace hash mismatch"):
        CoreGraph.load(p)
