"""The layered exact model as a camera sees it: split half-spaces against the tables, per view and radius.

A coat of 1 mm over a base with the same coefficients is a half-space, so the
layered Monte Carlo (its own histories: on the normal and in a cone the
collision estimator's records, at 30 degrees the exits counted in the
camera's window) and the tabulated half-space (another simulation and code:
its collision estimator near the beam, the radiance rebuilt from angular
moments elsewhere) must agree.  This compares Q = pi L / P towards a camera
at view 0 and 30 degrees and over the cone [0, 15] degrees, at the radii a measurement uses:
0.1 transport mean free paths out to where the tables' Q has fallen 10^4-fold,
for seeds 0-2 of the layered model at its default packets (what a user gets);
the seeds' spread is its noise.

    .venv/bin/python benchmarks/layered_camera.py [--packets N] [--out FILE]

About 2-3 minutes on this machine at the default packets.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from layerlux.profiles import Layer, LayerStack, layered_mc, radiance  # noqa: E402

HERE = Path(__file__).resolve().parent
#: (sigma_a, sigma_s', eta, g) of the split half-spaces
CASES = [(0.02, 1.0, 1.4, 0.0), (0.05, 2.0, 1.3, 0.8), (0.1, 1.0, 1.0, 0.5), (0.3, 1.0, 1.5, 0.0), (0.005, 1.0, 1.4, 0.5)]
#: cameras: (view degrees, cone degrees); a cone is the camera's aperture about the normal (a synthetic capture's
#: exit bin)
VIEWS = ((0.0, 0.0), (30.0, 0.0), (0.0, 15.0))
SEEDS = (0, 1, 2)
#: radius bands (transport mean free paths) whose mean ratio is reported
BANDS = ((0.1, 0.3), (0.3, 1.0), (1.0, 3.0), (3.0, 10.0), (10.0, 100.0))


def compare(case, view: float, packets: int | None, cone: float = 0.0):
    """(x in mfp, ratios (seeds, n)) of the split stack's Q to the tables' at ``view`` (or over the cone)."""
    sa, ssp, eta, g = case
    base = Layer(sa, ssp, eta, math.inf, g=g)
    split = LayerStack((base.replace(thickness=1.0), base))
    mfp = 1.0 / (sa + ssp)
    x = np.geomspace(0.1, 100.0, 150)
    q_tab = radiance(LayerStack((base,)), x * mfp, view_deg=view, cone_deg=cone, model="exact")[0]
    end = np.nonzero(q_tab < 1e-4 * q_tab[0])[0]
    n = int(end[0]) if end.size else x.size
    ratios = []
    for seed in SEEDS:
        layered_mc.CACHE.clear()  # each seed simulated afresh
        q = radiance(split, x[:n] * mfp, view_deg=view, cone_deg=cone, model="exact", seed=seed, packets=packets)[0]
        ratios.append(q / q_tab[:n])
    return x[:n], np.array(ratios)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=None, help="packets per channel (default: the model's)")
    ap.add_argument("--out", default=str(HERE / "reports" / "exact" / "layered_camera.md"))
    args = ap.parse_args(argv)
    t0 = time.time()
    packets = args.packets or layered_mc.DEFAULT_PACKETS
    lines = ["# The layered exact model as a camera sees it: split half-spaces against the tables", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             f"`benchmarks/layered_camera.py`, {packets:.3g} packets per channel, seeds {list(SEEDS)}.", "",
             "Each case: a half-space as a 1 mm coat over a base of the same coefficients (the layered Monte Carlo) "
             "against the tabulated half-space, Q at the camera's angle, 150 radii from 0.1 transport mean free "
             "paths to where the tables' Q has fallen 10^4-fold. |ratio - 1| over all radii and seeds; band means "
             "of the ratio (their spread over seeds and radii in brackets).", ""]  # fmt: skip
    for view, cone in VIEWS:
        lines += [f"## View {view:g} degrees" if cone == 0 else f"## Cone [0, {cone:g}] degrees", "",
                  "| sigma_a, sigma_s' (mm^-1), eta, g | median | 95th pct | worst | "
                  + " | ".join(f"{lo:g}-{hi:g} mfp" for lo, hi in BANDS) + " |",
                  "| --- | --- | --- | --- | " + " | ".join("---" for _ in BANDS) + " |"]  # fmt: skip
        pooled = []
        for case in CASES:
            x, rat = compare(case, view, args.packets, cone)
            d = np.abs(rat - 1.0).ravel()
            pooled.append(d)
            cells = []
            for lo, hi in BANDS:
                m = (x >= lo) & (x < hi)
                cells.append(f"{np.mean(rat[:, m]):.3f} ({np.std(rat[:, m]):.3f})" if m.any() else "-")
            lines.append(f"| {case[0]:g}, {case[1]:g}, {case[2]:g}, {case[3]:g} | {100 * np.median(d):.2f} % | "
                         f"{100 * np.percentile(d, 95):.2f} % | {100 * d.max():.2f} % | " + " | ".join(cells) + " |")  # fmt: skip
            print(lines[-1], flush=True)
        a = np.concatenate(pooled)
        lines += ["", f"All: {a.size} values, median {100 * np.median(a):.2f} %, 95th percentile "
                  f"{100 * np.percentile(a, 95):.2f} %, worst {100 * a.max():.2f} %.", ""]  # fmt: skip
    lines.append(f"Report made in {time.time() - t0:.0f} s.")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
