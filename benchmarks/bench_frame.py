"""Material change -> finished frame at 800x600, two-layer material, 64 functions.

One frame after an edit = the profile R(r) of the new stack on the basis's
fixed grid (profiles.reflectance) + projection onto the basis + cell values +
upload + the per-vertex dot product + the draw (finished: glFinish), for the
~106k-vertex bunny (156 mm, 0.8 mm edges) of bench_precompute.py.  The
material edit sets the bottom layer's absorption to a new value on every frame
(skin1 times 1 to 1.3, never the same twice), so every frame really
recomputes, as a slider being dragged does (and nothing keyed by the material
can be reused).  Baselines measured in the same run: the same
dot product in numpy on the CPU (float32 matmul over the stored cells), and
the dot product in the vertex shader instead of the compute pass.

Then the same frame drawn through display meshes (``render.display_mesh``:
quadric decimation onto a subset of the vertices, the transports unchanged)
of a few triangle budgets, with the image error against the full mesh's frame
(relative RMSE of the RGB radiance over the pixels both cover, and the 95th
percentile of the per-pixel relative luminance error over the lit ones), and
a redraw after a camera move alone (no dot product).  Run by hand:

    .venv/bin/python benchmarks/bench_frame.py [--edge-mm 0.8] [--size-mm 156] [--cache DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, median_time  # noqa: E402

from layerlux.profiles import LayerStack, reflectance  # noqa: E402
from layerlux.profiles.wavelet import choose_r_max, make_basis  # noqa: E402
from layerlux.render import (  # noqa: E402
    Camera,
    DirectionalLight,
    Lighting,
    Renderer,
    cell_values_of,
    create_context,
    default_cache_dir,
    default_display_faces,
    display_mesh,
    load_mesh,
    load_or_precompute,
    profile_grid_for,
)

REPO = Path(__file__).resolve().parents[1]


def med(fn, repeat=15):
    """Median of ``repeat`` timed calls after one untimed one, in ms."""
    return 1e3 * median_time(fn, repeat=repeat, warmup=1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size-mm", type=float, default=156.0)
    ap.add_argument("--edge-mm", type=float, default=0.8)
    ap.add_argument("--cache", default=str(default_cache_dir()), help="transport cache directory")
    ap.add_argument("--only-display", action="store_true", help="skip the vertex-shader and float32 rows")
    a = ap.parse_args()
    stack = LayerStack.from_json(REPO / "sample_data" / "two_layer.json")
    coat, skin = stack.layers
    mesh = load_mesh(REPO / "sample_data" / "bunny.ply", size_mm=a.size_mm, edge_mm=a.edge_mm)
    basis = make_basis("box", choose_r_max(stack, 0.999, mesh.diameter_mm), 64)
    light = Lighting((DirectionalLight([0.216, -0.713, -0.667], 1.0),))
    ctx = create_context()
    transport, _ = load_or_precompute(mesh, light, basis.edges_mm, eta=coat.eta, ctx=ctx, cache=a.cache)
    print(f"# {machine()}; {ctx.info['GL_RENDERER']}; load average {os.getloadavg()[0]:.2f}")
    print(f"bunny {mesh.n_vertices} vertices / {mesh.n_faces} triangles, 800x600, 64 box functions, "
          f"{transport.n_cells - transport.first_pair_cell} cells stored per vertex and channel "
          f"(cells below {transport.first_pair_cell} hold only the vertex's own disc: closed form)")  # fmt: skip
    r = profile_grid_for(basis)
    k = [0]

    def next_stack():
        # a new material on every call: the fractional parts of k times the golden ratio never repeat
        k[0] += 1
        return LayerStack((coat, skin.replace(sigma_a=skin.sigma_a * (1.0 + 0.3 * ((k[0] * 0.6180339887) % 1.0)))))

    view = [0]

    def next_camera():
        view[0] ^= 1
        return cams[view[0]]

    t_profile = med(lambda: reflectance(next_stack(), r))
    R = reflectance(stack, r)
    t_project = med(lambda: basis.cell_values(basis.project(r, R)))
    rows = {}
    for dot in ("cpu", "compute") if a.only_display else ("cpu", "compute", "vertex"):
        for prec in ("float32",) if dot == "cpu" else ("float16",) if a.only_display else ("float16", "float32"):
            with Renderer(mesh, transport, light, size=(800, 600), precision=prec, dot_product=dot, ctx=ctx) as rd:
                rd.set_material(stack, basis)
                rd.draw()
                values = cell_values_of(stack, basis)
                t_upload = med(lambda: rd.set_cell_values(values, eta=coat.eta))
                t_draw = med(rd.draw)
                t_frame = med(lambda: (rd.set_material(next_stack(), basis), rd.draw()))
                t_read = med(rd.read)
                rows[(dot, prec)] = (t_upload, t_draw, t_frame, t_read)
                if dot == "compute":
                    rows[(dot, prec, "pass")] = med(
                        lambda: (rd.dot_prog.run((mesh.n_vertices + 63) // 64), ctx.finish())
                    )
    # numpy baseline: the same per-vertex dot product on the CPU (float32, cells j0.. stored as (n*3, n_stored))
    j0 = transport.first_pair_cell
    A = np.ascontiguousarray(np.transpose(transport.cells[:, j0:, :], (0, 2, 1)).reshape(-1, transport.n_cells - j0))
    v = cell_values_of(stack, basis)[:, j0:].astype(np.float32)
    t_numpy = med(lambda: (A.reshape(mesh.n_vertices, 3, -1) * v[None]).sum(-1), repeat=5)
    t_numpy_mm = med(lambda: np.einsum("ock,ck->oc", A.reshape(mesh.n_vertices, 3, -1), v), repeat=5)
    full = transport.cells.astype(np.float32)
    vfull = cell_values_of(stack, basis).astype(np.float32)
    t_numpy_full = med(lambda: np.einsum("ojc,cj->oc", full, vfull), repeat=3)
    print(f"profile R(r) on the basis grid ({r.size} radii): {t_profile:.2f} ms")
    print(f"projection + cell values: {t_project:.3f} ms")
    print("| dot product | storage | upload ms (cpu: with the dot product) | dot pass ms | redraw ms (no edit: raster; "
          "vertex: dot + raster) | frame ms (edit -> finished) | readback ms |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for (dot, prec), (up, dr, fr, rb) in ((k_, v_) for k_, v_ in rows.items() if len(k_) == 2):
        dp = rows.get((dot, prec, "pass"))
        where = "(in upload)" if dot == "cpu" else "(in VS)"
        print(f"| {dot} | {prec} | {up:.3f} | {dp:.1f} |" if dp else f"| {dot} | {prec} | {up:.3f} | {where} |", end="")
        print(f" {dr:.1f} | {fr:.1f} | {rb:.1f} |")
    base = rows[("compute", "float16")][2]
    print(f"ratio: frame(cpu dot product, the default on llvmpipe) / frame(compute pass, float16) = "
          f"{rows[('cpu', 'float32')][2] / base:.2f}")  # fmt: skip
    print(f"numpy CPU dot product, same cells: {t_numpy_mm:.1f} ms (einsum), {t_numpy:.1f} ms (broadcast); "
          f"all 64 cells: {t_numpy_full:.1f} ms")  # fmt: skip
    if not a.only_display:
        print(f"ratios: frame(compute, float16) / frame(vertex, float16) = {base / rows[('vertex', 'float16')][2]:.2f}; "
              f"dot pass / numpy dot = {rows[('compute', 'float16', 'pass')] / t_numpy_mm:.2f}")  # fmt: skip

    # -- display meshes: fewer triangles drawn, same transports ----------------------------------
    size = (800, 600)
    camera = Camera.auto(mesh, size[0] / size[1])
    moved = Camera(camera.origin + 0.02 * np.linalg.norm(camera.origin - camera.target) * np.array([1.0, 0, 0]),
                   camera.target, camera.up, camera.fov_deg)  # fmt: skip
    cams = [camera, moved]
    with Renderer(mesh, transport, light, size=size, camera=camera, ctx=ctx) as rd:
        rd.set_material(stack, basis)
        ref = rd.render()
        t_full = med(lambda: (rd.set_material(next_stack(), basis), rd.draw()))
        t_full_cam = med(lambda: (rd.set_camera(next_camera()), rd.draw()))
    print()
    print(f"display meshes (800x600; default budget for this size: {default_display_faces(size)} triangles); "
          f"image error against the full mesh's frame ({mesh.n_faces} triangles)")  # fmt: skip
    print("| triangles drawn | vertices (dot products) | decimation s | edit -> finished frame ms | camera move -> frame ms "
          "| ratio to full mesh | image rel. RMSE | p95 rel. error (lit pixels) |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    print(f"| {mesh.n_faces} (full mesh) | {mesh.n_vertices} | - | {t_full:.1f} | {t_full_cam:.1f} | 1.00 | 0 | 0 |")
    for budget in (96_000, default_display_faces(size), 24_000, 12_000):
        t0 = time.perf_counter()
        disp = display_mesh(mesh, budget)
        t_dec = time.perf_counter() - t0
        with Renderer(mesh, transport, light, size=size, camera=camera, display=disp, ctx=ctx) as rd:  # auto: cpu
            rd.set_material(stack, basis)
            img = rd.render()
            t_frame = med(lambda: (rd.set_material(next_stack(), basis), rd.draw()))
            t_cam = med(lambda: (rd.set_camera(next_camera()), rd.draw()))
        both = (img[..., 3] > 0) & (ref[..., 3] > 0)
        d = img[..., :3][both] - ref[..., :3][both]
        rmse = float(np.sqrt(np.mean(d**2)) / np.sqrt(np.mean(ref[..., :3][both] ** 2)))
        lum = np.array([0.2126, 0.7152, 0.0722], np.float32)
        lr, li = ref[..., :3][both] @ lum, img[..., :3][both] @ lum
        lit = lr > 0.05 * np.percentile(lr, 99)
        p95 = float(np.percentile(np.abs(li[lit] - lr[lit]) / lr[lit], 95))
        print(f"| {disp.n_faces} | {disp.n_vertices} | {t_dec:.1f} | {t_frame:.1f} | {t_cam:.1f} | "
              f"{t_frame / t_full:.2f} | {rmse:.4f} | {p95:.4f} |")  # fmt: skip
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    ctx.release()


if __name__ == "__main__":
    main()
