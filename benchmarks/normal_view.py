"""The radiance on the normal near the beam: the tables' two estimates against direct counts of exits.

The camera on the normal is what `acquire` most often measures, and near the
beam (0.05-1 transport mean free paths) the exit light is peaked or
flattened about the normal.  The tables rebuild the radiance at any angle
from four angular moments; along the normal they also tally it directly (a
collision estimator, ``U``).  This compares both with the mass of the exits
that leave inside a 5- and a 10-degree cone about the normal, counted one by
one in a separate simulation (the layered Monte Carlo's recorder run on the
half-space itself: exits, not records or moments; multiple scattering only,
as the tables' part), in bands of radius.  The cones' own bias is their
difference; the reference's noise is the difference of its two halves (two
seeds).

    .venv/bin/python benchmarks/normal_view.py [--packets N] [--out FILE]

About 6 minutes on this machine at the default 3e6 packets a seed (2 seeds, 4 cases).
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

from layerlux.profiles import Layer, LayerStack, exact, layered_mc  # noqa: E402

HERE = Path(__file__).resolve().parent
#: (sigma_a, sigma_s', eta, g) of the half-spaces: table nodes and between them
CASES = [(0.02, 1.0, 1.4, 0.0), (0.1, 1.0, 1.0, 0.5), (0.05, 2.0, 1.3, 0.8), (0.1, 1.0, 1.5, 0.9)]
#: radius bands, transport mean free paths
BANDS = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 1.0), (1.0, 3.0), (3.0, 10.0))
CONES = (5.0, 10.0)
SEEDS = (101, 102)


def _ring(sa, ssp, eta, g, lo, hi, view_deg):
    """The tables' multiple scattering Q on the normal averaged over the ring [lo, hi] mm, weight r dr."""
    r = np.linspace(lo, hi, 201)
    q = exact.multiple(sa, ssp, eta, g, r, view_deg)
    return float(np.trapezoid(q * r, r) / np.trapezoid(r, r))


def case_rows(case, packets):
    sa, ssp, eta, g = case
    layer = Layer(sa, ssp, eta, math.inf, g=g)
    stack = LayerStack((layer,))
    mfp = 1.0 / (sa + ssp)
    ss, st = layered_mc._coefficients(stack, 0)
    wins = [(math.cos(math.radians(c)), 1.0, 2) for c in CONES]
    per_seed = []
    for seed in SEEDS:
        h = layered_mc.simulate_histories(stack, 0, packets, seed=seed)
        per_seed.append(h.reweighed(ss, st, None, wins)[0][:, layered_mc.N_MOMENTS:])
    e = h.r_edges_mm
    area = math.pi * (e[1:] ** 2 - e[:-1] ** 2)
    w_in = 1.0 - ((eta - 1.0) / (eta + 1.0)) ** 2  # the tables are per entering packet, the exits per incident
    rows = []
    for lo, hi in BANDS:
        sel = (e[:-1] >= lo * mfp * 0.9999) & (e[1:] <= hi * mfp * 1.0001)
        if not sel.any():
            continue
        r0, r1 = float(e[:-1][sel].min()), float(e[1:][sel].max())
        A = area[sel].sum()
        # pi L averaged over a cone with the cos-weighted solid angle: mass / (area sin^2 theta)
        cone = [[m[sel, k].sum() / A / (1.0 - wins[k][0] ** 2) for k in range(len(CONES))] for m in per_seed]
        ref = np.mean(cone, axis=0)  # (cones,)
        noise = abs(cone[0][1] - cone[1][1]) / 2.0 / ref[1]  # the two seeds' half difference, the 10-degree cone
        u = w_in * _ring(sa, ssp, eta, g, r0, r1, 0.0)
        moments = w_in * _ring(sa, ssp, eta, g, r0, r1, 1e-6)  # any view but 0 is rebuilt from the moments
        rows.append((r0 / mfp, r1 / mfp, u / ref[1], moments / ref[1], ref[0] / ref[1], noise))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=3_000_000, help="packets per seed of the reference")
    ap.add_argument("--out", default=str(HERE / "reports" / "exact" / "normal_view.md"))
    args = ap.parse_args(argv)
    t0 = time.time()
    lines = ["# The radiance on the normal near the beam: the tables against direct counts", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             f"`benchmarks/normal_view.py --packets {args.packets}`.", "",
             f"Reference: the exits of {len(SEEDS)} x {args.packets:.0e} packets (seeds {list(SEEDS)}) of each "
             "half-space inside a 10-degree cone about the normal, multiple scattering only, per band of radius "
             "(transport mean free paths). Ratios to it: the tables' collision estimator U (what view 0 uses), the "
             "tables' four-moment rebuild (what any other view uses, here at 1e-6 degrees), and the 5-degree "
             "cone (the cones' own bias, with their noise). Noise: half the two seeds' difference in the 10-degree "
             "cone.", "",
             "| sigma_a, sigma_s' (mm^-1), eta, g | band (mfp) | U / ref | moments / ref | 5-deg cone / ref | "
             "ref noise |", "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    dev_u, dev_m = [], []
    for case in CASES:
        for x0, x1, u, m, c5, noise in case_rows(case, args.packets):
            lines.append(f"| {', '.join(f'{v:g}' for v in case)} | {x0:.3g}-{x1:.3g} | {u:.3f} | {m:.3f} | "
                         f"{c5:.3f} | {100 * noise:.1f} % |")  # fmt: skip
            if x0 < 1.0:
                dev_u.append(abs(u - 1.0))
                dev_m.append(abs(m - 1.0))
        print(f"{case} done after {time.time() - t0:.0f} s", flush=True)
    lines += ["", f"Bands inside 1 mfp ({len(dev_u)}): |U / ref - 1| median {100 * np.median(dev_u):.2f} %, worst "
              f"{100 * np.max(dev_u):.2f} %; |moments / ref - 1| median {100 * np.median(dev_m):.2f} %, worst "
              f"{100 * np.max(dev_m):.2f} %.", "", f"Report made in {time.time() - t0:.0f} s."]  # fmt: skip
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
