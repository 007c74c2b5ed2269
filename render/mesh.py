"""Triangle meshes for the renderer: loading, cleaning, scaling and remeshing.

The vertices are the irradiance samples of the precompute (seed paper, sec.
7.1) and the points where the radiance is evaluated, so a :class:`Mesh` carries,
per vertex, the position, the unit normal and the area the vertex stands for
(one third of the area of every triangle around it, so the areas sum to the
surface area exactly).

Units: positions and lengths in mm, areas in mm^2.  A file's own units are
unknown; :func:`load_mesh` scales by ``unit_mm`` (mm per file unit) or to a
``size_mm`` for the largest extent of the bounding box, and records in
:attr:`Mesh.notes` what it assumed and what it repaired.

Loading and repair go through pymeshlab (PLY, OBJ, STL, OFF); normals and areas
are computed here from the final triangles, so a mesh built from arrays
(:func:`mesh_from_arrays`, :func:`icosphere`) is treated exactly like a loaded
one.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

__all__ = [
    "Mesh",
    "MESH_SUFFIXES",
    "load_mesh",
    "mesh_from_arrays",
    "remesh",
    "icosphere",
    "choose_edge_length",
    "DisplayMesh",
    "display_mesh",
    "default_display_faces",
]

#: file types pymeshlab reads that this module accepts
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")

#: area per vertex of a mesh of equilateral triangles of unit edge: two
#: triangles of sqrt(3)/4 each (a closed triangle mesh has twice as many
#: triangles as vertices)
_AREA_PER_VERTEX = math.sqrt(3.0) / 2.0

#: triangles with less than this fraction of the mean triangle area are dropped
_DEGENERATE_AREA = 1e-12


@dataclass(frozen=True, eq=False)
class Mesh:
    """A cleaned, scaled triangle mesh with per-vertex normals and areas.

    Attributes
    ----------
    positions_mm : (n, 3) float64, mm
    faces : (m, 3) int32
        Vertex indices, counter-clockwise seen from outside.
    normals : (n, 3) float64
        Unit vertex normals (area-weighted average of the face normals).
    areas_mm2 : (n,) float64, mm^2
        The area each vertex stands for: a third of each adjacent triangle.
    unit_mm : float
        The scale that was applied: mm per unit of the source.
    source : str
        Where the mesh came from (a file name, or a description).
    notes : tuple of str
        What was assumed and repaired, for the user to read.
    closed : bool
        Every edge is shared by exactly two triangles (a watertight surface:
        its back faces are never seen, so the renderer culls them).

    Use :func:`load_mesh` or :func:`mesh_from_arrays`; the arrays are read-only.
    """

    positions_mm: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    areas_mm2: np.ndarray
    unit_mm: float = 1.0
    source: str = ""
    notes: tuple[str, ...] = field(default=())
    closed: bool = False

    @property
    def n_vertices(self) -> int:
        return int(self.positions_mm.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def bounds_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower corner, upper corner) of the bounding box, mm."""
        return self.positions_mm.min(axis=0), self.positions_mm.max(axis=0)

    @property
    def extent_mm(self) -> float:
        """Largest side of the bounding box, mm."""
        lo, hi = self.bounds_mm
        return float(np.max(hi - lo))

    @property
    def diameter_mm(self) -> float:
        """Diagonal of the bounding box, mm: no two vertices are farther apart."""
        lo, hi = self.bounds_mm
        return float(np.linalg.norm(hi - lo))

    @property
    def center_mm(self) -> np.ndarray:
        lo, hi = self.bounds_mm
        return 0.5 * (lo + hi)

    @property
    def surface_area_mm2(self) -> float:
        return float(np.sum(self.areas_mm2))

    @property
    def mean_edge_mm(self) -> float:
        """Mean length of the triangle edges, mm (each interior edge counted twice)."""
        p, f = self.positions_mm, self.faces
        e = np.concatenate([p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 1]], p[f[:, 0]] - p[f[:, 2]]])
        return float(np.mean(np.linalg.norm(e, axis=1)))

    def key(self) -> str:
        """A hex digest of the geometry (positions in mm, faces, normals).

        The scale is in the positions, so the same file at two scales has two
        keys; caches of anything derived from the mesh are keyed by it.
        """
        h = hashlib.blake2b(digest_size=16)
        for arr in (self.positions_mm, self.faces, self.normals):
            h.update(str(arr.shape).encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()


# -- building a mesh ----------------------------------------------------------------
def mesh_from_arrays(
    vertices,
    faces,
    *,
    unit_mm: float | None = None,
    size_mm: float | None = None,
    source: str = "arrays",
    notes: tuple[str, ...] = (),
) -> Mesh:
    """A :class:`Mesh` from vertex and face arrays: scaled, degenerate triangles
    and unreferenced vertices dropped, normals and areas computed.

    Parameters
    ----------
    vertices : (n, 3) float
        Positions in the source's units.
    faces : (m, 3) int
        Triangles, counter-clockwise seen from outside.
    unit_mm, size_mm : float, optional
        The scale (at most one): mm per source unit, or the largest extent of
        the bounding box in mm.  Neither: the source is taken to be in mm.
    source : str
    notes : tuple of str
        Notes carried over (e.g. from :func:`load_mesh`).
    """
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise ValueError(f"vertices must be an (n, 3) array with n >= 3, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("vertices must be finite (no NaN or inf)")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
        raise ValueError(f"faces must be an (m, 3) array of vertex indices with m >= 1, got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must hold integer vertex indices, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"faces must index vertices 0..{v.shape[0] - 1}, got {f.min()}..{f.max()}")
    scale, note = _scale(v, unit_mm, size_mm)
    return _build(v * scale, f, scale, source, tuple(notes) + (note,))


def _build(v: np.ndarray, f: np.ndarray, scale: float, source: str, notes: tuple[str, ...]) -> Mesh:
    """Drop degenerate triangles and unused vertices; compute normals and areas."""
    notes = list(notes)
    # degenerate triangles (repeated index or zero area) carry no surface
    f = f.astype(np.int64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.linalg.norm(cross, axis=1)
    same = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    bad = same | (area2 <= _DEGENERATE_AREA * max(float(np.mean(area2)), 1e-300))
    if np.all(bad):
        raise ValueError("the mesh has no triangle of non-zero area")
    if np.any(bad):
        notes.append(f"dropped {int(bad.sum())} degenerate triangle(s)")
        f, cross, area2 = f[~bad], cross[~bad], area2[~bad]
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.ravel()] = True
    if not np.all(used):
        notes.append(f"dropped {int((~used).sum())} unreferenced vertex(es)")
        remap = np.cumsum(used) - 1
        v, f = v[used], remap[f]

    n = v.shape[0]
    normals = np.zeros((n, 3))
    for k in range(3):  # |cross| = 2 * area: area-weighted face normals
        np.add.at(normals, f[:, k], cross)
    length = np.linalg.norm(normals, axis=1)
    flat = length <= 0
    if np.any(flat):  # opposite faces cancelling (a fin): fall back to any adjacent face
        notes.append(f"{int(flat.sum())} vertex normal(s) undefined (opposing faces); took an adjacent face's")
        unit_faces = cross / area2[:, None]
        for k in range(3):
            sel = flat[f[:, k]]
            normals[f[sel, k]] = unit_faces[sel]
        length = np.linalg.norm(normals, axis=1)
    normals /= length[:, None]
    areas = np.zeros(n)
    for k in range(3):
        np.add.at(areas, f[:, k], area2 / 6.0)  # a third of each triangle's area

    arrays = [v, f.astype(np.int32), normals, areas]
    for a in arrays:
        a.setflags(write=False)
    return Mesh(*arrays, unit_mm=float(scale), source=source, notes=tuple(notes), closed=_is_closed(f))


def _scale(v: np.ndarray, unit_mm, size_mm) -> tuple[float, str]:
    extent = float(np.max(v.max(axis=0) - v.min(axis=0)))
    if not extent > 0:
        raise ValueError("the mesh has zero extent (all vertices coincide)")
    if unit_mm is not None and size_mm is not None:
        raise ValueError("give unit_mm or size_mm, not both")
    if size_mm is not None:
        size = _positive(size_mm, "size_mm")
        scale = size / extent
        return scale, f"scaled to a largest extent of {size:g} mm (1 unit = {scale:.6g} mm)"
    if unit_mm is not None:
        scale = _positive(unit_mm, "unit_mm")
        return scale, f"1 unit = {scale:g} mm as given; largest extent {extent * scale:.4g} mm"
    return 1.0, f"units assumed to be mm (give unit_mm or size_mm to change); largest extent {extent:.4g} mm"


def _positive(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number > 0 mm, got {value!r}") from None
    if isinstance(value, bool) or not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a finite number > 0 mm, got {value!r}")
    return x


def load_mesh(
    path: str | os.PathLike,
    *,
    unit_mm: float | None = None,
    size_mm: float | None = None,
    edge_mm: float | None = None,
    close_holes: bool = True,
) -> Mesh:
    """Load a PLY, OBJ, STL or OFF file, repair it, scale it and optionally remesh.

    Repairs (pymeshlab): duplicate vertices merged, duplicate and zero-area
    faces removed, non-manifold edges and vertices repaired, faces oriented
    coherently, holes of up to 30 edges closed (``close_holes``), unreferenced
    vertices removed.  A closed mesh with negative signed volume is turned
    inside out so that the normals point outwards.  Each repair that changed
    something is listed in :attr:`Mesh.notes`.

    Parameters
    ----------
    path : path of a .ply, .obj, .stl or .off file
    unit_mm, size_mm : float, optional
        The scale, as in :func:`mesh_from_arrays` (default: the file is in mm).
    edge_mm : float, optional
        If given, remesh isotropically to this target edge length, mm (after
        scaling); see :func:`choose_edge_length` and :func:`remesh`.
    close_holes : bool
    """
    import pymeshlab as ml

    p = Path(path)
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"mesh file must end in {', '.join(MESH_SUFFIXES)}, got {str(path)!r}")
    if not p.is_file():
        raise ValueError(f"mesh file {str(path)!r} does not exist")
    ms = ml.MeshSet()
    try:
        ms.load_new_mesh(str(p))
    except (ml.PyMeshLabException, MemoryError, RuntimeError, ValueError) as exc:
        # a header that claims more vertices than memory holds surfaces as C++'s "vector::_M_default_append"
        why = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        if "vector" in why or isinstance(exc, MemoryError):
            why = f"it declares more data than can be read ({why})"
        raise ValueError(f"cannot read mesh {str(path)!r}: {why}") from None
    m = ms.current_mesh()
    if m.face_number() == 0:
        raise ValueError(f"mesh {str(path)!r} has no triangles (a point cloud cannot be rendered)")
    declared_v, declared_f = _declared_counts(p)
    if (declared_v is not None and m.vertex_number() < declared_v) or (declared_f is not None and m.face_number() < declared_f):
        # the reader drops vertices that are not finite numbers, and the faces that use them, without a word
        raise ValueError(f"mesh {str(path)!r} declares {declared_v} vertices and {declared_f} faces but only "
                         f"{m.vertex_number()} and {m.face_number()} could be read: some vertices are not finite "
                         "numbers (NaN or Inf) or some faces are not valid")  # fmt: skip
    notes: list[str] = []

    def step(label: str, fn, **kw) -> None:
        nv, nf = ms.current_mesh().vertex_number(), ms.current_mesh().face_number()
        try:
            fn(**kw)
        except ml.PyMeshLabException:  # a repair that does not apply is skipped
            return
        dv = nv - ms.current_mesh().vertex_number()
        df = nf - ms.current_mesh().face_number()
        if dv or df:
            notes.append(f"{label}: {_signed(dv, 'vertex', 'vertices')}, {_signed(df, 'face', 'faces')}")

    step("merged duplicate vertices", ms.meshing_remove_duplicate_vertices)
    step("removed duplicate faces", ms.meshing_remove_duplicate_faces)
    step("removed zero-area faces", ms.meshing_remove_null_faces)
    step("repaired non-manifold edges", ms.meshing_repair_non_manifold_edges)
    step("repaired non-manifold vertices", ms.meshing_repair_non_manifold_vertices)
    step("removed unreferenced vertices", ms.meshing_remove_unreferenced_vertices)
    try:
        ms.meshing_re_orient_faces_coherently()
    except ml.PyMeshLabException:
        notes.append("faces could not be oriented coherently (kept as stored)")
    if close_holes:
        step("closed holes", ms.meshing_close_holes, maxholesize=30)
    m = ms.current_mesh()
    v = m.vertex_matrix()
    f = m.face_matrix()
    if _is_closed(f) and _signed_volume(v, f) < 0:
        f = f[:, ::-1]
        notes.append("faces were inward; turned them outward")
    try:
        mesh = mesh_from_arrays(v, f, unit_mm=unit_mm, size_mm=size_mm, source=p.name, notes=tuple(notes))
    except ValueError as exc:
        raise ValueError(f"mesh {str(path)!r}: {exc}") from None
    if edge_mm is not None:
        mesh = remesh(mesh, edge_mm)
    return mesh


def _declared_counts(path: Path) -> tuple[int | None, int | None]:
    """The vertex and face counts a PLY or OFF file declares, the vertex lines of an OBJ (None where
    the format does not say: STL, an OBJ's triangles)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return None, None
    text = head.decode("latin-1")
    if path.suffix.lower() == ".ply":
        nv = nf = None
        for line in text.split("end_header")[0].splitlines():
            words = line.split()
            if len(words) == 3 and words[0] == "element" and words[2].isdigit():
                if words[1] == "vertex":
                    nv = int(words[2])
                elif words[1] == "face":
                    nf = int(words[2])
        return nv, nf
    if path.suffix.lower() == ".obj":
        return _obj_counts(path)
    if path.suffix.lower() == ".off":
        lines = [ln.split("#")[0].split() for ln in text.splitlines()]
        lines = [w for w in lines if w]
        if lines and lines[0][0].endswith("OFF"):
            counts = lines[0][1:] if len(lines[0]) > 1 else (lines[1] if len(lines) > 1 else [])
            if len(counts) >= 2 and counts[0].isdigit() and counts[1].isdigit():
                return int(counts[0]), int(counts[1])
    return None, None


def _obj_counts(path: Path) -> tuple[int | None, int | None]:
    """An OBJ's vertex lines and the triangles its faces make; ValueError for a face index
    that names no vertex (the reader would take some other vertex instead)."""
    nv, nf, worst = 0, 0, 0
    try:
        with open(path, "rb") as fh:
            for line in fh:
                if line.startswith((b"v ", b"v\t")):
                    nv += 1
                elif line.startswith((b"f ", b"f\t")):
                    refs = line.split()[1:]
                    nf += max(len(refs) - 2, 0)
                    for ref in refs:
                        try:
                            worst = max(worst, abs(int(ref.split(b"/")[0])))
                        except ValueError:
                            raise ValueError(f"mesh {str(path)!r}: a face names vertex {ref.decode('latin-1')!r}, "
                                             "not a vertex number") from None  # fmt: skip
    except OSError:
        return None, None
    if worst > nv or worst == 0 and nf:
        raise ValueError(f"mesh {str(path)!r}: a face names vertex {worst}, but the file has {nv} vertices")
    return nv, nf


def _signed(d: int, one: str, many: str) -> str:
    if d >= 0:
        return f"-{d} {one if d == 1 else many}"
    return f"+{-d} {one if d == -1 else many}"


def _is_closed(f: np.ndarray) -> bool:
    """Every edge shared by exactly two faces."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)


def remesh(mesh: Mesh, edge_mm: float, *, iterations: int = 5) -> Mesh:
    """Isotropic explicit remeshing (pymeshlab) to a target edge length in mm.

    About ``surface_area / (0.866 edge^2)`` vertices result (equilateral
    triangles).  Returns a new :class:`Mesh` whose notes say what was done.
    """
    import pymeshlab as ml

    h = _positive(edge_mm, "edge_mm")
    expected = mesh.surface_area_mm2 / (_AREA_PER_VERTEX * h * h)
    if expected > 5e6:
        raise ValueError(
            f"edge_mm = {h:g} mm would make about {expected:.3g} vertices on {mesh.surface_area_mm2:.4g} mm^2; "
            "choose a longer edge"
        )
    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=np.asarray(mesh.positions_mm), face_matrix=np.asarray(mesh.faces)))
    ms.meshing_isotropic_explicit_remeshing(
        targetlen=ml.PureValue(h), iterations=int(iterations), maxsurfdist=ml.PureValue(0.5 * h)
    )
    m = ms.current_mesh()
    note = f"remeshed isotropically to {h:.4g} mm edges: {mesh.n_vertices} -> {m.vertex_number()} vertices"
    return _build(m.vertex_matrix(), m.face_matrix(), mesh.unit_mm, mesh.source, mesh.notes + (note,))


def icosphere(subdivisions: int = 2, radius_mm: float = 1.0) -> Mesh:
    """A unit icosahedron subdivided ``subdivisions`` times and projected onto
    the sphere of ``radius_mm``: 10 * 4^s + 2 vertices, outward normals."""
    if isinstance(subdivisions, bool) or not isinstance(subdivisions, (int, np.integer)) or not 0 <= subdivisions <= 8:
        raise ValueError(f"subdivisions must be an integer in [0, 8], got {subdivisions!r}")
    t = (1.0 + math.sqrt(5.0)) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
         (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]  # fmt: skip
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]  # fmt: skip
    verts = np.array(v, dtype=float)
    faces = np.array(f, dtype=np.int64)
    for _ in range(int(subdivisions)):
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = verts.shape[0] + inv.reshape(3, -1).T  # midpoints of (01, 12, 20)
        verts = np.concatenate([verts, 0.5 * (verts[uniq[:, 0]] + verts[uniq[:, 1]])])
        a, b, c = faces.T
        ab, bc, ca = mid.T
        faces = np.concatenate([np.stack(x, axis=1) for x in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    verts /= np.linalg.norm(verts, axis=1)[:, None]
    r = _positive(radius_mm, "radius_mm")
    return _build(verts * r, faces, 1.0, f"icosphere({subdivisions}, {r:g} mm)", ())


def choose_edge_length(
    stacks,
    *,
    object_size_mm: float,
    image_px: int = 800,
    surface_area_mm2: float | None = None,
    max_vertices: int = 200_000,
    per_mfp: float = 1.0,
) -> float:
    """Target edge length (mm) for remeshing: as fine as the material needs, no
    finer than the picture can show, and within a vertex budget.

    Rule: the material's scale is the smallest transport mean free path
    1/sigma_t' of the top layer over the channels (the width of the peak of
    R(r) near the incidence point, where most of the light emerges);
    ``per_mfp`` edges of that length per mean free path.  The picture cannot
    show detail finer than one pixel, ``object_size_mm / image_px``, so the
    edge is never shorter than that.  Finally, with ``surface_area_mm2``
    given, the edge is lengthened as needed to keep to about ``max_vertices``
    vertices (memory and precompute time grow with their number).

    Parameters
    ----------
    stacks : LayerStack or iterable of them
        Every material the transports will be used with.
    object_size_mm : float
        The object's largest extent, mm.
    image_px : int
        The larger side of the rendered image, pixels.
    surface_area_mm2 : float, optional
    max_vertices : int
    per_mfp : float
        Edge lengths per top-layer mean free path (default 1).
    """
    from layerlux.profiles import Layer, LayerStack

    if isinstance(stacks, (LayerStack, Layer)):
        stacks = [stacks]
    stacks = list(stacks)
    if not stacks:
        raise ValueError("stacks must hold at least one LayerStack")
    size = _positive(object_size_mm, "object_size_mm")
    if isinstance(image_px, bool) or not isinstance(image_px, (int, np.integer)) or image_px < 1:
        raise ValueError(f"image_px must be an integer >= 1, got {image_px!r}")
    top = [s.layers[0] if isinstance(s, LayerStack) else s for s in stacks]
    mfp = min(float(np.min(layer.mfp)) for layer in top)
    h = max(_positive(per_mfp, "per_mfp") * mfp, size / int(image_px))
    if surface_area_mm2 is not None:
        area = _positive(surface_area_mm2, "surface_area_mm2")
        h = max(h, math.sqrt(area / (_AREA_PER_VERTEX * int(max_vertices))))
    return h


# -- a coarser triangulation for drawing ---------------------------------------------
@dataclass(frozen=True, eq=False)
class DisplayMesh:
    """A coarser triangulation of a mesh over a subset of its own vertices.

    The transports and the radiance are exact at every vertex of the source
    mesh; a display mesh draws only some of those vertices, so the renderer
    evaluates the dot product at ``vertex_index`` only and the rasteriser has
    fewer, larger triangles to fill.  Between its vertices the radiance is
    interpolated linearly over a longer distance (the approximation; its image
    error is measured in ``benchmarks/bench_frame.py``).

    Attributes
    ----------
    mesh : Mesh
        The display triangulation.  Positions and normals are the source's at
        ``vertex_index`` (the smooth normals of the fine surface); areas are
        those of the display triangles (not used for light transport).
    vertex_index : (n_display,) int64
        For each display vertex, its index in the source mesh.
    source_vertices : int
        Vertex count of the source mesh.
    cache_note : str
        How the display-mesh cache served it: "" (no cache or a file read),
        or why a cached file was rejected and computed again.
    """

    mesh: Mesh
    vertex_index: np.ndarray
    source_vertices: int
    cache_note: str = ""

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    @property
    def n_faces(self) -> int:
        return self.mesh.n_faces


def default_display_faces(size) -> int:
    """A triangle budget for drawing at ``size`` = (width, height) pixels: one
    triangle per 10 pixels of the frame (48,000 at 800x600).  A closed mesh
    shows about half of its triangles and covers part of the frame, so the
    visible triangles are then ~5-10 pixels each: large enough for llvmpipe's
    per-triangle set-up not to dominate, small enough that the silhouette and
    the interpolated radiance stay smooth at that resolution."""
    w, h = (int(x) for x in size)
    return max(1000, (w * h) // 10)


#: version of the decimation's settings, part of the display-mesh cache key
_DISPLAY_VERSION = "quadric-endpoint-1"


def display_mesh(mesh: Mesh, max_faces: int, *, cache: str | os.PathLike | None = None) -> DisplayMesh:
    """A :class:`DisplayMesh` of at most ``max_faces`` triangles.

    Quadric edge-collapse decimation (pymeshlab, Garland & Heckbert 1997) with
    the collapsed vertex kept at one of the edge's two end points
    (``optimalplacement=False``), so every display vertex *is* a source
    vertex and its radiance is the source's exactly; topology and face
    orientation are preserved.  A mesh already within the budget is returned
    whole (``vertex_index`` = all vertices).

    ``cache``: a directory (or a file in it, such as a transport cache's
    ``.npz``: then its directory) where the result is kept, keyed by the mesh's
    :meth:`Mesh.key`, the budget and the decimation's settings (a file of the
    kept vertices and the triangles, ~1 MB for 48,000 triangles): the
    decimation takes seconds on a 100k-vertex mesh (5.8 s for 212k -> 48k
    triangles here), reading it back milliseconds.  A file that cannot be
    read or does not fit the mesh is computed again and replaced.
    """
    if isinstance(max_faces, bool) or not isinstance(max_faces, (int, np.integer)) or max_faces < 4:
        raise ValueError(f"max_faces must be an integer >= 4, got {max_faces!r}")
    n = mesh.n_vertices
    if mesh.n_faces <= max_faces:
        return DisplayMesh(mesh, np.arange(n, dtype=np.int64), n)
    path = None
    if cache is not None:
        h = hashlib.blake2b(f"{mesh.key()} {int(max_faces)} {_DISPLAY_VERSION}".encode(), digest_size=16)
        folder = Path(cache).parent if Path(cache).suffix == ".npz" else Path(cache)
        path = folder / f"display-{h.hexdigest()[:24]}.npz"
        got, note = _read_display(path, mesh, int(max_faces))
        if got is not None:
            return got
    else:
        note = ""
    index, faces = _decimate(mesh, int(max_faces))
    if path is not None:
        try:
            _write_display(path, index, faces, mesh, int(max_faces))
        except OSError as exc:  # the result stands; only the next run pays the decimation again
            import warnings

            warnings.warn(f"display mesh not cached in {str(path.parent)!r}: {exc}", RuntimeWarning, stacklevel=2)
    return replace(_display_from(mesh, index, faces), cache_note=note)


def _decimate(mesh: Mesh, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """(source index of each kept vertex, triangles over the kept vertices)."""
    import pymeshlab as ml
    from scipy.spatial import cKDTree

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=np.asarray(mesh.positions_mm, dtype=np.float64), face_matrix=mesh.faces))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(max_faces),
        optimalplacement=False,
        preservetopology=True,
        preservenormal=True,
        planarquadric=True,
        qualitythr=0.5,
        autoclean=True,
    )
    m = ms.current_mesh()
    v, f = m.vertex_matrix(), m.face_matrix()
    dist, index = cKDTree(mesh.positions_mm).query(v)
    if np.any(dist > 1e-9 * max(mesh.diameter_mm, 1.0)) or np.unique(index).size != index.size:
        raise RuntimeError("the decimation moved vertices off the source mesh; cannot map its radiance")
    return index.astype(np.int64), f.astype(np.int64)


def _display_from(mesh: Mesh, index: np.ndarray, f: np.ndarray) -> DisplayMesh:
    n = mesh.n_vertices
    v = np.asarray(mesh.positions_mm)[index]
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    areas = np.zeros(v.shape[0])
    for k in range(3):
        np.add.at(areas, f[:, k], np.linalg.norm(cross, axis=1) / 6.0)
    arrays = [v, f.astype(np.int32), np.asarray(mesh.normals)[index], areas]
    for a in arrays:
        a.setflags(write=False)
    note = f"display mesh: {f.shape[0]} of {mesh.n_faces} triangles, {index.size} of {n} vertices (quadric decimation)"
    disp = Mesh(*arrays, unit_mm=mesh.unit_mm, source=mesh.source, notes=mesh.notes + (note,), closed=_is_closed(f))
    index = np.array(index, dtype=np.int64)
    index.setflags(write=False)
    return DisplayMesh(disp, index, n)


def _display_checksum(index: np.ndarray, faces: np.ndarray, mesh: Mesh, max_faces: int) -> str:
    """A hash over every array of a display-mesh file and what it was made for."""
    h = hashlib.blake2b(digest_size=16)
    for a in (index, faces):
        a = np.ascontiguousarray(a, dtype=np.int32)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(f"{mesh.key()} {max_faces} {_DISPLAY_VERSION}".encode())
    return h.hexdigest()


def _read_display(path: Path, mesh: Mesh, max_faces: int) -> tuple[DisplayMesh | None, str]:
    """The cached display mesh at ``path`` and "", or None and why it was not used ("" when there is no file)."""
    import zipfile

    if not path.exists():
        return None, ""
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # the file closed on a bad zip too
            index, faces = np.asarray(z["vertex_index"], np.int64), np.asarray(z["faces"], np.int64)
            stored = str(z["checksum"]) if "checksum" in z.files else None
    except (OSError, ValueError, KeyError, EOFError, TypeError, AttributeError, zipfile.BadZipFile) as exc:
        why = type(exc).__name__ if isinstance(exc, (KeyError, zipfile.BadZipFile, EOFError)) else "unreadable"
        return None, f"display-mesh cache {str(path)!r} could not be read ({why}); computed again"
    if stored is None:
        return None, f"display-mesh cache {str(path)!r} has no checksum (an older version); computed again"
    if stored != _display_checksum(index, faces, mesh, max_faces):
        return None, f"display-mesh cache {str(path)!r} fails its checksum (changed or damaged); computed again"
    k = index.size
    fits = (
        index.ndim == 1 and 3 <= k <= mesh.n_vertices and faces.ndim == 2 and faces.shape[1] == 3
        and 0 < faces.shape[0] <= max_faces and index.min() >= 0 and index.max() < mesh.n_vertices
        and faces.min() >= 0 and faces.max() < k and np.unique(index).size == k
    )  # fmt: skip
    if not fits:
        return None, f"display-mesh cache {str(path)!r} does not fit this mesh; computed again"
    return _display_from(mesh, index, faces), ""


def _write_display(path: Path, index: np.ndarray, faces: np.ndarray, mesh: Mesh, max_faces: int) -> None:
    """Write atomically (a temporary file renamed), so a reader never sees half a file."""
    from layerlux.profiles.layer import atomic_path

    with atomic_path(path) as tmp:
        np.savez(tmp, vertex_index=index.astype(np.int32), faces=faces.astype(np.int32),
                 checksum=np.array(_display_checksum(index, faces, mesh, max_faces)))  # fmt: skip
