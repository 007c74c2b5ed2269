"""The renderer against an independent volumetric path tracer (Mitsuba 3).

Scenes: two closed meshes 50 mm across, remeshed to 1 mm edges -- the
sample bunny and the cow of pymeshlab's own test meshes (thin legs, ears and
horns) -- a skin-like material (Jensen et al. 2001 skin1) and a milk-like
one (wholemilk), each index-matched (eta = 1: no surface, no Fresnel) and
behind a smooth dielectric surface of eta = 1.4; one directional light of
1 W/mm^2; a fixed camera.  Images of linear radiance (W sr^-1 mm^-2):

* ``pt``        -- Mitsuba 3 ``volpath``: a homogeneous medium with sigma_t =
  sigma_a + sigma_s', albedo sigma_s' / sigma_t, isotropic phase (g = 0, so
  sigma_s = sigma_s'), inside a ``null`` BSDF (eta = 1) or a smooth
  ``dielectric`` one (eta = 1.4), unlimited depth;
* ``exact``     -- layerlux, the default (exact) model: the tabulated
  multiple-scattering profile on 64 box functions, its exact exit shape for
  the light's entering angle, single scattering per pixel
  (:mod:`layerlux.render.material`);
* ``diffusion`` -- layerlux with ``model="diffusion"`` (the dipole, a
  Lambertian exit, no single scattering): what the renderer did before.

The specular reflection of the surface is left out of both layerlux images
(``surface_reflection=False``): Mitsuba's smooth dielectric reflects the
directional light only into its mirror direction, which a pinhole camera
never sees.  Relative error |a - b| / |b| (Euclidean norm over R, G, B) over
the lit pixels: covered in both, off the silhouette (one pixel eroded), with
pt above 2% of its 99th percentile; and by region, from the vertex
quantities interpolated per pixel: facing the light (cos > 0.5), grazing
(0 < cos < 0.3), shadow edges (lit and shadowed vertices within 2 mm) and
thin parts (a surface facing the other way within 5 mm behind).

Mitsuba is a development tool here, not a dependency (pip install mitsuba).
Its llvm_ad_rgb variant needs LLVM >= 16: with Mesa's LLVM 15 (this machine's
default libLLVM) drjit aborts with "LLVM ERROR: Cannot select: fminimum".  One
way: ``apt-get download libllvm19 && dpkg -x libllvm19*.deb /tmp/llvm19`` and
``DRJIT_LIBLLVM_PATH=/tmp/llvm19/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1``.
Without DRJIT_LIBLLVM_PATH the script uses scalar_rgb (slower).  Run by hand:

    DRJIT_LIBLLVM_PATH=... .venv/bin/python benchmarks/render_vs_mitsuba.py [--spp 256] [--out out/mitsuba]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from layerlux.profiles import LayerStack  # noqa: E402
from layerlux.profiles.wavelet import choose_r_max, make_basis  # noqa: E402
from layerlux.render import (  # noqa: E402
    Camera,
    DirectionalLight,
    Lighting,
    Renderer,
    create_context,
    load_mesh,
    precompute,
    tonemap,
    write_exr,
    write_png,
)

REPO = Path(__file__).resolve().parents[1]
LIGHT_DIR = np.array([0.3, -0.8, -0.5])
REGIONS = ("all lit", "cos(light) > 0.5", "grazing, cos < 0.3", "shadow edges", "thin parts")


def _write_ply(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    head = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", 3)])
    faces["n"], faces["i"] = 3, f
    with open(path, "wb") as fh:
        fh.write(head.encode())
        fh.write(np.asarray(v, "<f4").tobytes())
        fh.write(faces.tobytes())


def path_trace(ply: Path, layer, camera: Camera, size, spp: int, eta: float, seed: int = 0) -> np.ndarray:
    import mitsuba as mi

    variant = "llvm_ad_rgb" if os.environ.get("DRJIT_LIBLLVM_PATH") else "scalar_rgb"
    mi.set_variant(variant)
    sigma_t = layer.sigma_a + layer.sigma_s_prime
    top = float(sigma_t.max())  # an RGB value must lie in [0, 1]: the scale carries the magnitude
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": -1, "rr_depth": 1000},
        "sensor": {
            "type": "perspective", "fov": camera.fov_deg, "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=camera.origin.tolist(), target=camera.target.tolist(),
                                                       up=camera.up.tolist()),
            "film": {"type": "hdrfilm", "width": size[0], "height": size[1], "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp},
        },
        "light": {"type": "directional", "direction": LIGHT_DIR.tolist(), "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}},
        "shape": {
            "type": "ply", "filename": str(ply),
            "bsdf": {"type": "null"} if eta == 1.0 else {"type": "dielectric", "int_ior": eta, "ext_ior": 1.0},
            "interior": {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": (sigma_t / top).tolist()},
                         "albedo": {"type": "rgb", "value": (layer.sigma_s_prime / sigma_t).tolist()},
                         "phase": {"type": "isotropic"}, "scale": top},
        },
    })  # fmt: skip
    img = np.array(mi.render(scene, seed=seed), dtype=np.float32)
    return img[..., :3], variant


def lit_mask(alpha: np.ndarray, pt: np.ndarray) -> np.ndarray:
    cov = alpha > 0
    inner = cov.copy()
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        inner &= np.roll(cov, (dy, dx), axis=(0, 1))
    lum = pt.mean(axis=-1)
    return inner & (lum > 0.02 * np.percentile(lum[cov], 99))


def block_error(a: np.ndarray, b: np.ndarray, mask: np.ndarray, k: int = 4) -> float:
    """Mean relative error of k x k block means over the blocks wholly inside ``mask``: the path tracer's noise
    divided by about k, the model's error at k-pixel resolution kept."""
    h, w = mask.shape[0] // k * k, mask.shape[1] // k * k

    def blocks(x):
        return x[:h, :w].reshape(h // k, k, w // k, k, -1).mean(axis=(1, 3))

    full = mask[:h, :w].reshape(h // k, k, w // k, k).all(axis=(1, 3))
    if full.sum() < 5:
        return float("nan")
    A, B = blocks(a)[full], blocks(b)[full]
    return float(np.mean(np.linalg.norm(A - B, axis=-1) / np.maximum(np.linalg.norm(B, axis=-1), 1e-30)))


def stats(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[float, float, float]:
    # per pixel: |a - b| / |b| with |.| the Euclidean norm over R, G, B (a dim channel's noise
    # does not blow up the ratio)
    rel = np.linalg.norm(a[mask] - b[mask], axis=-1) / np.maximum(np.linalg.norm(b[mask], axis=-1), 1e-30)
    bias = float(np.mean(a[mask]) / np.mean(b[mask]) - 1.0)
    return float(np.mean(rel)), float(np.percentile(rel, 95)), bias


def vertex_regions(mesh, visibility: np.ndarray) -> np.ndarray:
    """Per vertex (n, 3): cos of the light, shadow-edge flag, thin-part flag (0/1 floats)."""
    from scipy.spatial import cKDTree

    toward = -LIGHT_DIR / np.linalg.norm(LIGHT_DIR)
    cos = mesh.normals @ toward
    lit = (visibility[:, 0] > 0.5) & (cos > 0)
    tree = cKDTree(mesh.positions_mm)
    edge = np.zeros(mesh.n_vertices)
    thin = np.zeros(mesh.n_vertices)
    for i, nb in enumerate(tree.query_ball_point(mesh.positions_mm, 5.0)):
        nb = np.asarray(nb)
        near = nb[np.linalg.norm(mesh.positions_mm[nb] - mesh.positions_mm[i], axis=1) <= 2.0]
        edge[i] = float(lit[near].any() and (~lit[near]).any())
        behind = (mesh.positions_mm[nb] - mesh.positions_mm[i]) @ mesh.normals[i] < -0.5
        opposite = mesh.normals[nb] @ mesh.normals[i] < -0.3
        thin[i] = float(np.any(behind & opposite))
    return np.stack([cos, edge, thin], axis=1)


def region_masks(lit: np.ndarray, per_pixel: np.ndarray) -> dict:
    cos, edge, thin = per_pixel[..., 0], per_pixel[..., 1], per_pixel[..., 2]
    return {
        "all lit": lit,
        "cos(light) > 0.5": lit & (cos > 0.5) & (edge < 0.01),
        "grazing, cos < 0.3": lit & (cos > 0) & (cos < 0.3),
        "shadow edges": lit & (edge > 0.5),
        "thin parts": lit & (thin > 0.5),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--size", type=int, nargs=2, default=(160, 120))
    ap.add_argument("--edge-mm", type=float, default=1.0)
    ap.add_argument("--meshes", nargs="+", default=["bunny", "cow"])
    ap.add_argument("--materials", nargs="+", default=["skin1", "wholemilk"])
    # eta > 1 (a smooth "dielectric" in Mitsuba) is accepted, but Mitsuba's volpath cannot connect a scattering
    # event to a directional light through a smooth dielectric: such images come back black (measured)
    ap.add_argument("--etas", type=float, nargs="+", default=[1.0])
    ap.add_argument("--single", choices=("traced", "flat"), default="traced", help="the renderer's single scattering")
    ap.add_argument("--out", default=str(REPO / "out" / "mitsuba"))
    a = ap.parse_args()
    import pymeshlab

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    sources = {"bunny": REPO / "sample_data" / "bunny.ply",
               "cow": Path(pymeshlab.__file__).parent / "tests" / "sample_meshes" / "cow.obj"}  # fmt: skip
    size = tuple(a.size)
    light = Lighting((DirectionalLight(LIGHT_DIR, 1.0),))
    print(f"# {machine()}")
    print(f"{size[0]}x{size[1]} pixels, {a.spp} spp; light travelling {LIGHT_DIR.tolist()}; single scattering {a.single}")
    ctx = create_context()
    summary = []
    for mesh_name in a.meshes:
        mesh = load_mesh(sources[mesh_name], size_mm=50, edge_mm=a.edge_mm)
        ply = out / f"{mesh_name}50.ply"
        _write_ply(ply, mesh.positions_mm, mesh.faces)
        camera = Camera(mesh.center_mm + np.array([40.0, 30.0, 150.0]), mesh.center_mm, (0.0, 1.0, 0.0), 28.0)
        print(f"\n# {mesh_name} 50 mm, {mesh.n_vertices} vertices (edge {mesh.mean_edge_mm:.2f} mm)")
        for eta in a.etas:
            for name in a.materials:
                layer = LayerStack.preset(name).layers[0].replace(eta=eta)
                stack = LayerStack((layer,))
                basis = make_basis("box", choose_r_max(stack, 0.999, mesh.diameter_mm), 64)
                t = time.perf_counter()
                tr = precompute(mesh, light, basis.edges_mm, eta=eta, ctx=ctx)
                t_pre = time.perf_counter() - t
                with Renderer(mesh, tr, light, size=size, camera=camera, ctx=ctx, surface_reflection=False,
                              single_scattering=a.single) as r:
                    r.set_material(stack, basis)
                    used = r.terms.model
                    exact_img = r.render()
                    r.set_material(stack, basis, model="diffusion")
                    diff_img = r.render()
                    r.set_vertex_radiance(vertex_regions(mesh, np.asarray(tr.visibility)), eta=1.0)
                    per_pixel = r.render()[..., :3]
                t = time.perf_counter()
                pt, variant = path_trace(ply, layer, camera, size, a.spp, eta)
                t_pt = time.perf_counter() - t
                # a second, independent render: its difference from the first, over sqrt(2), is the
                # reference's own per-pixel noise, the floor under any per-pixel comparison
                pt2, _ = path_trace(ply, layer, camera, size, a.spp, eta, seed=1)
                alpha = exact_img[..., 3]
                pt_cov = pt.mean(-1) > 0
                if np.mean(pt_cov != (alpha > 0)) > np.mean(pt_cov[:, ::-1] != (alpha > 0)):
                    pt, pt2 = pt[:, ::-1], pt2[:, ::-1]  # Mitsuba's image x runs the other way
                masks = region_masks(lit_mask(alpha, pt), per_pixel)
                print(f"\n## {mesh_name}, {name}, eta = {eta:g} (r_max {basis.r_max_mm:.1f} mm, {used})")
                print(f"times: precompute {t_pre:.1f} s, Mitsuba {variant} {t_pt:.0f} s")
                print("| region | pixels | exact: mean rel. error | 95th pct | bias | 4x4 blocks | diffusion: mean rel. "
                      "error | bias | 4x4 blocks | reference noise | 4x4 blocks |")
                print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
                for region in REGIONS:
                    m = masks[region]
                    if m.sum() < 20:
                        print(f"| {region} | {int(m.sum())} |" + " - |" * 9)
                        continue
                    me, pe, be = stats(exact_img[..., :3], pt, m)
                    md, _, bd = stats(diff_img[..., :3], pt, m)
                    noise = stats(pt2, pt, m)[0] / np.sqrt(2.0)
                    ke, kd = block_error(exact_img[..., :3], pt, m), block_error(diff_img[..., :3], pt, m)
                    kn = block_error(pt2, pt, m) / np.sqrt(2.0)
                    print(f"| {region} | {int(m.sum())} | {100 * me:.1f}% | {100 * pe:.1f}% | {100 * be:+.1f}% | "
                          f"{100 * ke:.1f}% | {100 * md:.1f}% | {100 * bd:+.1f}% | {100 * kd:.1f}% | {100 * noise:.1f}% | "
                          f"{100 * kn:.1f}% |")  # fmt: skip
                    if region in ("all lit", "cos(light) > 0.5"):
                        summary.append((mesh_name, name, eta, region, me, md, noise, ke, kd, kn))
                tag = f"{mesh_name}_{name}_eta{eta:g}"
                for label, img in (("pt", pt), ("exact", exact_img[..., :3]), ("diffusion", diff_img[..., :3])):
                    write_exr(out / f"{tag}_{label}.exr", img)
                exposure = tonemap(np.concatenate([pt, np.ones_like(pt[..., :1])], -1))[1]
                strip = np.concatenate([pt, exact_img[..., :3], diff_img[..., :3]], axis=1)
                write_png(out / f"{tag}_pt_exact_diffusion.png", tonemap(strip, exposure=exposure)[0])
    ctx.release()
    print("\n## summary: mean relative error in lit pixels (exact / diffusion)")
    print("| mesh | material | eta | region | exact | diffusion | reference noise | exact, 4x4 blocks | diffusion, "
          "4x4 | noise, 4x4 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for mesh_name, name, eta, region, me, md, noise, ke, kd, kn in summary:
        print(f"| {mesh_name} | {name} | {eta:g} | {region} | {100 * me:.1f}% | {100 * md:.1f}% | {100 * noise:.1f}% | "
              f"{100 * ke:.1f}% | {100 * kd:.1f}% | {100 * kn:.1f}% |")


if __name__ == "__main__":
    main()
