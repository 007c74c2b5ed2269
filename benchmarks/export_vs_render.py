"""Mitsuba 3 renders of exported scenes against `layerlux render` of the same scene.

For each material, a sphere (10 mm radius by default; an icosphere, 10k vertices) is exported with
`layerlux export --to mitsuba` (rough dielectric boundary of the material's
index, roughness 0.3, the render's default light and camera) and rendered by
Mitsuba's volumetric path tracer twice with different seeds (the second gives
the reference's own noise); `layerlux render` draws the same camera and
light.  Reported per material: the ratio of the mean radiance over the lit
pixels (ours / Mitsuba) per channel, and the mean relative error per pixel and
on 4x4-pixel blocks, each beside the same error between the two Mitsuba seeds.

This is the first reference with an index mismatch (eta 1.3-1.5): Mitsuba's
volpath cannot reach a directional light through a smooth dielectric, so the
earlier comparison (render_vs_mitsuba.py) is index-matched; the exported
boundary is rough, as the render's is.

    .venv/bin/python benchmarks/export_vs_render.py [--size 64x48] [--spp 2048]

``--light environment`` (a uniform environment through a smooth boundary: no microfacet energy loss
in the reference) is not yet a fair test of the render: under the exact model `layerlux render` draws
an environment without its single scattering (one environment pixel standing for a directional light
draws 0.64 / 0.54 / 0.42 of that light's picture, skin1 at eta 1); its first run gave ours/Mitsuba
0.67 / 0.65 / 0.63 on skin1.

Needs mitsuba (a test dependency); its LLVM variant when DRJIT_LIBLLVM_PATH
names Debian's libLLVM, else the (slower) scalar variant.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import machine  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MATERIALS = {
    "skin1 (eta 1.3)": ["--preset", "skin1"],
    "wholemilk (eta 1.3)": ["--preset", "wholemilk"],
    "coated skin, two_layer.json (eta 1.5 over 1.3)": [str(REPO / "sample_data" / "two_layer.json")],
}


def _cli(*args) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "layerlux", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"layerlux {args[0]} failed: {out.stderr.strip().splitlines()[-1]}")
    return out


def _blocks(x: np.ndarray, k: int = 4) -> np.ndarray:
    h, w = (x.shape[0] // k) * k, (x.shape[1] // k) * k
    return x[:h, :w].reshape(h // k, k, w // k, k, -1).sum(axis=(1, 3))


def _errors(a: np.ndarray, b: np.ndarray, lit: np.ndarray) -> tuple[float, float]:
    """Mean relative error of the summed RGB over lit pixels, and over 4x4 blocks that are wholly lit."""
    sa, sb = a[..., :3].sum(-1), b[..., :3].sum(-1)
    px = float(np.abs(sa - sb)[lit].sum() / sb[lit].sum())
    ba, bb, bl = _blocks(sa[..., None])[..., 0], _blocks(sb[..., None])[..., 0], _blocks(lit[..., None].astype(float))[..., 0]
    full = bl == 16
    blk = float(np.abs(ba - bb)[full].sum() / bb[full].sum())
    return px, blk


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="64x48")
    ap.add_argument("--spp", type=int, default=2048)
    ap.add_argument("--radius-mm", type=float, default=10.0, help="the sphere's radius (default 10)")
    ap.add_argument("--only", help="materials whose label contains this")
    ap.add_argument("--report", default="export_vs_render.md", help="report name under benchmarks/reports/")
    ap.add_argument("--roughness", type=float, default=0.3,
                    help="GGX roughness of the boundary in both renderers (directional light; default 0.3, the "
                         "render's; lower loses less energy in Mitsuba's single-scattering microfacet model)")
    ap.add_argument("--light", choices=("directional", "environment"), default="directional",
                    help="the render's default directional light through the rough (GGX 0.3) boundary, or a "
                         "uniform environment of radiance 1 through a smooth boundary (no microfacet energy loss "
                         "in the reference)")  # fmt: skip
    args = ap.parse_args()
    import mitsuba as mi

    variant = "llvm_ad_rgb" if os.environ.get("DRJIT_LIBLLVM_PATH") else "scalar_rgb"
    mi.set_variant(variant)
    from layerlux.render.export import write_ply
    from layerlux.render.mesh import icosphere
    from layerlux.render.renderer import read_exr

    work = Path(tempfile.mkdtemp(prefix="export_vs_render."))
    sphere = work / "sphere.ply"
    write_ply(sphere, icosphere(5, args.radius_mm))
    light: list[str] = []
    if args.light == "environment":
        import OpenEXR

        env = work / "uniform.exr"
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                     {"RGB": np.ones((32, 64, 3), np.float32)}).write(str(env))  # fmt: skip
        light = ["--env", str(env)]
    rows = []
    t_all = time.perf_counter()
    for label, material in MATERIALS.items():
        if args.only and args.only not in label:
            continue
        out = work / "scene"
        shutil.rmtree(out, ignore_errors=True)
        rough = ["--roughness", "0" if args.light == "environment" else repr(args.roughness)]
        _cli("export", *material, "--to", "mitsuba", "--out", str(out), "--mesh", str(sphere), "--size", args.size,
             "--spp", str(args.spp), *light, *rough)  # fmt: skip
        refs = []
        t0 = time.perf_counter()
        for seed in (0, 1):
            scene = mi.load_file(str(out / "scene.xml"))
            refs.append(np.array(mi.render(scene, seed=seed)))
        t_mi = (time.perf_counter() - t0) / 2
        mat_args = ["--preset", material[1]] if material[0] == "--preset" else ["--material", material[0]]
        _cli("render", str(sphere), *mat_args, "--out", str(work / "ours.exr"), "--size", args.size, "--no-cache",
             "--remesh", "none", *light, "--roughness", repr(max(args.roughness, 1e-3)))  # fmt: skip
        ours = read_exr(work / "ours.exr")
        ref = 0.5 * (refs[0] + refs[1])
        lum = ref[..., :3].mean(-1)
        covered = ours[..., 3] > 0.99
        lit = covered & (lum > 0.05 * np.percentile(lum[covered], 99))
        ratio = ours[..., :3][lit].mean(0) / ref[..., :3][lit].mean(0)
        px, blk = _errors(ours, ref, lit)
        # the reference's noise: one seed against the other, scaled to their mean (1/sqrt(2) of the difference)
        npx, nblk = (e / np.sqrt(2) for e in _errors(refs[0], refs[1], lit))
        rows.append((label, ratio, px, blk, npx, nblk, int(lit.sum()), t_mi))
        print(f"{label}: ours/Mitsuba {np.round(ratio, 3)}, per pixel {100 * px:.1f}% (noise {100 * npx:.1f}%), "
              f"4x4 blocks {100 * blk:.1f}% (noise {100 * nblk:.1f}%)", flush=True)  # fmt: skip
    total = time.perf_counter() - t_all
    lines = [
        "# Exported scenes in Mitsuba 3 against `layerlux render`",
        "",
        f"`.venv/bin/python benchmarks/export_vs_render.py --size {args.size} --spp {args.spp} --radius-mm "
        f"{args.radius_mm:g} --roughness {args.roughness:g} --light {args.light}{' --only ' + repr(args.only) if args.only else ''}`; {machine()}; "
        f"Mitsuba {mi.__version__} `{variant}`, {total:.0f} s in all.",
        "",
        f"An icosphere of radius {args.radius_mm:g} mm (10,242 vertices), the render's default camera; "
        + (f"the render's default directional light (1 W/mm^2) and a rough dielectric boundary (GGX {args.roughness:g}) of the "
           "material's index in both (Mitsuba's rough dielectric is a single-scattering microfacet model that "
           "loses energy at every internal reflection: 13-20% of the light of skin1 and wholemilk against a "
           "smooth boundary on a flat sample); "
           if args.light == "directional" else
           "a uniform environment of radiance 1 W sr^-1 mm^-2 and a smooth dielectric boundary in Mitsuba "
           "(ours: the same environment, its 256 sampled directions, the GGX 0.3 highlight); ")
        + "Mitsuba renders the file "
        "`layerlux export --to mitsuba` wrote, twice (seeds 0 and 1); `layerlux render` uses its defaults "
        "(exact model, traced single scattering). Errors are the mean |ours - Mitsuba| / Mitsuba of the summed "
        "RGB over the lit pixels (above 5% of the 99th percentile) and over wholly lit 4x4 blocks; the noise "
        "columns are the same measure between Mitsuba's two seeds over sqrt(2).",
        "",
        "| material | ours / Mitsuba, mean (R, G, B) | per pixel | noise | 4x4 blocks | noise | lit pixels | Mitsuba s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for label, ratio, px, blk, npx, nblk, n, t in rows:
        lines.append(f"| {label} | {', '.join(f'{x:.3f}' for x in ratio)} | {100 * px:.1f}% | {100 * npx:.1f}% | "
                     f"{100 * blk:.1f}% | {100 * nblk:.1f}% | {n} | {t:.0f} |")  # fmt: skip
    report = REPO / "benchmarks" / "reports" / args.report
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {report}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
