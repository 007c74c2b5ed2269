"""The exact model of layered stacks (reweighted Monte Carlo histories): accuracy against independent
Monte Carlo runs, the cost of a fit evaluation, and how far a reweighting reaches.

Run by hand (about 5 minutes on 2 cores):

    .venv/bin/python benchmarks/bench_layered_exact.py --out benchmarks/reports/exact [--photons 4000000]

Writes ``layered.md`` in --out (with ``--quick``, sections 2 and 3 only, ``layered_quick.md``, so that a quick
run does not replace the accuracy section).  Sections:

1. accuracy: Q = pi L / P in the [0, 30] degree exit bin and the flux R(r) of
   six stacks (coats of 0.05-5 transport mean free paths over a base, eta
   1.0-1.6 per layer, g 0-0.9, one finite two-layer slab) against
   :func:`layerlux.profiles.montecarlo.simulate` with another seed (a separate
   kernel that tallies on the fly), on radial bins where the reference's
   standard error is under 1 %; diffusion's error on the same bins beside it;
2. cost: the first call of a stack (three simulations, RGB), and a fit
   evaluation after it (a reweighting to new coefficients), beside the
   diffusion model's radiance in the same run;
3. reach: the relative effective sample size after scaling every coefficient
   by 1 + s (below 0.3 the model simulates afresh).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, median_time  # noqa: E402

from layerlux.profiles import Layer, LayerStack, layered_mc, montecarlo, radiance, reflectance  # noqa: E402

INF = math.inf


def _cases():
    L = Layer
    return [
        ("coat 0.05 mfp, eta 1.5 / 1.3, g 0.8 / 0",
         LayerStack((L(0.02, 1.0, 1.5, 0.05, g=0.8), L(0.05, 2.0, 1.3, INF)))),
        ("coat 0.5 mfp, eta 1.4 / 1.4, g 0.5 / 0",
         LayerStack((L(0.02, 1.0, 1.4, 0.5, g=0.5), L(0.1, 1.0, 1.4, INF)))),
        ("coat 5 mfp, eta 1.3 / 1.5, g 0.9 / 0",
         LayerStack((L(0.01, 1.0, 1.3, 5.0, g=0.9), L(0.5, 2.0, 1.5, INF)))),
        ("coat 1 mfp, eta 1.0 / 1.0, g 0 / 0.7",
         LayerStack((L(0.3, 3.0, 1.0, 0.3), L(0.02, 1.0, 1.0, INF, g=0.7)))),
        ("absorbing coat (a' 0.5) 0.4 mfp, eta 1.6 / 1.2",
         LayerStack((L(1.0, 1.0, 1.6, 0.2, g=0.3), L(0.05, 1.5, 1.2, INF)))),
        ("finite two-layer slab 0.2 + 1 mm, eta 1.4 / 1.4",
         LayerStack((L(0.05, 1.0, 1.4, 0.2, g=0.5), L(0.1, 1.5, 1.4, 1.0)))),
    ]


def _bin_average(fn, edges):
    """fn(r) averaged over each annulus with weight r dr (a 32-point midpoint rule; the first on a geometric grid)."""
    out = np.empty(edges.size - 1)
    rs = np.geomspace(1e-6 * edges[1], edges[1], 400)
    out[0] = np.trapezoid(fn(rs) * rs, rs) / np.trapezoid(rs, rs)
    sub = (np.arange(32) + 0.5) / 32
    rs = (edges[1:-1, None] + np.diff(edges[1:])[:, None] * sub[None, :]).ravel()
    v = fn(rs).reshape(-1, 32)
    out[1:] = (v * rs.reshape(-1, 32)).sum(axis=1) / rs.reshape(-1, 32).sum(axis=1)
    return out


def accuracy(lines, photons, seed):
    lines += [
        f"## 1. Against the independent Monte Carlo ({photons:.3g} packets per case, seed {seed})", "",
        f"Model: `model='exact'` as shipped ({layered_mc.DEFAULT_PACKETS:.3g} packets per channel, seed 0). "
        "Bins of 0.2 transport mean free paths of the top layer, from 0.1 mfp out, where the reference's "
        "standard error is under 1 %. The reference's unscattered Fresnel echo of internal interfaces (a delta "
        "at r = 0, which MCML's convention keeps in the first bin and the model reports as specular) is taken out "
        "of its first bin.", "",
        "| stack | Q bins | Q median | Q worst | R bins | R median | R worst | diffusion Q median |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    all_q, all_r = [], []
    for name, stack in _cases():
        t0 = time.time()
        mfp = float(stack.layers[0].mfp[0])
        r_max = min(montecarlo.default_r_max(stack), 40.0 * mfp)
        n_r = max(20, int(round(r_max / (0.2 * mfp))))
        res = montecarlo.simulate(stack, photons, seed=seed, r_max_mm=r_max, n_r=n_r, n_theta=3)
        L, Le = res.radiance("R")
        qmc, qe = math.pi * L[0, :, 0], math.pi * Le[0, :, 0]
        wl = 1.0 - res.specular_reflectance[0]
        rmc, re_ = res.R[0] / wl, res.R_stderr[0] / wl
        # the reference keeps the unscattered Fresnel echo of the internal interfaces in its first bin (MCML's
        # convention); the model reports it as specular, as the top face's own reflection: take it out of both
        # the flux and the radiance of the first bin (normal exit: inside the [0, 30] degree cone)
        area0 = math.pi * res.r_edges_mm[1] ** 2
        echo = float(res.unscattered_reflectance[0])
        rmc = rmc.copy()
        qmc = qmc.copy()
        rmc[0] -= echo / wl / area0
        qmc[0] -= echo / (area0 * math.sin(math.radians(30.0)) ** 2)
        qx = _bin_average(lambda r: radiance(stack, r, cone_deg=30.0, model="exact")[0], res.r_edges_mm)
        rx = _bin_average(lambda r: reflectance(stack, r, model="exact")[0], res.r_edges_mm)
        qd = _bin_average(lambda r: radiance(stack, r, model="diffusion")[0], res.r_edges_mm)
        far = res.r_mm >= 0.1 * mfp
        okq = (qe < 0.01 * qmc) & far & (qmc > 0)
        okr = (re_ < 0.01 * rmc) & far & (rmc > 0)
        eq = np.abs(qx[okq] / qmc[okq] - 1.0)
        er = np.abs(rx[okr] / rmc[okr] - 1.0)
        ed = np.abs(qd[okq] / qmc[okq] - 1.0)
        all_q += eq.tolist()
        all_r += er.tolist()

        def pc(a, f):
            return f"{100 * f(a):.2f} %" if a.size else "-"

        lines.append(f"| {name} | {okq.sum()} | {pc(eq, np.median)} | {pc(eq, np.max)} | {okr.sum()} | "
                     f"{pc(er, np.median)} | {pc(er, np.max)} | {pc(ed, np.median)} |")  # fmt: skip
        print(f"{name}: Q {pc(eq, np.median)} / {pc(eq, np.max)}, R {pc(er, np.median)} / {pc(er, np.max)} "
              f"({time.time() - t0:.0f} s)", flush=True)  # fmt: skip
    q, r = np.array(all_q), np.array(all_r)
    lines += ["", f"All Q bins: {q.size}, median {100 * np.median(q):.2f} %, 95th percentile "
              f"{100 * np.percentile(q, 95):.2f} %, worst {100 * np.max(q):.2f} %. All R bins: {r.size}, median "
              f"{100 * np.median(r):.2f} %, 95th percentile {100 * np.percentile(r, 95):.2f} %, worst "
              f"{100 * np.max(r):.2f} %.", ""]  # fmt: skip


def cost(lines):
    coat = Layer([0.02, 0.05, 0.1], [1.0, 1.2, 1.5], 1.4, 0.3, g=0.5)
    base = Layer([0.05, 0.1, 0.3], [2.0, 2.0, 2.0], 1.3, INF)
    stack = LayerStack((coat, base))
    r = np.geomspace(1e-3, 20.0, 2048)  # about the fit's model grid
    layered_mc.CACHE.clear()
    layered_mc._compile()
    t0 = time.perf_counter()
    radiance(stack, r, cone_deg=15.0, model="exact")
    first = time.perf_counter() - t0
    sims = layered_mc.CACHE.simulations
    k = [0]

    def step():
        k[0] += 1
        f = 1.0 + 0.01 * math.sin(k[0])  # a new point each call, as a fit's trials are
        s = LayerStack((coat.replace(sigma_a=coat.sigma_a * f), base.replace(sigma_s_prime=base.sigma_s_prime / f)))
        radiance(s, r, cone_deg=15.0, model="exact")

    t_rew = median_time(step, repeat=20, warmup=2)
    assert layered_mc.CACHE.simulations == sims, "the cost section's steps should reweight, not simulate"
    t_diff = median_time(lambda: radiance(stack, r, model="diffusion"), repeat=20, warmup=2)
    lines += [
        "## 2. Cost of a fit evaluation (RGB coat over base, 2048 radii, 15 degree cone)", "",
        "| call | median | ratio to diffusion's radiance |", "| --- | --- | --- |",
        f"| first call of the stack: 3 x {layered_mc.DEFAULT_PACKETS:.3g} packets simulated | {first:.2f} s | "
        f"{first / t_diff:.0f} |",
        f"| a later evaluation at new coefficients (reweighting, target <= 0.5 s) | {1e3 * t_rew:.0f} ms | "
        f"{t_rew / t_diff:.1f} |",
        f"| diffusion radiance (`model='diffusion'`) | {1e3 * t_diff:.1f} ms | 1 |", "",
    ]  # fmt: skip


def reach(lines):
    stack = _cases()[1][1]
    h = layered_mc.simulate_histories(stack, 0, 100_000, seed=1)
    lines += ["## 3. Reach of one simulation (coat 0.5 mfp over a base, 1e5 packets)", "",
              "| every coefficient x (1 + s) | relative effective sample size |", "| --- | --- |"]  # fmt: skip
    for s in (0.02, 0.05, 0.1, 0.2, 0.5, -0.2):
        ss, st = layered_mc._coefficients(stack, 0)
        w = h.w0 * h.ratio(ss * (1 + s), st * (1 + s))
        lines.append(f"| {s:+.2f} | {h.relative_ess(w):.3f} |")
    lines += ["", f"Below {layered_mc.MIN_ESS} the model simulates afresh at the new coefficients.", ""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/reports/exact")
    ap.add_argument("--photons", type=int, default=4_000_000)
    ap.add_argument("--seed", type=int, default=4049)
    ap.add_argument("--quick", action="store_true", help="cost and reach only")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    lines = ["# The exact model of layered stacks", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             "`benchmarks/bench_layered_exact.py`.", ""]  # fmt: skip
    cost(lines)
    reach(lines)
    if not args.quick:
        accuracy(lines, args.photons, args.seed)
    lines.append(f"Report made in {time.time() - t0:.0f} s.")
    (out / ("layered_quick.md" if args.quick else "layered.md")).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
