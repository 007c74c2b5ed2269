"""render.mesh: loading, cleaning, scaling and remeshing (small generated meshes)."""

import math

import numpy as np
import pytest

from conftest import REPO
from layerlux.profiles import LayerStack
from layerlux.render import choose_edge_length, icosphere, load_mesh, mesh_from_arrays, remesh


def _write(path, v, f):
    """Write a triangle mesh in the format its suffix names (plain-text writers,
    independent of pymeshlab; STL as a triangle soup, as STL files are)."""
    s = path.suffix
    if s == ".obj":
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    elif s == ".off":
        lines = ["OFF", f"{len(v)} {len(f)} 0"] + [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in v]
        lines += [f"3 {a} {b} {c}" for a, b, c in f]
    elif s == ".ply":
        lines = ["ply", "format ascii 1.0", f"element vertex {len(v)}", "property float x", "property float y",
                 "property float z", f"element face {len(f)}", "property list uchar int vertex_indices",
                 "end_header"]  # fmt: skip
        lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    elif s == ".stl":
        lines = ["solid t"]
        for tri in f:
            p = v[tri]
            n = np.cross(p[1] - p[0], p[2] - p[0])
            n /= np.linalg.norm(n)
            lines += [f"facet normal {n[0]:.6g} {n[1]:.6g} {n[2]:.6g}", "outer loop"]
            lines += [f"vertex {x:.9g} {y:.9g} {z:.9g}" for x, y, z in p] + ["endloop", "endfacet"]
        lines.append("endsolid t")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def sphere():
    return icosphere(2, 1.0)  # 162 vertices, unit radius


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl", ".off"])
def test_every_format_loads_to_the_same_clean_sphere(tmp_path, sphere, suffix):
    path = tmp_path / f"s{suffix}"
    _write(path, np.asarray(sphere.positions_mm), np.asarray(sphere.faces))
    m = load_mesh(path, unit_mm=10.0)
    # STL repeats each vertex per triangle: merging duplicates must give back the 162
    assert m.n_vertices == sphere.n_vertices and m.n_faces == sphere.n_faces
    assert m.closed
    # areas: a third of each triangle, so they sum to the triangulated area exactly
    assert m.surface_area_mm2 == pytest.approx(100.0 * sphere.surface_area_mm2, rel=1e-6)
    # outward unit normals (the sphere's centre is the origin)
    radial = m.positions_mm / np.linalg.norm(m.positions_mm, axis=1)[:, None]
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0)
    assert np.min(np.einsum("ij,ij->i", m.normals, radial)) > 0.99
    assert any("1 unit = 10 mm" in n for n in m.notes)


def test_icosphere_area_converges_to_the_sphere():
    # the inscribed polyhedron's area approaches 4 pi r^2 from below (second order in the edge)
    areas = [icosphere(s, 2.0).surface_area_mm2 for s in (2, 3, 4)]
    exact = 4 * math.pi * 4.0
    assert areas[0] < areas[1] < areas[2] < exact
    assert abs(areas[2] - exact) / exact < 2e-3


def test_scaling_by_unit_or_by_size(tmp_path, sphere):
    path = tmp_path / "s.obj"
    _write(path, np.asarray(sphere.positions_mm), np.asarray(sphere.faces))
    m = load_mesh(path, size_mm=50.0)
    assert m.extent_mm == pytest.approx(50.0, rel=1e-9)
    assert m.unit_mm == pytest.approx(25.0, rel=1e-6)
    m1 = load_mesh(path)
    assert m1.extent_mm == pytest.approx(2.0, rel=1e-6) and any("assumed to be mm" in n for n in m1.notes)
    with pytest.raises(ValueError, match="unit_mm or size_mm"):
        load_mesh(path, unit_mm=1.0, size_mm=2.0)
    with pytest.raises(ValueError, match="size_mm"):
        load_mesh(path, size_mm=-1.0)
    assert m.key() != m1.key()  # the scale is part of the identity of the mesh


def test_cleaning_drops_degenerate_faces_and_unused_vertices():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2], [0, 1, 5], [1, 1, 2]])  # (0,1,5) collinear
    m = mesh_from_arrays(v, f)
    assert m.n_faces == 4 and m.n_vertices == 4  # vertex 4 unused, 5 only in a degenerate face
    assert any("degenerate" in n for n in m.notes) and any("unreferenced" in n for n in m.notes)
    assert m.closed
    with pytest.raises(ValueError, match="index vertices"):
        mesh_from_arrays(v, [[0, 1, 9]])


def test_orientation_is_made_outward(tmp_path, sphere):
    path = tmp_path / "inside_out.obj"
    _write(path, np.asarray(sphere.positions_mm), np.asarray(sphere.faces)[:, ::-1])
    m = load_mesh(path)
    radial = m.positions_mm / np.linalg.norm(m.positions_mm, axis=1)[:, None]
    assert np.min(np.einsum("ij,ij->i", m.normals, radial)) > 0.99


@pytest.mark.parametrize(
    "name, content, word",
    [("m.xyz", "", "must end in"), ("missing.ply", None, "does not exist"), ("bad.ply", "not a mesh", "cannot read")],
)
def test_bad_files_raise_one_clear_error(tmp_path, name, content, word):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    with pytest.raises(ValueError, match=word):
        load_mesh(path)


def test_remesh_reaches_the_target_edge():
    m = icosphere(3, 10.0)  # mean edge about 2.2 mm
    r = remesh(m, 1.0)
    # isotropic remeshing: mean edge within 20% of the target, area kept to 1%
    assert r.mean_edge_mm == pytest.approx(1.0, rel=0.2)
    assert r.surface_area_mm2 == pytest.approx(m.surface_area_mm2, rel=0.01)
    # about area / (0.866 h^2) vertices (two equilateral triangles per vertex)
    assert r.n_vertices == pytest.approx(m.surface_area_mm2 / (math.sqrt(3) / 2 * r.mean_edge_mm**2), rel=0.1)
    assert any("remeshed" in n for n in r.notes)


def test_edge_length_rule():
    stack = LayerStack.from_json(REPO / "sample_data" / "two_layer.json")
    mfp = float(np.min(stack.layers[0].mfp))  # 1/sigma_t' of the coat, blue: 0.333 mm
    assert choose_edge_length(stack, object_size_mm=60, image_px=800) == pytest.approx(mfp)
    # no finer than a pixel
    assert choose_edge_length(stack, object_size_mm=600, image_px=800) == pytest.approx(0.75)
    # within the vertex budget: area / (0.866 h^2) = max_vertices (two equilateral triangles per vertex)
    h = choose_edge_length(stack, object_size_mm=60, image_px=800, surface_area_mm2=1e5, max_vertices=1000)
    assert 1e5 / (math.sqrt(3) / 2 * h * h) == pytest.approx(1000, rel=1e-9)


def test_the_sample_bunny_loads():
    m = load_mesh(REPO / "sample_data" / "bunny.ply", size_mm=156)
    assert m.n_vertices == 28088 and m.closed
    assert m.surface_area_mm2 == pytest.approx(57713, rel=1e-3)


def test_display_mesh_is_a_subset_decimation():
    from layerlux.render import default_display_faces, display_mesh

    m = icosphere(4, 10.0)  # 2562 vertices, 5120 triangles
    d = display_mesh(m, 1000)
    assert d.n_faces <= 1000 and d.source_vertices == m.n_vertices and d.mesh.closed
    # every display vertex is a mesh vertex, with that vertex's normal
    assert np.array_equal(d.mesh.positions_mm, m.positions_mm[d.vertex_index])
    assert np.array_equal(d.mesh.normals, m.normals[d.vertex_index])
    # the coarse surface still bounds about the same sphere: area within 3% of the fine one's
    # (a 1000-triangle sphere inscribed in a 10 mm one has ~0.8% less area)
    assert abs(d.mesh.surface_area_mm2 / m.surface_area_mm2 - 1) < 0.03
    whole = display_mesh(m, m.n_faces)
    assert whole.mesh is m and np.array_equal(whole.vertex_index, np.arange(m.n_vertices))
    assert default_display_faces((800, 600)) == 48_000
    for bad in (0, 3, 2.5, True, "10"):
        with pytest.raises(ValueError, match="max_faces"):
            display_mesh(m, bad)


def test_display_mesh_cache(tmp_path, monkeypatch):
    # a second call reads the decimation back (no pymeshlab run) and gives the same
    # display mesh; another budget or another mesh has its own file; a damaged or
    # foreign file is computed again and replaced, never trusted
    import layerlux.render.mesh as rm
    from layerlux.render import display_mesh

    m = icosphere(4, 10.0)
    first = display_mesh(m, 1000, cache=tmp_path)
    files = sorted(tmp_path.glob("display-*.npz"))
    assert len(files) == 1

    def no_decimation(*a, **k):
        raise AssertionError("decimated again instead of reading the cache")

    with monkeypatch.context() as mp:
        mp.setattr(rm, "_decimate", no_decimation)
        again = display_mesh(m, 1000, cache=tmp_path)
        # a transport cache's .npz path names its folder
        also = display_mesh(m, 1000, cache=tmp_path / "transport-x.npz")
    for d in (again, also):
        assert np.array_equal(d.vertex_index, first.vertex_index)
        assert np.array_equal(d.mesh.faces, first.mesh.faces)
        assert np.array_equal(d.mesh.areas_mm2, first.mesh.areas_mm2) and d.mesh.closed == first.mesh.closed
    display_mesh(m, 500, cache=tmp_path)
    display_mesh(icosphere(4, 12.0), 1000, cache=tmp_path)
    assert len(list(tmp_path.glob("display-*.npz"))) == 3
    # damaged: truncated; foreign: indices beyond this mesh
    files[0].write_bytes(files[0].read_bytes()[:100])
    assert np.array_equal(display_mesh(m, 1000, cache=tmp_path).vertex_index, first.vertex_index)
    np.savez(files[0], vertex_index=np.arange(5000, 5100, dtype=np.int32), faces=np.zeros((10, 3), np.int32))
    assert np.array_equal(display_mesh(m, 1000, cache=tmp_path).vertex_index, first.vertex_index)
    with np.load(files[0]) as z:  # replaced by the right one
        assert np.array_equal(z["vertex_index"], first.vertex_index)


def test_display_mesh_of_an_open_surface_keeps_its_outline():
    # a wavy 10 mm square sheet (open: a boundary all round): the decimation still draws a subset of
    # the vertices, and the corners stay (the bounding box is the sheet's)
    from layerlux.render import display_mesh

    n = 30
    x, y = np.meshgrid(np.linspace(0.0, 10.0, n), np.linspace(0.0, 10.0, n))
    v = np.stack([x.ravel(), y.ravel(), 0.5 * np.sin(x.ravel()) * np.cos(y.ravel())], axis=1)
    quads = [(i * n + j, i * n + j + 1, i * n + j + n, i * n + j + n + 1) for i in range(n - 1) for j in range(n - 1)]
    f = [t for a, b, c, d in quads for t in ((a, b, c), (b, d, c))]
    m = mesh_from_arrays(v, np.array(f), unit_mm=1.0)
    d = display_mesh(m, 300)
    assert d.n_faces <= 300 and not d.mesh.closed and not m.closed
    assert np.array_equal(d.mesh.positions_mm, m.positions_mm[d.vertex_index])
    assert np.allclose(d.mesh.bounds_mm[0][:2], 0.0) and np.allclose(d.mesh.bounds_mm[1][:2], 10.0)
