"""Knobs of the renderer: the transport precompute and the transport storage.

Scene: the sample bunny (``sample_data/bunny.ply`` beside the package, when
the repository is there; otherwise a subdivided icosahedron), scaled and
remeshed isotropically, one directional light with a shadow map, the coated
sample material (0.5 mm marble over skin1) and 64 box functions on [0, r_max],
r_max = choose_r_max(stack, 0.999, diameter).

References:

* transports: :func:`layerlux.render.transport_cells_reference`, all pairs by
  brute force in float64 numpy, the same disc quadrature;
* radiance with the exact profile: :func:`layerlux.render.exitance_exact`
  (no basis, no r_max, all pairs);
* storage: the float64 numpy dot product of the same float32 transports
  (:meth:`Transport.exitance`), drawn through the same rasteriser.

Units: mm, W mm^-2, seconds; images (h, w, 4) linear radiance.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from layerlux.profiles import LayerStack
from layerlux.profiles.wavelet import choose_r_max, make_basis

from ._common import Plot, Row, Section, Series, Table, measure
from .profile_knobs import BENCH_STACK

__all__ = ["Scene", "precompute", "storage"]

_BUNNY = Path(__file__).resolve().parents[2] / "sample_data" / "bunny.ply"
LIGHT_DIRECTION = (0.3, -1.0, -0.5)
N_FUNCTIONS = 64


def _load(size_mm: float, edge_mm: float, ico_subdivisions: int):
    from layerlux.render import icosphere, load_mesh, remesh

    if _BUNNY.is_file():
        mesh = load_mesh(_BUNNY, size_mm=size_mm, edge_mm=edge_mm)
        return mesh, f"the sample bunny, {size_mm:g} mm across, remeshed to {edge_mm:g} mm edges"
    sphere = remesh(icosphere(ico_subdivisions, 0.5 * size_mm), edge_mm)
    return sphere, f"an icosphere of {size_mm:g} mm diameter remeshed to {edge_mm:g} mm (sample bunny not found)"


@dataclass(frozen=True, eq=False)
class Scene:
    """Mesh, light, material, basis and transports shared by the render knobs."""

    mesh: object
    mesh_name: str
    lighting: object
    stack: LayerStack
    basis: object
    transport: object
    precompute_s: float

    @classmethod
    def build(cls, ctx, *, quick: bool, size_mm: float = 30.0, edge_mm: float | None = None) -> "Scene":
        from layerlux.render import DirectionalLight, Lighting
        from layerlux.render import precompute as make_transport

        edge = edge_mm if edge_mm is not None else (2.0 if quick else 1.2)
        mesh, name = _load(size_mm, edge, 4)
        lighting = Lighting((DirectionalLight(list(LIGHT_DIRECTION), 1.0),))
        stack = BENCH_STACK
        basis = make_basis("box", choose_r_max(stack, 0.999, mesh.diameter_mm), N_FUNCTIONS)
        t0 = time.perf_counter()
        transport = make_transport(mesh, lighting, basis.edges_mm, eta=stack.layers[0].eta, ctx=ctx)
        return cls(mesh, name, lighting, stack, basis, transport, time.perf_counter() - t0)


def _no_gl(key: str, title: str, why: str) -> Section:
    return Section(key, title, "", (), skipped=f"no OpenGL 4.3 context: {why}")


def _vertex_errors(M: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(RMS of M - ref over RMS of ref, max |M - ref| over max ref) across vertices and channels."""
    rms = float(np.sqrt(np.mean((M - ref) ** 2)) / np.sqrt(np.mean(ref**2)))
    worst = float(np.max(np.abs(M - ref)) / np.max(ref))
    return rms, worst


def precompute(run) -> Section:
    title = "Transport precompute"
    ctx = run.gl()
    if ctx is None:
        return _no_gl("precompute", title, run.gl_error)
    from layerlux.render import (
        Renderer,
        cell_values_of,
        compute_irradiance,
        exitance_exact,
        transport_cells,
        transport_cells_reference,
    )
    from layerlux.render import precompute as make_transport

    quick = run.quick
    sc: Scene = run.scene
    mesh, E = sc.mesh, sc.transport.irradiance
    edges = sc.basis.edges_mm
    reps = 3 if quick else 5

    # -- exact transports: compute shader with the spatial grid against brute force ---------
    t_gpu, k_gpu, gpu = measure(lambda: transport_cells(mesh, E, edges, ctx=ctx), repeat=reps)
    t_ref, k_ref, ref = measure(lambda: transport_cells_reference(mesh, E, edges), repeat=1 if quick else 3, warmup=0)
    cell_peak = np.maximum(ref.max(axis=0, keepdims=True), 1e-300)
    per_cell = float(np.max(np.abs(gpu - ref) / cell_peak))
    total_rel = float(np.sum(np.abs(gpu - ref)) / np.sum(ref))
    ref_name = "brute-force all pairs, float64 numpy (transport_cells_reference)"
    exact_rows = (
        Row(
            "compute shader + spatial grid (transport_cells)",
            t_gpu,
            k_gpu,
            per_cell,
            ref_name,
            extra={"sum |error| / sum": f"{total_rel:.1e}", "time / brute force": f"{t_gpu / t_ref:.3f}x"},
        ),
        Row(
            "brute force, all pairs (transport_cells_reference)",
            t_ref,
            k_ref,
            0.0,
            "(the reference itself)",
            extra={"sum |error| / sum": "0", "time / brute force": "1x"},
        ),
    )
    exact_table = Table(
        f"{mesh.n_vertices} vertices, {sc.basis.n_cells} cells, r_max {sc.basis.r_max_mm:.3g} mm",
        "max |error| / the cell's largest value",
        exact_rows,
    )

    # -- approximation 1: the basis radius r_max (the culling radius) ---------------------
    exact_exitance = exitance_exact(mesh, E, sc.stack, subdivisions=16 if quick else 64)
    ex_name = f"exitance_exact (exact profile, all pairs, {16 if quick else 64} sub-intervals per disc)"
    rmax_rows, rmax_pts = [], []
    for frac in (0.99, 0.999, 0.9999):
        r_max = choose_r_max(sc.stack, frac, mesh.diameter_mm)
        basis = make_basis("box", r_max, N_FUNCTIONS)
        t, k, cells = measure(lambda: transport_cells(mesh, E, basis.edges_mm, ctx=ctx), repeat=reps)
        M = np.einsum("ojc,cj->oc", cells.astype(np.float64), cell_values_of(sc.stack, basis))
        rms, worst = _vertex_errors(M, exact_exitance)
        label = f"r_max = {r_max:.3g} mm ({100 * frac:g} % of the energy)" + (" (default)" if frac == 0.999 else "")
        rmax_rows.append(Row(label, t, k, rms, ex_name, extra={"worst vertex / brightest": f"{worst:.2e}"}))
        rmax_pts.append((t, rms, f"{frac:g}"))
    rmax_table = Table(
        f"The basis radius (pairs farther apart are culled); {N_FUNCTIONS} box functions; time: transport_cells",
        "relative RMS error of the per-vertex exitance",
        tuple(rmax_rows),
        note="The error includes the basis's own (64 box functions); the r_max it removes shows as the "
        "difference between rows.",
    )

    # -- approximation 2: shadow-map resolution of the irradiance --------------------------
    eta = sc.stack.layers[0].eta
    ref_res = 4096 if quick else 8192
    E_ref = compute_irradiance(mesh, sc.lighting, eta, ctx=ctx, shadow_resolution=ref_res).irradiance
    sh_rows, sh_pts = [], []
    for res in (256, 512, 1024, 2048):
        t, k, irr = measure(
            lambda: compute_irradiance(mesh, sc.lighting, eta, ctx=ctx, shadow_resolution=res), repeat=reps
        )
        rms, worst = _vertex_errors(irr.irradiance, E_ref)
        sh_rows.append(
            Row(
                f"shadow map {res}^2" + (" (default)" if res == 2048 else ""),
                t,
                k,
                rms,
                f"the same irradiance with a {ref_res}^2 shadow map",
                extra={"worst vertex / brightest": f"{worst:.2e}"},
            )
        )
        sh_pts.append((t, rms, str(res)))
    shadow_table = Table(
        "Irradiance: shadow-map resolution (compute_irradiance)",
        "relative RMS error of the per-vertex irradiance",
        tuple(sh_rows),
    )

    # -- approximation 3: a new top-layer eta without a new precompute ---------------------
    coat, skin = sc.stack.layers
    new_eta = 1.3
    edited = LayerStack((coat.replace(eta=new_eta), skin), name=f"coat eta {new_eta}")
    values = cell_values_of(edited, sc.basis)
    t_pre, k_pre, exact_t = measure(
        lambda: make_transport(mesh, sc.lighting, sc.basis.edges_mm, eta=new_eta, ctx=ctx), repeat=reps, warmup=0
    )
    size = (64, 48)
    # float32 storage and the compute pass on both sides, so that only the eta handling differs
    opts = {"size": size, "precision": "float32", "dot_product": "compute", "ctx": ctx}
    with Renderer(mesh, exact_t, sc.lighting, **opts) as rd:
        rd.set_cell_values(values, eta=new_eta)
        rd.draw()
        L_exact = rd.vertex_radiance()
    with Renderer(mesh, sc.transport, sc.lighting, **opts) as rd:
        t_sc, k_sc, _ = measure(lambda: rd.set_cell_values(values, eta=new_eta), repeat=reps)
        rd.draw()
        L_scaled = rd.vertex_radiance()
    rms, worst = _vertex_errors(L_scaled, L_exact)
    eta_name = f"transports precomputed again for eta {new_eta} (same renderer, float32)"
    eta_rows = (
        Row(
            f"rescale the eta {eta:g} transports by (1 - F_dr) ratio (the renderer's default)",
            t_sc,
            k_sc,
            rms,
            eta_name,
            extra={"worst vertex / brightest": f"{worst:.2e}"},
        ),
        Row(
            f"precompute again for eta {new_eta} (irradiance + transports)",
            t_pre,
            k_pre,
            0.0,
            "(the reference itself)",
            extra={"worst vertex / brightest": "0"},
        ),
    )
    eta_table = Table(
        f"Editing the coat's eta from {eta:g} to {new_eta:g}",
        "relative RMS error of the per-vertex radiance",
        eta_rows,
        note="The rescaling is exact for uniform diffuse light; a directional light's entry Fresnel term "
        "depends on its incidence angle, which is what the error measures.",
    )

    intro = (
        f"Scene: {sc.mesh_name} ({mesh.n_vertices} vertices), one directional light with shadows, the coated "
        f"sample ({sc.stack.name}), {N_FUNCTIONS} box functions. The transports are exact given the disc "
        "quadrature: the spatial grid only skips pairs that no basis function reaches. What the code offers "
        "to trade is the basis radius r_max (which sets how many pairs are summed), the shadow-map "
        "resolution of the irradiance, and editing the top layer's index without a new precompute."
    )
    plots = (
        Plot(
            "precompute",
            "Precompute: transports and r_max",
            "error (see tables)",
            (
                Series("compute shader vs brute force (per-cell error)", (t_gpu,), (max(per_cell, 1e-12),), style="s"),
                Series("r_max (points: energy fraction), exitance RMS", *zip(*[p[:2] for p in rmax_pts]),
                       point_labels=tuple(p[2] for p in rmax_pts)),  # fmt: skip
                Series("shadow map (points: side), irradiance RMS", *zip(*[p[:2] for p in sh_pts]),
                       point_labels=tuple(p[2] for p in sh_pts)),  # fmt: skip
                Series("eta rescale instead of a new precompute", (t_sc,), (rms,), style="^"),
            ),
        ),
    )
    return Section("precompute", title, intro, (exact_table, rmax_table, shadow_table, eta_table), plots)


def _supports_cpu_dot(Renderer, mesh, sc, ctx) -> bool:
    """Whether this renderer offers the numpy dot product (dot_product="cpu")."""
    try:
        Renderer(mesh, sc.transport, sc.lighting, size=(8, 8), dot_product="cpu", ctx=ctx).release()
    except ValueError:
        return False
    return True


def _time_edits(rd, stack, edited, basis, reps: int):
    """Median time of an edit -> finished frame, alternating ``stack`` and
    ``edited`` so that every frame really recomputes; then the frame of
    ``stack``.  Returns (median s, runs, image)."""
    flip = [stack, edited]
    state = [0]

    def frame():
        state[0] ^= 1
        rd.set_material(flip[state[0]], basis)
        rd.draw()

    t, k, _ = measure(frame, repeat=reps, warmup=2)
    rd.set_material(stack, basis)
    return t, k, rd.render()


def storage(run) -> Section:
    title = "float16 versus float32 transport storage, and the display mesh"
    ctx = run.gl()
    if ctx is None:
        return _no_gl("storage", title, run.gl_error)
    from layerlux.render import Renderer, cell_values_of

    quick = run.quick
    if quick:
        sc: Scene = run.scene
        size = (320, 240)
    else:
        # a mesh big enough that the dot product, not the set-up, is what a frame costs
        # (the bunny at its scanned size and 0.8 mm edges, ~106k vertices: the scene of
        # benchmarks/reports/render_speed.md)
        sc = Scene.build(ctx, quick=False, size_mm=156.0, edge_mm=0.8)
        size = (800, 600)
    mesh, stack, basis = sc.mesh, sc.stack, sc.basis
    coat, skin = stack.layers
    edited = LayerStack((coat, skin.replace(sigma_a=skin.sigma_a * 1.3)), name="skin1 absorption x 1.3")
    values = cell_values_of(stack, basis)
    # the reference: float64 dot product of the same transports on the CPU, then the same draw
    L_ref = sc.transport.exitance(values) / math.pi
    reps = 5 if quick else 15
    all_cells = dataclasses.replace(sc.transport, first_pair_cell=0)
    variants = [
        ("float16", "compute", "closed-form own-disc cells", sc.transport),
        ("float32", "compute", "closed-form own-disc cells", sc.transport),
    ]
    notes = [
        f"Precompute of this scene (irradiance with shadows + transports, once per mesh and lighting): "
        f"{sc.precompute_s:.1f} s."
    ]
    if sc.transport.first_pair_cell > 0:
        variants += [
            ("float16", "compute", "all cells stored", all_cells),
            ("float32", "compute", "all cells stored", all_cells),
        ]
    else:
        notes.append(
            "On this mesh some vertex's neighbour reaches even the first cell (first_pair_cell = 0), so no cell "
            "is summed in closed form and 'all cells stored' would repeat the rows above."
        )
    variants += [
        ("float16", "vertex", "closed-form own-disc cells", sc.transport),
        ("float32", "vertex", "closed-form own-disc cells", sc.transport),
    ]
    if _supports_cpu_dot(Renderer, mesh, sc, ctx):
        variants.append(("float32", "cpu", "all cells (in CPU memory)", sc.transport))
        notes.append(
            "This renderer also offers the dot product in numpy on the CPU (dot_product='cpu'), which computes "
            "in float32 whatever the storage precision; its 'auto' default picks it on a software rasteriser "
            "such as llvmpipe, where the GPU storage precision then does not apply."
        )
    with Renderer(mesh, sc.transport, sc.lighting, size=size, dot_product="compute", ctx=ctx) as rd:
        rd.set_vertex_radiance(L_ref, eta=coat.eta)
        img_ref = rd.render()
    cover = img_ref[..., 3] > 0
    rows, pts = [], []
    for prec, dot, cells, transport in variants:
        with Renderer(mesh, transport, sc.lighting, size=size, precision=prec, dot_product=dot, ctx=ctx) as rd:
            t, k, img = _time_edits(rd, stack, edited, basis, reps)
            L = rd.vertex_radiance() if dot != "vertex" else None
            j0 = int(min(max(transport.first_pair_cell, 0), transport.n_cells))
            # the numpy path keeps every cell (own disc included) in float32 in CPU memory
            stored = transport.n_cells if dot == "cpu" else transport.n_cells - j0
        d = (img[..., :3] - img_ref[..., :3])[cover]
        rms_img = float(np.sqrt(np.mean(d**2)) / np.sqrt(np.mean(img_ref[..., :3][cover] ** 2)))
        if L is not None:
            rms_v, worst_v = _vertex_errors(L, L_ref)
            err, ref_name = worst_v, "float64 numpy dot product of the same transports"
        else:
            # the vertex-shader variant keeps its radiance inside the pipeline: judge it by the image
            rms_v = math.nan
            worst_v = float(np.max(np.abs(d)) / np.max(img_ref[..., :3][cover]))
            err, ref_name = worst_v, "image of the float64 dot product (max pixel error / max pixel)"
        mib = mesh.n_vertices * 3 * stored * (2 if prec == "float16" else 4) / 2**20
        where = {"compute": "compute pass", "vertex": "vertex shader", "cpu": "numpy (CPU)"}[dot]
        default = " (default storage)" if (prec, dot, transport is sc.transport) == ("float16", "compute", True) else ""
        rows.append(
            Row(
                f"{prec}, {cells}, dot product: {where}{default}",
                t,
                k,
                err,
                ref_name,
                extra={
                    "vertex RMS error": "-" if math.isnan(rms_v) else f"{rms_v:.1e}",
                    "image RMS error": f"{rms_img:.1e}",
                    "cells stored": str(stored),
                    "transport MiB": f"{mib:.2f}",
                },
            )
        )
        pts.append((t, err, prec, f"{dot}, {'closed' if transport is sc.transport else 'all'}"))
    table = Table(
        f"{sc.mesh_name}: {mesh.n_vertices} vertices, {size[0]}x{size[1]} pixels, {basis.n_cells} box functions; "
        "time: edit -> finished frame (profile, projection, upload, dot product, draw)",
        "max |error| / max of the per-vertex radiance",
        tuple(rows),
        note="Image error: RMS over covered pixels against the reference radiance drawn through the same "
        "rasteriser (set_vertex_radiance), relative to the RMS of the reference.",
    )
    series = tuple(
        Series(
            prec,
            tuple(p[0] for p in pts if p[2] == prec),
            tuple(max(p[1], 1e-12) for p in pts if p[2] == prec),
            point_labels=tuple(p[3] for p in pts if p[2] == prec),
            style="o",
        )
        for prec in ("float16", "float32")
    )
    intro = (
        "The renderer keeps the transports on the GPU and takes one dot product per vertex per frame. float16 "
        "storage (scaled per cell and channel so the largest value is 2^14) halves the memory and the bandwidth "
        "of that product against float32; cells that hold only a vertex's own disc can be summed in closed form "
        "instead of being stored. Frame times on llvmpipe include rasterisation, which does not depend on the "
        "storage."
    )
    plot = Plot("storage", "Transport storage: per-vertex error against frame time", "max relative error", series)
    disp_table, disp_plot = _display_meshes(run, sc, size, stack, edited, basis, reps)
    return Section("storage", title, intro, (table, disp_table), (plot, disp_plot), tuple(notes))


def _display_meshes(run, sc, size, stack, edited, basis, reps):
    """Frame time and image error when a decimation of the mesh is drawn
    (render.display_mesh: a subset of the vertices, the same transports)."""
    from layerlux.render import Renderer, display_mesh

    ctx = run.gl()
    mesh = sc.mesh
    with Renderer(mesh, sc.transport, sc.lighting, size=size, ctx=ctx) as rd:
        rd.set_material(stack, basis)
        ref = rd.render()
        dot = rd.dot_product
    lum = np.array([0.2126, 0.7152, 0.0722], np.float32)
    rows, pts = [], []
    for frac in (1, 2, 4, 8, 16):
        disp = None if frac == 1 else display_mesh(mesh, mesh.n_faces // frac)
        with Renderer(mesh, sc.transport, sc.lighting, size=size, display=disp, ctx=ctx) as rd:
            t, k, img = _time_edits(rd, stack, edited, basis, reps)
        both = (img[..., 3] > 0) & (ref[..., 3] > 0)
        d = img[..., :3][both] - ref[..., :3][both]
        rmse = float(np.sqrt(np.mean(d**2)) / np.sqrt(np.mean(ref[..., :3][both] ** 2)))
        lr, li = ref[..., :3][both] @ lum, img[..., :3][both] @ lum
        lit = lr > 0.05 * np.percentile(lr, 99)
        p95 = float(np.percentile(np.abs(li[lit] - lr[lit]) / lr[lit], 95))
        n_faces = mesh.n_faces if disp is None else disp.n_faces
        n_vert = mesh.n_vertices if disp is None else disp.n_vertices
        label = "full mesh (reference)" if disp is None else f"{n_faces} triangles (1/{frac})"
        rows.append(
            Row(label, t, k, rmse, "the full mesh's image, same transports",
                extra={"triangles": str(n_faces), "vertices (dot products)": str(n_vert),
                       "p95 rel. luminance error (lit pixels)": f"{p95:.3f}"})
        )  # fmt: skip
        pts.append((t, max(rmse, 1e-6), label))
    table = Table(
        f"{sc.mesh_name}: display meshes at {size[0]}x{size[1]}, dot product '{dot}'; time: edit -> finished frame",
        "image relative RMSE (pixels both cover)",
        tuple(rows),
        note="A display mesh is a quadric decimation whose vertices are a subset of the mesh's (the collapsed "
        "vertex stays at an end point), so each drawn vertex has its exact radiance and only the interpolation "
        "between vertices (and the silhouette) is coarser. The full mesh's own row has error 0 by definition.",
    )
    series = (Series("display mesh", tuple(p[0] for p in pts), tuple(p[1] for p in pts),
                     point_labels=tuple(p[2] for p in pts)),)  # fmt: skip
    plot = Plot("display_mesh", "Display mesh: image error against frame time", "image relative RMSE", series)
    return table, plot
