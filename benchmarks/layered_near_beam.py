"""The layered exact model near the beam: a half-space split into two identical layers, against the tables.

A coat of 1 transport mean free path over a base with the same coefficients
is a half-space; the layered Monte Carlo model (its own histories, the
camera's window of exit directions counted directly) and the tabulated
half-space (another simulation, its radiance rebuilt from angular moments)
must agree.  The earlier layered model (exit angles rebuilt from moments)
was 5-12 % below the tables at 0.03-0.15 mfp seen along the normal.  This
compares ring averages (weight r dr) from the beam out to 2 mfp, in exit
cones of 15 and 30 degrees, for two seeds of the layered model; the seeds'
difference is the measure of its noise.

    .venv/bin/python benchmarks/layered_near_beam.py [--packets 1000000] [--out FILE]

About 3 minutes on 2 cores at the default packets.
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

from layerlux.profiles import Layer, LayerStack, radiance  # noqa: E402

HERE = Path(__file__).resolve().parent
#: (sigma_a, sigma_s', eta, g) of the split half-spaces (sigma_t' = 1.01-1.1 mm^-1: radii in mm are ~mfp)
CASES = [(0.01, 1.0, 1.4, 0.0), (0.1, 1.0, 1.3, 0.0), (0.02, 1.0, 1.4, 0.5)]
#: ring edges, mm (about transport mean free paths here)
EDGES = np.array([0.0, 0.03, 0.06, 0.1, 0.15, 0.25, 0.4, 0.7, 1.0, 2.0])
CONES = (15.0, 30.0)
SEEDS = (0, 1)


def ring_means(stack, cone, **kw):
    """Q averaged over each ring of EDGES with the weight r dr (the first ring on a geometric grid)."""
    out = []
    for a, b in zip(EDGES[:-1], EDGES[1:]):
        rs = np.linspace(a, b, 41)[1:] if a > 0 else np.geomspace(1e-5 * b, b, 60)
        q = radiance(stack, rs, cone_deg=cone, model="exact", **kw)[0]
        out.append(np.trapezoid(q * rs, rs) / np.trapezoid(rs, rs))
    return np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=1_000_000)
    ap.add_argument("--out", default=str(HERE / "reports" / "exact" / "layered_near_beam.md"))
    args = ap.parse_args(argv)
    t0 = time.time()
    lines = ["# The layered exact model near the beam: a split half-space against the tables", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             f"`benchmarks/layered_near_beam.py --packets {args.packets}`.", "",
             "Each row: a half-space as a 1 mm coat over a base of the same coefficients (the layered Monte Carlo, "
             f"{args.packets:.3g} packets, seeds {', '.join(map(str, SEEDS))}) divided by the tabulated half-space; "
             "ring averages of Q = pi L / P in the exit cone, weight r dr. |seed 0 - seed 1| is the noise scale.", "",
             "| sigma_a, sigma_s', eta, g | cone | seed | " + " | ".join(f"{a:g}-{b:g}" for a, b in zip(EDGES[:-1], EDGES[1:])) + " |",
             "| --- | --- | --- | " + " | ".join("---" for _ in EDGES[1:]) + " |"]  # fmt: skip
    near, all_dev = [], []
    for sa, ssp, eta, g in CASES:
        hs = LayerStack((Layer(sa, ssp, eta, math.inf, g=g),))
        two = LayerStack((Layer(sa, ssp, eta, 1.0, g=g), Layer(sa, ssp, eta, math.inf, g=g)))
        for cone in CONES:
            ref = ring_means(hs, cone)
            for s in SEEDS:
                ratio = ring_means(two, cone, packets=args.packets, seed=s) / ref
                near.extend(ratio[:4].tolist())
                all_dev.extend(np.abs(ratio - 1.0).tolist())
                lines.append(f"| {sa:g}, {ssp:g}, {eta:g}, {g:g} | {cone:g} | {s} | "
                             + " | ".join(f"{v:.3f}" for v in ratio) + " |")  # fmt: skip
                print(lines[-1], flush=True)
    near = np.array(near)
    lines += ["", f"Rings inside 0.15 mm (0.15-0.17 mfp): mean ratio {near.mean():.3f}, range {near.min():.3f}-"
              f"{near.max():.3f} over {near.size} (case, cone, seed, ring) values; all rings: median |ratio - 1| "
              f"{100 * np.median(all_dev):.2f} %, worst {100 * np.max(all_dev):.2f} %.", "",
              f"Report made in {time.time() - t0:.0f} s."]  # fmt: skip
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-3:]))


if __name__ == "__main__":
    main()
