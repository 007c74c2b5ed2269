"""Precomputed subsurface light transport per vertex and per annulus.

Seed paper (Lee et al.), sec. 6-7, eq. 8: with the diffusion profile written in
a basis, R(r) ~ sum_k c_k B_k(r), the outgoing radiance at a vertex is

    L_o(x_o) = F_t(eta, w_o) / pi  sum_k c_k T_k(x_o),
    T_k(x_o) = int_A B_k(|x_o - x_i|) E(x_i) dA(x_i).

Every profile basis of :mod:`layerlux.profiles.wavelet` is piecewise constant
on a partition ``edges_mm`` of [0, r_max] (the Haar functions of the paper's
Table 2 are sums of such boxes), so the precompute needs only the per-annulus
sums of irradiance times area

    T_cell[o, j] = sum over vertices i with e_j <= |x_o - x_i| < e_{j+1} of E_i A_i

and then L_o = F_t / pi  sum_j v_j T_cell[o, j] with v = basis.cell_values(c).

Quadrature
----------
The integral over the surface is discretised by the vertices: vertex i stands
for a disc of its area A_i (radius rho_i = sqrt(A_i / pi)) centred on it, in
the plane, and T_cell[o, j] gets E_i times the part of that disc inside
annulus j about x_o (the two-circle lens areas, :func:`lens_area`).  For a
disc well inside one annulus that is E_i A_i, the plain point rule; what the
discs add is a correct share where a disc straddles an edge, and above all
near x_o, where the profile varies fastest and the point rule would see its
steep within-cell variation as noise from vertex to vertex (measured: with
64 box functions the per-vertex error against the exact profile drops from
1.4% RMSE with points to 0.15% with discs, benchmarks/reports/render_basis_error.md).
The vertex's own disc (d = 0) gives pi (min(e_{j+1}, rho)^2 -
min(e_j, rho)^2).  The brute-force exact-profile exitance
(:func:`exitance_exact`) integrates the exact R(r) over the same discs, so
the two differ only by the basis.

Implementations
---------------
:func:`transport_cells` is a moderngl compute shader (a real GPU's or Mesa's
llvmpipe through the same EGL context).  Only pairs closer than r_max
contribute (the basis has compact support); a uniform :class:`SpatialGrid` of
cells of side r_max / 2 finds them exactly, so nothing is approximated.
:func:`transport_cells_reference` is the brute-force all-pairs numpy reference
the tests compare against (float64); the disc rule makes T_cell continuous in
the positions, so the shader's float32 agrees with it to ~1e-5.  llvmpipe
ends any shader loop silently after about 2^16 iterations in one invocation,
so the pair loop runs in windows of candidates over several passes, and each
pass checks that every candidate was visited.

Cache
-----
:func:`load_or_precompute` keeps a :class:`Transport` on disk as ``.npz`` (no
pickles), keyed by a hash of the mesh (its positions in mm, so its scale too),
the lighting, the Fresnel index, the shadow settings, the partition (the basis
and r_max) and this module's format.  A file whose key differs is stale and is
recomputed; a file that cannot be read or fails its checksum is rejected with
:class:`CorruptCacheError`.

Units: lengths in mm, irradiance E in W mm^-2, areas in mm^2, so T_cell is in
W; with v in mm^-2 the exitance sum_j v_j T_cell[j] is in W mm^-2 and the
radiance L_o in W sr^-1 mm^-2.  Colour is the last axis (3, R G B).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _gl
from .lighting import Lighting, VertexIrradiance, compute_irradiance
from .mesh import Mesh

__all__ = [
    "Transport",
    "SpatialGrid",
    "TRANSPORT_FORMAT",
    "CacheError",
    "CorruptCacheError",
    "StaleCacheError",
    "transport_cells",
    "transport_cells_reference",
    "self_disc_weights",
    "disc_radii",
    "lens_area",
    "exitance_exact",
    "transport_key",
    "precompute",
    "load_or_precompute",
    "save_transport",
    "load_transport",
    "default_cache_dir",
]

TRANSPORT_FORMAT = "layerlux.transport/1"
#: number of grid cells per r_max along each axis (pairs are searched in the
#: 5x5x5 block of cells around a vertex's own)
_GRID_SUB = 2
#: at most this many grid cells (the grid is coarsened for a tiny r_max)
_GRID_MAX_CELLS = 1 << 22
#: candidate pairs per compute dispatch (progress granularity, GPU watchdogs)
_PAIRS_PER_DISPATCH = 1.5e8
_LOCAL_SIZE = 64
_MAX_CELLS = 1024
#: candidate sources per output and pass.  llvmpipe (Mesa 22) ends a shader's
#: loops silently once they have run about 2^16 iterations in all, in one
#: invocation (measured: a 100000-iteration loop stops at 21845), so the pair
#: loop is cut into windows well below that, each pass adding to the last
_WINDOW = 2048


class CacheError(ValueError):
    """A transport cache file that cannot be used."""


class CorruptCacheError(CacheError):
    """The cache file is unreadable, truncated, or fails its checksum."""


class StaleCacheError(CacheError):
    """The cache file is intact but was computed for other inputs."""


@dataclass(frozen=True, eq=False)
class Transport:
    """Per-vertex, per-annulus irradiance sums and what they were made from.

    Attributes
    ----------
    cells : (n_vertices, n_cells, 3) float32, W
        T_cell[o, j, channel] (module docstring).
    edges_mm : (n_cells + 1,) float64, mm
        The partition the sums were taken on.
    irradiance : (n_vertices, 3) float64, W mm^-2
        E at each vertex (entry Fresnel and shadows included).
    visibility : (n_vertices, n_lights) float32
        Shadow visibility of each light (the renderer's specular term).
    eta : float
        Refractive index of the top layer the entry Fresnel term used.
    first_pair_cell : int
        The first cell with any contribution from another vertex: below it
        T_cell[o, j] is the vertex's own disc alone, E_o pi (min(e_j+1, rho_o)^2
        - min(e_j, rho_o)^2), which the renderer evaluates in closed form
        instead of storing.  0 if unknown.
    key : str
        The hash of the inputs (:func:`transport_key`); "" if unknown.
    """

    cells: np.ndarray
    edges_mm: np.ndarray
    irradiance: np.ndarray
    visibility: np.ndarray
    eta: float
    first_pair_cell: int = 0
    key: str = ""

    @property
    def n_vertices(self) -> int:
        return int(self.cells.shape[0])

    @property
    def n_cells(self) -> int:
        return int(self.cells.shape[1])

    @property
    def r_max_mm(self) -> float:
        return float(self.edges_mm[-1])

    @property
    def nbytes(self) -> int:
        return int(self.cells.nbytes + self.irradiance.nbytes + self.visibility.nbytes)

    def exitance(self, values) -> np.ndarray:
        """Radiant exitance sum_j v_j T_cell[:, j], (n_vertices, 3), W mm^-2, for
        cell values ``values`` (3, n_cells) in mm^-2 (numpy; the renderer does
        the same in its vertex shader)."""
        v = np.asarray(values, dtype=float)
        if v.shape != (3, self.n_cells):
            raise ValueError(f"values must have shape (3, {self.n_cells}) (channels by cells), got {v.shape}")
        return np.einsum("ojc,cj->oc", self.cells, v, optimize=True)


# -- the spatial grid -----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SpatialGrid:
    """Points bucketed in a uniform grid, sorted by cell (x fastest).

    Attributes
    ----------
    origin_mm : (3,) float
    cell_mm : float
        Side of a cell.
    dims : (3,) int
        Cells along x, y, z.
    order : (n,) int64
        Sorted position -> original index.
    start : (n_cells + 1,) int32
        Points of cell c are order[start[c]:start[c + 1]].
    coords : (n, 3) int32
        Grid coordinates of each sorted point.
    """

    origin_mm: np.ndarray
    cell_mm: float
    dims: np.ndarray
    order: np.ndarray
    start: np.ndarray
    coords: np.ndarray

    @classmethod
    def build(cls, points_mm, cell_mm: float) -> "SpatialGrid":
        p = np.asarray(points_mm, dtype=float)
        lo, hi = p.min(axis=0), p.max(axis=0)
        cell = float(cell_mm)
        # coarsen if the box would need too many cells (r_max tiny against the object)
        while np.prod(np.floor((hi - lo) / cell).astype(np.int64) + 1) > _GRID_MAX_CELLS:
            cell *= 2.0
        g = np.floor((p - lo) / cell).astype(np.int64)
        dims = g.max(axis=0) + 1
        key = (g[:, 2] * dims[1] + g[:, 1]) * dims[0] + g[:, 0]
        order = np.argsort(key, kind="stable")
        start = np.searchsorted(key[order], np.arange(int(np.prod(dims)) + 1)).astype(np.int32)
        return cls(lo, cell, dims.astype(np.int64), order, start, g[order].astype(np.int32))

    def reach(self, radius_mm: float) -> int:
        """Cells to search on each side to find every point within radius_mm."""
        return int(math.ceil(radius_mm / self.cell_mm - 1e-12))

    def candidates(self, radius_mm: float) -> np.ndarray:
        """Points examined for each sorted point (the size of its search block), (n,)."""
        k = self.reach(radius_mm)
        counts = np.diff(self.start).reshape(self.dims[::-1])  # (z, y, x)
        # box sums by cumulative sums along each axis
        c = np.pad(counts, [(1, 0)] * 3).cumsum(0).cumsum(1).cumsum(2)
        z, y, x = self.coords[:, 2], self.coords[:, 1], self.coords[:, 0]
        Z, Y, X = (np.asarray(self.dims[::-1]) - 1).tolist()

        def bound(a, hi_):
            return np.clip(a - k, 0, hi_), np.clip(a + k, 0, hi_) + 1

        z0, z1 = bound(z, Z)
        y0, y1 = bound(y, Y)
        x0, x1 = bound(x, X)
        return (
            c[z1, y1, x1] - c[z0, y1, x1] - c[z1, y0, x1] - c[z1, y1, x0]
            + c[z0, y0, x1] + c[z0, y1, x0] + c[z1, y0, x0] - c[z0, y0, x0]
        )  # fmt: skip


# -- GPU kernel ------------------------------------------------------------------------------
_KERNEL = """
#version 430
#define N_CELLS {n_cells}
#define P2 {p2}
#define REACH {reach}
#define PI 3.14159265358979
layout(local_size_x = {local_size}) in;
layout(std430, binding = 0) readonly buffer Pos {{ vec4 pos[]; }};       // sorted; xyz mm
layout(std430, binding = 1) readonly buffer Src {{ vec4 src[]; }};       // sorted; E rgb (W/mm^2), disc radius rho (mm)
layout(std430, binding = 2) readonly buffer Start {{ int cell_start[]; }};
layout(std430, binding = 3) readonly buffer Coord {{ ivec4 coord[]; }};  // sorted; grid cell
layout(std430, binding = 4) readonly buffer Edges {{ float e2[]; }};     // squared edges, padded with +big
layout(std430, binding = 5) readonly buffer EdgesLin {{ float e1[]; }};  // edges
layout(std430, binding = 6) buffer Out {{ float t_out[]; }};
layout(std430, binding = 7) writeonly buffer Done {{ int done[]; }};  // candidates visited (a check)
uniform ivec3 dims;
uniform int offset;
uniform int count;
uniform float reach_mm;   // r_max + the largest disc radius
uniform int window_lo;    // this pass takes candidates window_lo .. window_lo + window_len - 1
uniform int window_len;   //   of each output's list (its 5x5 rows of grid cells, in order)

int cell_of(float x2) {{   // largest j with e2[j] <= x2 (annulus [e_j, e_j+1)); unrolled (no loop)
    int j = 0;
{search}
    return j;
}}

// x - sin x without cancellation for small x (a circular segment's area is r^2 (x - sin x) / 2)
float x_minus_sin(float x) {{
    if (x < 0.05) {{ float x2 = x * x; return x * x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 / 5040.0)); }}
    return x - sin(x);
}}

// area of the disc of radius rho at distance d inside the circle of radius e: the two
// circular segments on either side of the common chord, half-angles from atan2 of Heron's product
float lens(float e, float rho, float d) {{
    if (e <= d - rho) return 0.0;
    if (e >= d + rho) return PI * rho * rho;
    if (e <= rho - d) return PI * e * e;
    float k = sqrt(max((e + rho - d) * (d + e - rho) * (d - e + rho) * (d + e + rho), 0.0));
    float a1 = atan(k, d * d + e * e - rho * rho);
    float a2 = atan(k, d * d + rho * rho - e * e);
    return 0.5 * (e * e * x_minus_sin(2.0 * a1) + rho * rho * x_minus_sin(2.0 * a2));
}}

void main() {{
    int k = int(gl_GlobalInvocationID.x);
    if (k >= count) return;
    int o = offset + k;
    vec3 xo = pos[o].xyz;
    ivec3 c = coord[o].xyz;
    vec3 acc[N_CELLS];
    for (int j = 0; j < N_CELLS; ++j) acc[j] = vec3(0.0);
    float r_max = e1[N_CELLS];
    float reach2 = reach_mm * reach_mm;
    int seen = 0;   // candidates in the rows before this one
    int visited = 0;
    for (int z = max(c.z - REACH, 0); z <= min(c.z + REACH, dims.z - 1); ++z)
    for (int y = max(c.y - REACH, 0); y <= min(c.y + REACH, dims.y - 1); ++y) {{
        int row = (z * dims.y + y) * dims.x;
        int r0 = cell_start[row + max(c.x - REACH, 0)];
        int r1 = cell_start[row + min(c.x + REACH, dims.x - 1) + 1];
        int i0 = max(r0, r0 + window_lo - seen);
        int i1 = min(r1, r0 + window_lo + window_len - seen);
        seen += r1 - r0;
        for (int i = i0; i < i1; ++i) {{
            ++visited;
            vec3 dv = pos[i].xyz - xo;
            float d2 = dot(dv, dv);
            if (d2 >= reach2 || i == o) continue;
            vec4 s = src[i];
            // most discs lie inside one annulus: e_j + rho <= d < e_j+1 - rho, tested without a sqrt
            int j = min(cell_of(d2), N_CELLS - 1);
            float inner = e1[j] + s.w;
            float outer = e1[j + 1] - s.w;
            if (outer > 0.0 && inner * inner <= d2 && d2 < outer * outer) {{
                acc[j] += s.rgb * (PI * s.w * s.w);
                continue;
            }}
            float d = sqrt(d2);
            float lo = max(d - s.w, 0.0);
            if (lo >= r_max) continue;
            float hi = d + s.w;
            int jlo = cell_of(lo * lo);
            int jhi = min(cell_of(hi * hi), N_CELLS - 1);
            {{
                float prev = lens(e1[jlo], s.w, d);
                for (int j = jlo; j <= jhi; ++j) {{
                    float next = lens(e1[j + 1], s.w, d);
                    acc[j] += s.rgb * (next - prev);
                    prev = next;
                }}
            }}
        }}
    }}
    done[k] = visited;
    int base = k * N_CELLS * 3;
    if (window_lo == 0) {{
        for (int j = 0; j < N_CELLS; ++j) {{
            t_out[base + 3 * j] = acc[j].x;
            t_out[base + 3 * j + 1] = acc[j].y;
            t_out[base + 3 * j + 2] = acc[j].z;
        }}
    }} else {{
        for (int j = 0; j < N_CELLS; ++j) {{
            t_out[base + 3 * j] += acc[j].x;
            t_out[base + 3 * j + 1] += acc[j].y;
            t_out[base + 3 * j + 2] += acc[j].z;
        }}
    }}
}}
"""


def _check_edges(edges_mm) -> np.ndarray:
    e = np.asarray(edges_mm, dtype=float)
    if e.ndim != 1 or e.size < 2 or e[0] != 0.0 or not np.all(np.diff(e) > 0) or not np.all(np.isfinite(e)):
        raise ValueError("edges_mm must be increasing radii in mm from 0 to r_max (a basis's edges_mm)")
    if e.size - 1 > _MAX_CELLS:
        raise ValueError(f"at most {_MAX_CELLS} cells are supported, got {e.size - 1}")
    return e


def _check_irradiance(mesh: Mesh, irradiance) -> np.ndarray:
    E = np.asarray(irradiance, dtype=float)
    if E.shape != (mesh.n_vertices, 3) or not np.all(np.isfinite(E)) or np.any(E < 0):
        raise ValueError(f"irradiance must be a finite (n_vertices, 3) = ({mesh.n_vertices}, 3) array >= 0 W/mm^2")
    return E


def disc_radii(mesh: Mesh) -> np.ndarray:
    """rho_i = sqrt(A_i / pi), mm: the radius of the disc each vertex stands for."""
    return np.sqrt(np.asarray(mesh.areas_mm2) / np.pi)


def lens_area(e, rho, d) -> np.ndarray:
    """Area (mm^2) of the disc of radius ``rho`` centred at distance ``d`` from
    the origin that lies inside the circle of radius ``e`` about the origin
    (broadcast).  The two circular segments either side of the common chord,
    r^2 (x - sin x) / 2 with x twice the chord's half-angle, the half-angles
    from atan2 of Heron's product: accurate to rounding also for a small disc
    far away (where the textbook acos form cancels)."""
    e, rho, d = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (e, rho, d)))
    k2 = (e + rho - d) * (d + e - rho) * (d - e + rho) * (d + e + rho)
    k = np.sqrt(np.maximum(k2, 0.0))
    a1 = np.arctan2(k, d * d + e * e - rho * rho)  # half-angles of the chord seen from either centre
    a2 = np.arctan2(k, d * d + rho * rho - e * e)
    area = 0.5 * (e * e * _x_minus_sin(2.0 * a1) + rho * rho * _x_minus_sin(2.0 * a2))
    area = np.where(e >= d + rho, np.pi * rho * rho, area)
    area = np.where(e <= rho - d, np.pi * e * e, area)
    return np.where(e <= d - rho, 0.0, area)


def _x_minus_sin(x: np.ndarray) -> np.ndarray:
    """x - sin x, by its series below 0.05 (no cancellation)."""
    x2 = x * x
    series = x * x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 / 5040.0))
    return np.where(x < 0.05, series, x - np.sin(x))


def self_disc_weights(areas_mm2, edges_mm) -> np.ndarray:
    """Area (mm^2) of each vertex's own disc (area A, radius sqrt(A/pi))
    inside each annulus, (n, n_cells): pi (min(e_j+1, rho)^2 - min(e_j, rho)^2).
    Beyond r_max the disc is cut off (the basis is zero there)."""
    a = np.asarray(areas_mm2, dtype=float)[:, None]
    disc = np.minimum(np.pi * np.asarray(edges_mm, dtype=float)[None, :] ** 2, a)
    return np.diff(disc, axis=1)


def _kernel_source(n_cells: int, reach: int) -> tuple[str, int]:
    p2 = 1 << max(int(math.ceil(math.log2(n_cells))), 0)
    steps = []
    s = p2 // 2
    while s >= 1:
        steps.append(f"    if (e2[j + {s}] <= x2) j += {s};")
        s //= 2
    src = _KERNEL.format(n_cells=n_cells, p2=p2, reach=reach, local_size=_LOCAL_SIZE, search="\n".join(steps))
    return src, p2


def transport_cells(mesh: Mesh, irradiance, edges_mm, *, ctx=None, progress=None, return_first_pair_cell=False):
    """T_cell (n_vertices, n_cells, 3) float32, W, on the GPU (compute shader).

    Pairs are found with a :class:`SpatialGrid` (exact: every disc that
    reaches inside r_max is summed, no other).  The vertex's own disc is added
    after (:func:`self_disc_weights`).

    Parameters
    ----------
    mesh : Mesh
    irradiance : (n_vertices, 3) float, W mm^-2
    edges_mm : (n_cells + 1,) float, mm
    ctx : moderngl.Context, optional
    progress : callable(done, total), optional
        Called as the work goes with the vertices done so far (``total`` =
        the vertex count); within a dispatch ``done`` grows in proportion to
        the candidate pairs visited, so it is fractional there.
    return_first_pair_cell : bool
        Also return the first cell any other vertex's disc reaches (see
        :attr:`Transport.first_pair_cell`).
    """
    e = _check_edges(edges_mm)
    E = _check_irradiance(mesh, irradiance)
    n, n_cells = mesh.n_vertices, e.size - 1
    rho = disc_radii(mesh)
    reach_mm = float(e[-1] + rho.max())
    pts = np.asarray(mesh.positions_mm) - mesh.center_mm  # centred: float32 keeps ~1e-7 relative of the size
    grid = SpatialGrid.build(pts, reach_mm / _GRID_SUB)
    reach = grid.reach(reach_mm)
    order = grid.order

    src, p2 = _kernel_source(n_cells, reach)
    e2 = np.full(p2 + 1, np.finfo(np.float32).max, dtype=np.float32)
    e2[: n_cells + 1] = (e * e).astype(np.float32)
    pos4 = np.zeros((n, 4), np.float32)
    pos4[:, :3] = pts[order]
    src4 = np.zeros((n, 4), np.float32)
    src4[:, :3] = E[order]
    src4[:, 3] = rho[order]
    coord4 = np.zeros((n, 4), np.int32)
    coord4[:, :3] = grid.coords

    # dispatches of about _PAIRS_PER_DISPATCH candidate pairs, each within the SSBO size limit
    cand_each = grid.candidates(reach_mm)
    cand = np.cumsum(cand_each.astype(np.float64))
    out = np.empty((n, n_cells, 3), dtype=np.float32)
    with _gl.context(ctx) as gl:
        max_block = int(gl.info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 1 << 27))
        per_dispatch = max(1, min(n, max_block // (n_cells * 12)))
        bounds = [0]
        while bounds[-1] < n:
            lo = bounds[-1]
            target = (cand[lo - 1] if lo else 0.0) + _PAIRS_PER_DISPATCH
            hi = int(np.searchsorted(cand, target, side="right")) + 1
            bounds.append(min(max(hi, lo + _LOCAL_SIZE), lo + per_dispatch, n))
        biggest = max(b - a for a, b in zip(bounds[:-1], bounds[1:]))
        prog = gl.compute_shader(src)
        buffers = [
            gl.buffer(pos4.tobytes()),
            gl.buffer(src4.tobytes()),
            gl.buffer(grid.start.astype(np.int32).tobytes()),
            gl.buffer(coord4.tobytes()),
            gl.buffer(e2.tobytes()),
            gl.buffer(e.astype(np.float32).tobytes()),
            gl.buffer(reserve=biggest * n_cells * 12),
            gl.buffer(reserve=biggest * 4),
        ]
        try:
            for b, buf in enumerate(buffers):
                buf.bind_to_storage_buffer(b)
            prog["dims"].value = tuple(int(x) for x in grid.dims)
            prog["reach_mm"].value = reach_mm
            prog["window_len"].value = _WINDOW
            for lo, hi in zip(bounds[:-1], bounds[1:]):
                count = hi - lo
                prog["offset"].value = lo
                prog["count"].value = count
                # candidates in windows of _WINDOW per pass: llvmpipe ends any shader loop
                # silently after ~2^16 iterations in all, so no invocation may loop longer
                before = cand[lo - 1] if lo else 0.0
                for w in range(0, int(cand_each[lo:hi].max()), _WINDOW):
                    prog["window_lo"].value = w
                    prog.run((count + _LOCAL_SIZE - 1) // _LOCAL_SIZE)
                    gl.memory_barrier()
                    if progress and cand[-1] > 0:
                        pairs = before + float(np.sum(np.minimum(cand_each[lo:hi], w + _WINDOW)))
                        progress(min(n * pairs / cand[-1], float(hi)), n)
                    visited = np.frombuffer(buffers[7].read(size=count * 4), dtype=np.int32)
                    expect = np.clip(cand_each[lo:hi] - w, 0, _WINDOW)
                    if not np.array_equal(visited, expect):
                        raise RuntimeError(
                            "the OpenGL driver ended the transport shader's loop early "
                            f"({int(np.sum(expect - visited))} pairs skipped); results would be wrong"
                        )
                block = np.frombuffer(buffers[6].read(size=count * n_cells * 12), dtype=np.float32)
                out[order[lo:hi]] = block.reshape(count, n_cells, 3)
                if progress:
                    progress(hi, n)
        finally:
            for buf in buffers:
                buf.release()
            prog.release()
    if return_first_pair_cell:
        first = _first_nonzero_cell(out)
    out += (self_disc_weights(mesh.areas_mm2, e)[:, :, None] * E[:, None, :]).astype(np.float32)
    return (out, first) if return_first_pair_cell else out


def _first_nonzero_cell(pairs: np.ndarray) -> int:
    nz = np.flatnonzero(np.any(pairs != 0, axis=(0, 2)))
    return int(nz[0]) if nz.size else int(pairs.shape[1])


def transport_cells_reference(
    mesh: Mesh, irradiance, edges_mm, *, outputs=None, chunk: int = 64
) -> np.ndarray:
    """T_cell (n_outputs, n_cells, 3) float64 by brute force over all pairs
    (numpy, float64; O(n^2), for small meshes, tests and spot checks): for
    every other vertex i, its disc's area in each annulus (:func:`lens_area`)
    times E_i, plus the vertex's own disc.

    ``outputs`` : int array, optional -- the vertices x_o to compute (default all).
    """
    e = _check_edges(edges_mm)
    E = _check_irradiance(mesh, irradiance)
    n, n_cells = mesh.n_vertices, e.size - 1
    outs = np.arange(n) if outputs is None else np.asarray(outputs, dtype=np.int64)
    p = np.asarray(mesh.positions_mm, dtype=float)
    rho = disc_radii(mesh)
    out = np.zeros((outs.size, n_cells, 3))
    for lo in range(0, outs.size, chunk):
        hi = min(lo + chunk, outs.size)
        d = np.linalg.norm(p[None, :, :] - p[outs[lo:hi], None, :], axis=2)  # (chunk, n)
        rows, cols = np.nonzero(d - rho[None, :] < e[-1])
        keep = outs[lo + rows] != cols  # the vertex's own disc is added below
        rows, cols = rows[keep], cols[keep]
        dd, rr = d[rows, cols], rho[cols]
        j = np.searchsorted(e, np.maximum(dd - rr, 0.0), side="right") - 1
        jhi = np.minimum(np.searchsorted(e, dd + rr, side="right") - 1, n_cells - 1)
        # cumulative area of the disc inside each edge, cell by cell from jlo to jhi
        prev = lens_area(e[j], rr, dd)
        live = np.ones(rows.size, bool)
        while np.any(live):
            idx = np.flatnonzero(live)
            jj = j[idx]
            nxt = lens_area(e[jj + 1], rr[idx], dd[idx])
            w = nxt - prev[idx]
            flat = (rows[idx] * n_cells + jj).astype(np.int64)
            for ch in range(3):
                out[lo:hi, :, ch] += np.bincount(flat, weights=w * E[cols[idx], ch], minlength=(hi - lo) * n_cells).reshape(
                    hi - lo, n_cells
                )
            prev[idx] = nxt
            j[idx] += 1
            live[idx] = j[idx] <= jhi[idx]
    out += self_disc_weights(np.asarray(mesh.areas_mm2)[outs], e)[:, :, None] * E[outs, None, :]
    return out


def exitance_exact(mesh: Mesh, irradiance, profile, *, subdivisions: int = 64, chunk: int = 64) -> np.ndarray:
    """Radiant exitance (n_vertices, 3), W mm^-2, with the exact profile: no
    basis, no r_max, all pairs (the brute-force reference of a render).

    The same quadrature as the transports: each other vertex i is a disc of
    area A_i at distance d, and its share is E_i int_disc R(|x|) dA =
    E_i int R(r) dC(r), C the disc's area inside radius r
    (:func:`lens_area`), by the midpoint rule on ``ceil(subdivisions rho / d)``
    (at most ``subdivisions``) equal sub-intervals of [d - rho, d + rho]
    (relative error ~1e-4 per pair at the default 64, ~1e-3 at 16); the
    vertex's own disc gives E_o 2 pi int_0^rho R(r) r dr.

    Parameters
    ----------
    mesh : Mesh
    irradiance : (n_vertices, 3) float, W mm^-2
    profile : LayerStack or callable
        A stack (its :func:`layerlux.profiles.reflectance`) or a function
        ``r_mm -> (3, len(r_mm))`` giving R(r) in mm^-2.
    """
    from layerlux.profiles import LayerStack, reflectance

    E = _check_irradiance(mesh, irradiance)
    if isinstance(profile, LayerStack):
        stack = profile

        def profile(r):  # noqa: F811 - the stack's own profile
            # the renderer draws the diffusion profile until it has the exact model's exit terms
            return reflectance(stack, r, model="diffusion")

    elif not callable(profile):
        raise ValueError("profile must be a LayerStack or a callable r_mm -> (3, n) R(r) in mm^-2")
    n = mesh.n_vertices
    p = np.asarray(mesh.positions_mm, dtype=float)
    rho = disc_radii(mesh)
    out = np.zeros((n, 3))
    for lo in range(0, n, chunk):
        hi = min(lo + chunk, n)
        d = np.linalg.norm(p[None, :, :] - p[lo:hi, None, :], axis=2)
        rows, cols = np.nonzero(np.ones_like(d, dtype=bool))
        keep = rows + lo != cols
        rows, cols = rows[keep], cols[keep]
        dd, rr = d[rows, cols], rho[cols]
        parts = np.clip(np.ceil(subdivisions * rr / np.maximum(dd, 1e-300)), 1, subdivisions).astype(np.int64)
        for k in np.unique(parts):
            sel = np.flatnonzero(parts == k)
            a = np.maximum(dd[sel] - rr[sel], 0.0)
            b = dd[sel] + rr[sel]
            t = a[:, None] + (b - a)[:, None] * (np.arange(k + 1) / k)[None, :]  # (m, k + 1)
            C = lens_area(t, rr[sel, None], dd[sel, None])
            mid = 0.5 * (t[:, 1:] + t[:, :-1])
            R = np.asarray(profile(mid.ravel())).reshape(3, sel.size, k)
            share = np.einsum("cmk,mk->mc", R, np.diff(C, axis=1))  # int R dC per pair, (m, 3)
            for ch in range(3):
                out[lo:hi, ch] += np.bincount(rows[sel], weights=share[:, ch] * E[cols[sel], ch], minlength=hi - lo)
    # 2 pi int_0^rho R r dr on a fine grid, trapezoid in r^2 (R is flat near 0)
    r = np.concatenate([[0.0], np.geomspace(1e-4 * rho.min(), rho.max(), 4000)])
    Rr = np.asarray(profile(r))
    cum = np.concatenate([np.zeros((3, 1)), np.cumsum(0.5 * (Rr[:, 1:] + Rr[:, :-1]) * np.diff(r**2), axis=1)], axis=1)
    disc = np.pi * np.stack([np.interp(rho, r, cum[c]) for c in range(3)], axis=1)
    return out + disc * E


# -- cache --------------------------------------------------------------------------------
def transport_key(
    mesh: Mesh,
    lighting: Lighting,
    edges_mm,
    *,
    eta: float,
    shadows: bool = True,
    shadow_resolution: int = 2048,
    env_shadow_resolution: int = 512,
) -> str:
    """Hex digest of everything a :class:`Transport` depends on."""
    e = _check_edges(edges_mm)
    h = hashlib.blake2b(digest_size=20)
    parts = [
        TRANSPORT_FORMAT,
        f"mesh {mesh.key()} unit {mesh.unit_mm!r}",
        f"lighting {lighting.key()}",
        f"eta {float(eta)!r}",
        f"shadows {bool(shadows)} {int(shadow_resolution)} {int(env_shadow_resolution)}",
        f"quadrature discs, grid {_GRID_SUB}",
    ]
    for part in parts:
        h.update(part.encode())
        h.update(b"\0")
    h.update(e.tobytes())
    return h.hexdigest()


def precompute(
    mesh: Mesh,
    lighting: Lighting,
    edges_mm,
    *,
    eta: float,
    ctx=None,
    shadows: bool = True,
    shadow_resolution: int = 2048,
    env_shadow_resolution: int = 512,
    progress=None,
) -> Transport:
    """Irradiance (:func:`~layerlux.render.lighting.compute_irradiance`) and
    transports (:func:`transport_cells`) for a mesh, lighting and partition.

    ``progress(stage, done, total)`` is called with stage "irradiance" or
    "transport".
    """
    e = _check_edges(edges_mm)
    key = transport_key(
        mesh,
        lighting,
        e,
        eta=eta,
        shadows=shadows,
        shadow_resolution=shadow_resolution,
        env_shadow_resolution=env_shadow_resolution,
    )
    with _gl.context(ctx) as gl:
        irr: VertexIrradiance = compute_irradiance(
            mesh,
            lighting,
            eta,
            ctx=gl,
            shadows=shadows,
            shadow_resolution=shadow_resolution,
            env_shadow_resolution=env_shadow_resolution,
            progress=(lambda d, t: progress("irradiance", d, t)) if progress else None,
        )
        cells, first = transport_cells(
            mesh,
            irr.irradiance,
            e,
            ctx=gl,
            progress=(lambda d, t: progress("transport", d, t)) if progress else None,
            return_first_pair_cell=True,
        )
    return _frozen_transport(cells, e, irr.irradiance, irr.visibility, float(eta), first, key)


def _frozen_transport(cells, edges, irradiance, visibility, eta, first_pair_cell, key) -> Transport:
    arrays = [
        np.ascontiguousarray(cells, dtype=np.float32),
        np.array(edges, dtype=np.float64),
        np.ascontiguousarray(irradiance, dtype=np.float64),
        np.ascontiguousarray(visibility, dtype=np.float32),
    ]
    for a in arrays:
        a.setflags(write=False)
    return Transport(*arrays, eta=float(eta), first_pair_cell=int(first_pair_cell), key=str(key))


def _checksum(t: Transport) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in (t.cells, t.edges_mm, t.irradiance, t.visibility):
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(f"{t.eta!r} {t.first_pair_cell} {t.key}".encode())
    return h.hexdigest()


def save_transport(transport: Transport, path: str | os.PathLike) -> Path:
    """Write a transport to ``path`` (.npz, no pickles), atomically."""
    p = Path(path)
    if p.suffix != ".npz":
        raise ValueError(f"transport cache must be an .npz file, got {str(path)!r}")
    meta = {
        "format": TRANSPORT_FORMAT,
        "key": transport.key,
        "eta": transport.eta,
        "first_pair_cell": transport.first_pair_cell,
        "checksum": _checksum(transport),
    }
    from layerlux.profiles.layer import atomic_path

    with atomic_path(p) as tmp:
        np.savez(tmp, cells=transport.cells, edges_mm=transport.edges_mm, irradiance=transport.irradiance,
                 visibility=transport.visibility, meta=np.array(json.dumps(meta)))  # fmt: skip
    return p


def load_transport(path: str | os.PathLike, *, key: str | None = None) -> Transport:
    """Read a transport written by :func:`save_transport`.

    Raises
    ------
    CorruptCacheError
        Unreadable, truncated, missing arrays, wrong format or checksum.
    StaleCacheError
        Intact, but ``key`` is given and differs from the stored one.
    """
    p = Path(path)
    what = f"transport cache {str(p)!r}"
    try:
        with open(p, "rb") as fh:
            head = fh.read(4)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise CorruptCacheError(f"{what} cannot be read: {exc.strerror or exc}") from None
    if head != b"PK\x03\x04":
        raise CorruptCacheError(f"{what} is corrupted (not an .npz archive: another kind of file); delete it to recompute")
    try:
        with open(p, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            names = set(z.files)
            need = {"cells", "edges_mm", "irradiance", "visibility", "meta"}
            if not need <= names:
                raise CorruptCacheError(f"{what} is corrupted (missing {sorted(need - names)}); delete it to recompute")
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("cells", "edges_mm", "irradiance", "visibility")}
    except CacheError:
        raise
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, KeyError, TypeError, AttributeError, zipfile.BadZipFile) as exc:
        raise CorruptCacheError(f"{what} is corrupted ({_unreadable_reason(exc)}); delete it to recompute") from None
    if not isinstance(meta, dict) or meta.get("format") != TRANSPORT_FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise CorruptCacheError(f"{what} has format {fmt!r}, expected {TRANSPORT_FORMAT!r}; delete it to recompute")
    c = arrays["cells"]
    ok = (
        c.ndim == 3
        and c.shape[2] == 3
        and arrays["edges_mm"].shape == (c.shape[1] + 1,)
        and arrays["irradiance"].shape == (c.shape[0], 3)
        and arrays["visibility"].ndim == 2
        and arrays["visibility"].shape[0] == c.shape[0]
    )
    if not ok:
        raise CorruptCacheError(f"{what} is corrupted (inconsistent array shapes); delete it to recompute")
    try:
        t = _frozen_transport(
            c,
            arrays["edges_mm"],
            arrays["irradiance"],
            arrays["visibility"],
            float(meta["eta"]),
            int(meta["first_pair_cell"]),
            str(meta["key"]),
        )
    except (KeyError, TypeError, ValueError):
        raise CorruptCacheError(f"{what} is corrupted (bad metadata); delete it to recompute") from None
    if _checksum(t) != meta.get("checksum"):
        raise CorruptCacheError(f"{what} is corrupted (checksum mismatch); delete it to recompute")
    if key is not None and t.key != key:
        raise StaleCacheError(f"{what} was computed for other inputs (key {t.key[:12]}..., expected {key[:12]}...)")
    return t


def _unreadable_reason(exc: Exception) -> str:
    """Why a cache file could not be read, in words about the file rather than numpy's or zipfile's."""
    import zipfile

    text = str(exc)
    if isinstance(exc, (zipfile.BadZipFile, EOFError)):
        return "not a complete .npz archive: truncated, or another kind of file"
    if isinstance(exc, UnicodeDecodeError) or isinstance(exc, json.JSONDecodeError):
        return "its metadata is not readable text"
    if isinstance(exc, ValueError) and "pickle" in text:
        return "it holds Python objects, which layerlux never writes"
    if isinstance(exc, OSError):
        return f"cannot be read: {exc.strerror or text}"
    return f"its arrays cannot be read ({type(exc).__name__})"


def default_cache_dir() -> Path:
    """$LAYERLUX_CACHE, else $XDG_CACHE_HOME/layerlux/transport, else ~/.cache/layerlux/transport."""
    env = os.environ.get("LAYERLUX_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "layerlux" / "transport"


def load_or_precompute(
    mesh: Mesh,
    lighting: Lighting,
    edges_mm,
    *,
    eta: float,
    cache: str | os.PathLike | None = None,
    ctx=None,
    shadows: bool = True,
    shadow_resolution: int = 2048,
    env_shadow_resolution: int = 512,
    progress=None,
) -> tuple[Transport, str]:
    """The transport from the cache, or computed (and then cached).

    Parameters
    ----------
    cache : path, optional
        A directory (the file is named by the key) or an ``.npz`` file.  None:
        no cache.  Other parameters as in :func:`precompute`.

    Returns
    -------
    transport : Transport
    status : {"hit", "miss", "stale", "off"}
        "stale": a file was there for other inputs and has been replaced.

    Raises
    ------
    CorruptCacheError
        The cache file exists but cannot be used; it is left in place.
    """
    opts = dict(
        eta=eta, shadows=shadows, shadow_resolution=shadow_resolution, env_shadow_resolution=env_shadow_resolution
    )
    key = transport_key(mesh, lighting, edges_mm, **opts)
    if cache is None:
        return precompute(mesh, lighting, edges_mm, ctx=ctx, progress=progress, **opts), "off"
    c = Path(cache)
    path = c if c.suffix == ".npz" else c / f"transport-{key[:24]}.npz"
    status = "miss"
    if path.exists():
        try:
            return load_transport(path, key=key), "hit"
        except StaleCacheError:
            status = "stale"
    t = precompute(mesh, lighting, edges_mm, ctx=ctx, progress=progress, **opts)
    save_transport(t, path)
    return t, status
