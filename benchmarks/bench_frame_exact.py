"""Edit -> finished frame with the exact terms, against the diffusion model's frame measured in the same run.

The scene of ``bench_frame.py`` (the ~106k-vertex bunny, 156 mm, 0.8 mm
edges, one directional light, 64 box functions, 800x600, llvmpipe; the
transports from the cache), and an edit on every frame (the bottom layer's
or the half-space's sigma_a at 1 to 1.3 times its value, never the same
twice).  Rows, per material (skin1 as a half-space: the tables; the two-layer
sample: the layered Monte Carlo, reweighted per edit):

* ``diffusion``        -- ``model="diffusion"``: today's frame, the baseline;
* ``exact, flat``      -- the exact terms, single scattering in closed form per pixel;
* ``exact, traced``    -- the exact terms, single scattering marched through the light's depth map (the default);

and each of them with the default display mesh.  Reported: the median of 9
frames and its ratio to the diffusion frame of the same material and mesh.
Run by hand:

    .venv/bin/python benchmarks/bench_frame_exact.py [--edge-mm 0.8] [--cache DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, median_time  # noqa: E402

from layerlux.profiles import LayerStack  # noqa: E402
from layerlux.profiles.wavelet import choose_r_max, make_basis  # noqa: E402
from layerlux.render import (  # noqa: E402
    DirectionalLight,
    Lighting,
    Renderer,
    create_context,
    default_cache_dir,
    default_display_faces,
    display_mesh,
    load_mesh,
    load_or_precompute,
)

REPO = Path(__file__).resolve().parents[1]


def med(fn, repeat: int = 9) -> float:
    return 1e3 * median_time(fn, repeat=repeat)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size-mm", type=float, default=156.0)
    ap.add_argument("--edge-mm", type=float, default=0.8)
    ap.add_argument("--cache", default=str(default_cache_dir()), help="transport cache directory")
    a = ap.parse_args()
    two = LayerStack.from_json(REPO / "sample_data" / "two_layer.json")
    mesh = load_mesh(REPO / "sample_data" / "bunny.ply", size_mm=a.size_mm, edge_mm=a.edge_mm)
    basis = make_basis("box", choose_r_max(two, 0.999, mesh.diameter_mm), 64)
    light = Lighting((DirectionalLight([0.216, -0.713, -0.667], 1.0),))
    ctx = create_context()
    transport, _ = load_or_precompute(mesh, light, basis.edges_mm, eta=two.layers[0].eta, ctx=ctx, cache=a.cache)
    size = (800, 600)
    disp = display_mesh(mesh, default_display_faces(size))
    print(f"# {machine()}; {ctx.info['GL_RENDERER']}; load average {os.getloadavg()[0]:.2f}")
    print(f"bunny {mesh.n_vertices} vertices / {mesh.n_faces} triangles (display mesh {disp.n_faces}), "
          f"{size[0]}x{size[1]}, 64 box functions")  # fmt: skip
    skin = LayerStack.preset("skin1").layers[0].replace(eta=two.layers[0].eta)
    materials = {"skin1 half-space": LayerStack((skin,)), "two-layer sample": two}
    print("| material | mesh drawn | model | single scattering | terms used | edit -> frame ms (median of 9) | ratio "
          "to diffusion |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label, stack in materials.items():
        k = [0]

        def next_stack(stack=stack):
            k[0] += 1
            f = 1.0 + 0.3 * ((k[0] * 0.6180339887) % 1.0)
            *top, bottom = stack.layers
            return LayerStack((*top, bottom.replace(sigma_a=bottom.sigma_a * f)))

        for drawn, dm in (("full", None), ("display", disp)):
            base = None
            for model, single in (("diffusion", "flat"), ("auto", "flat"), ("auto", "traced")):
                with Renderer(mesh, transport, light, size=size, display=dm, single_scattering=single, ctx=ctx) as rd:
                    rd.set_material(stack, basis, model=model)  # first use: the Monte Carlo of a new geometry
                    rd.draw()
                    t = med(lambda: (rd.set_material(next_stack(), basis, model=model), rd.draw()))
                    used = rd.terms.model
                base = t if base is None else base
                name = "diffusion" if model == "diffusion" else "exact"
                print(f"| {label} | {drawn} | {name} | {single if model != 'diffusion' else '-'} | {used} | {t:.1f} | "
                      f"{t / base:.2f} |")  # fmt: skip
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    ctx.release()


if __name__ == "__main__":
    main()
