"""The stored graph: round trip, and refusal of mismatched, truncated, corrupted or foreign files.

The file layout is read here from its documented definition (cpgplan.graph.storage's docstring: a magic
line, a little-endian u64 header length, the JSON header, then 64-byte aligned arrays), not with
cpgplan's reader."""

import json
import threading

import numpy as np
import pytest

from cpgplan.errors import AirspaceMismatchError, GraphFileError
from cpgplan.graph.storage import CoreGraph

from scenarios import small_airspace


def test_save_load_round_trip(graph, tmp_path):
    """θ, L and the cubic coefficients are not stored: derived at load, they are the build's bit for bit."""
    p = graph.save(tmp_path / "g.npz")
    g2 = CoreGraph.load(p)
    g2.verify()
    assert "theta" not in _layout(p)[0]["arrays"] and "coef" not in _layout(p)[0]["arrays"]
    for name in ("src", "dst", "theta", "chord", "length", "coef"):
        np.testing.assert_array_equal(getattr(g2, name), getattr(graph, name))
    k = np.arange(0, graph.n_arcs, 7)
    for a, b in zip(g2.arc_columns(k), graph.arc_columns(k)):
        np.testing.assert_array_equal(a, b)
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


def _layout(p):
    """(header, offset of the arrays) of a graph file, from the documented layout."""
    raw = p.read_bytes()
    assert raw.startswith(b"CPG-GRAPH\n")
    n = int.from_bytes(raw[10:18], "little")
    header = json.loads(raw[18:18 + n])
    return header, -(-(18 + n) // 64) * 64


def _rewrite_header(p, edit):
    raw = p.read_bytes()
    header, start = _layout(p)
    edit(header)
    blob = json.dumps(header).encode()
    head = b"CPG-GRAPH\n" + len(blob).to_bytes(8, "little") + blob
    new_start = -(-len(head) // 64) * 64
    p.write_bytes(head + b"\0" * (new_start - len(head)) + raw[start:])


def test_stored_bytes_per_arc(graph, tmp_path):
    """A cubic graph stores 20 B per arc (dst 4, length 8, box 8) plus node-sized arrays."""
    p = graph.save(tmp_path / "g.npz")
    header, _ = _layout(p)
    per_arc = {k: d for k, d in header["arrays"].items() if d["shape"][:1] == [graph.n_arcs]}
    assert sorted(per_arc) == ["box", "dst", "length"]
    assert sum(np.dtype(d["dtype"]).itemsize * int(np.prod(d["shape"][1:])) for d in per_arc.values()) == 20
    rest = p.stat().st_size - 20 * graph.n_arcs
    assert rest < 200_000 + 16 * graph.n_nodes + graph.grid.values.nbytes


def test_arrays_are_memory_mapped(graph, tmp_path):
    g2 = CoreGraph.load(graph.save(tmp_path / "g.npz"))
    for a in (g2.dst, g2.length, g2.indptr):
        base = a
        while base is not None and not isinstance(base, np.memmap):
            base = base.base
        assert isinstance(base, np.memmap)


def test_stored_boxes_contain_their_arcs(graph, tmp_path):
    g2 = CoreGraph.load(graph.save(tmp_path / "g.npz"))
    lo, hi = g2.boxes()
    x0, y0, th, L, coef = graph.arc_columns(np.arange(graph.n_arcs))
    u = np.linspace(0, 1, 65)
    y = np.polynomial.polynomial.polyval(u, coef.T)  # (n, 65) chord-frame offset
    x = L[:, None] * u[None]
    ex = x0[:, None] + x * np.cos(th)[:, None] - y * np.sin(th)[:, None]
    ey = y0[:, None] + x * np.sin(th)[:, None] + y * np.cos(th)[:, None]
    assert (ex >= lo[:, :1]).all() and (ex <= hi[:, :1]).all()
    assert (ey >= lo[:, 1:]).all() and (ey <= hi[:, 1:]).all()
    # and they are boxes of the arcs (a certified bound of the bulge), not of the city
    slack = 0.5 * L[:, None]
    assert (lo >= np.column_stack([ex.min(1), ey.min(1)]) - slack).all()
    assert (hi <= np.column_stack([ex.max(1), ey.max(1)]) + slack).all()


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.5, 0.9, 0.999])
def test_truncated_file_is_refused(graph, tmp_path, frac):
    p = graph.save(tmp_path / "g.npz")
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * frac)])
    with pytest.raises(GraphFileError, match="truncated|corrupt|not a CPG"):
        CoreGraph.load(p)


def _flip(p, name, at=100):
    header, start = _layout(p)
    data = bytearray(p.read_bytes())
    data[start + header["arrays"][name]["offset"] + at] ^= 0xFF
    p.write_bytes(bytes(data))


def test_flipped_byte_in_a_node_array_is_refused_at_open(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    _flip(p, "psi")
    with pytest.raises(GraphFileError, match="checksum mismatch in 'psi'"):
        CoreGraph.load(p)


def test_flipped_byte_in_an_arc_array_is_found_by_the_check_thread(graph, tmp_path, monkeypatch):
    """Arc arrays are hashed beside the first query, not before it: verify() reports the damage."""
    import cpgplan.graph.container as G

    monkeypatch.setattr(G, "EAGER_CHECK_BYTES", 0)  # every array of this small graph is 'large'
    p = graph.save(tmp_path / "g.npz")
    CoreGraph.load(p).verify()  # intact: passes
    _flip(p, "length", at=8 * (graph.n_arcs // 2))
    g2 = CoreGraph.load(p)
    with pytest.raises(GraphFileError, match="checksum mismatch in 'length'"):
        g2.verify()
    assert not any(t.name.startswith("verify ") for t in threading.enumerate())


def test_edited_digest_table_is_refused(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")

    def shift(h):
        h["arrays"]["dst"]["offset"] += 64 * 10**9  # past the end

    _rewrite_header(p, shift)
    with pytest.raises(GraphFileError, match="truncated"):
        CoreGraph.load(p)


def test_unknown_version_is_refused(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    _rewrite_header(p, lambda h: h.update(version=99))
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


def test_object_dtypes_are_never_unpickled(graph, tmp_path):
    p = graph.save(tmp_path / "g.npz")
    _rewrite_header(p, lambda h: h["arrays"]["psi"].update(dtype="|O"))
    with pytest.raises(GraphFileError):
        CoreGraph.load(p)


def test_header_airspace_edited_without_its_hash_is_refused(graph, tmp_path):
    """A header whose zones were edited (here: circle C shrunk to 20 m) no longer matches the
    hash stored beside them: the graph's arcs were proven for other zones."""
    p = graph.save(tmp_path / "g.npz")

    def shrink(h):
        circles = h["airspace"]["circles"]
        assert circles and circles[0]["radius_m"] == 120.0
        circles[0]["radius_m"] = 20.0

    _rewrite_header(p, shrink)
    with pytest.raises(GraphFileError, match="airspace hash mismatch"):
        CoreGraph.load(p)


def test_a_build_made_in_blocks_of_sources_is_the_one_block_build(airspace, graph):
    """Candidates are made and solved a block of source positions at a time (the build's memory does
    not grow with the city): the graph is the same, array for array, in one block or in many."""
    from cpgplan.graph.build import build_graph
    from scenarios import SMALL_RULES, SMALL_SIGMA

    blocks, rep = build_graph(airspace, SMALL_RULES, SMALL_SIGMA, workers=2, block_candidates=20_000, chunk_arcs=3_000)
    assert rep.n_candidates > 60_000  # so ≥ 3 blocks
    for name in ("src", "dst", "theta", "chord", "length", "coef"):
        assert np.array_equal(getattr(blocks, name), getattr(graph, name)), name


def test_the_build_progress_bar_has_its_total_from_the_start_and_ends_on_it(airspace, monkeypatch):
    """Issue 27: the bar's total grew block by block (3.75 M, then 5.34 M: the bar went back). The bar
    seen here, tqdm's own with its totals recorded, has the build's candidate count from its first
    draw to its last, and counts up to exactly that, across several blocks."""
    import tqdm

    from cpgplan.graph.build import build_graph, candidate_arcs, count_candidates
    from scenarios import SMALL_RULES, SMALL_SIGMA

    bars = []

    class Recorded(tqdm.tqdm):
        def __init__(self, *a, **kw):
            self.totals = []
            super().__init__(*a, **kw)
            self.totals.append(self.total)
            bars.append(self)

        def update(self, n=1):
            self.totals.append(self.total)
            return super().update(n)

        def refresh(self, *a, **kw):
            self.totals.append(self.total)
            return super().refresh(*a, **kw)

    monkeypatch.setattr(tqdm, "tqdm", Recorded)
    g, rep = build_graph(airspace, SMALL_RULES, SMALL_SIGMA, workers=1, progress=True, block_candidates=20_000,
                         chunk_arcs=3_000)
    assert rep.n_candidates > 60_000  # so ≥ 3 blocks
    (bar,) = bars
    assert set(bar.totals) == {rep.n_candidates} and len(bar.totals) > 20
    assert bar.n == rep.n_candidates
    # the count agrees with the candidates themselves on any pairs, here every other one of the graph's
    from cpgplan.graph.nodes import make_nodes
    from cpgplan.graph.sigma import position_pairs

    nodes = make_nodes(airspace, SMALL_RULES)
    pairs = position_pairs(nodes.positions, SMALL_SIGMA.max_chord_m)[::2]
    made = candidate_arcs(nodes, SMALL_SIGMA, SMALL_RULES.directions, pairs)[0]
    assert count_candidates(nodes, SMALL_SIGMA, SMALL_RULES.directions, pairs) == len(made) > 10_000


def test_the_file_keeps_the_components_and_they_are_the_graphs(tmp_path):
    """The weakly connected components are stored (a new process's first query need not label them):
    two nodes share a label exactly when scipy, on the arcs read back by this test, joins them. The
    graph is two rooms that a wall across the whole domain parts: two components."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from shapely.geometry import box

    from cpgplan.airspace.planar import Airspace, PolygonZone
    from cpgplan.geodesy import GeoOrigin
    from cpgplan.graph.build import build_graph
    from scenarios import SMALL_RULES, SMALL_SIGMA

    air = Airspace(GeoOrigin(47.4, 8.5, 400), box(0, 0, 1000, 400), (PolygonZone(box(470, -50, 530, 450), "wall"),),
                   (), 10.0)
    graph, _ = build_graph(air, SMALL_RULES, SMALL_SIGMA, workers=1)
    p = graph.save(tmp_path / "g.npz")
    assert "components" in _layout(p)[0]["arrays"]
    g2 = CoreGraph.load(p)
    g2.verify()
    stored = g2._components
    assert stored is not None and stored.dtype == np.int32
    n = g2.n_nodes
    w = coo_matrix((np.ones(g2.n_arcs), (np.asarray(g2.src), np.asarray(g2.dst))), shape=(n, n))
    k, ref = connected_components(w, directed=True, connection="weak")
    assert k == 2
    # the same partition: the labels map one to one (k distinct labels each, k distinct pairs)
    assert len(np.unique(stored)) == k
    assert len(np.unique(np.column_stack([stored, ref]), axis=0)) == k
