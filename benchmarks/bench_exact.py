"""The exact half-space model: speed beside the dipole, accuracy against independent Monte Carlo runs,
the tables' interpolation error, and an accuracy map of diffusion against it.

Run by hand (several minutes on 2 cores; --quick for a short version, --speed-only for section 1):

    .venv/bin/python benchmarks/bench_exact.py --out benchmarks/reports/exact [--photons 2000000]
    [--check-run /path/to/g0.600.npz ...]

Sections of the report (``README.md`` in --out, with ``accuracy_map.png``):

1. speed: ``radiance(model="exact")`` of an RGB half-space at 4096 radii, median
   of 50 calls, beside the diffusion model's radiance and the dipole's R(r)
   measured in the same run (ratios);
2. accuracy against :func:`layerlux.profiles.montecarlo.simulate` (MCML rules,
   all-or-none Fresnel, absorption by weight: another code path than the
   tables' generator) with other seeds: Q in the [0, 15] degree exit bin, on
   radial bins of 0.05-30 transport mean free paths where the reference's
   noise is under 1 %;
3. interpolation: the tables' g interpolation (linear and quadratic) against
   direct simulations at g values between the nodes (``--check-run``, made by
   ``scripts/make_halfspace_tables.py run --g 0.125 0.375 0.6 --seed 777``), and
   the index interpolation leave-one-out at eta = 1.4;
4. the accuracy map: |diffusion / exact - 1| of Q at view 0 over reduced
   albedo x eta x radius.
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

from layerlux.profiles import Layer, LayerStack, exact, montecarlo, radiance, reflectance  # noqa: E402
from layerlux.profiles.fresnel import normal_transmittance  # noqa: E402


def _stack(ap, eta, g=0.0, ssp=1.0):
    sa = ssp * (1.0 - ap) / ap
    return LayerStack((Layer(sa, ssp, eta, math.inf, g=g, name=f"a'={ap:g} eta={eta:g} g={g:g}"),))


def _interleaved(calls: dict, rounds: int = 7, repeat: int = 15) -> dict:
    """Per call, the median over ``rounds`` rounds of each round's median of ``repeat`` calls, the calls taking
    turns round by round (so that the machine's drift, which moves single figures by tens of percent here, falls
    on all of them alike)."""
    for fn in calls.values():
        fn()
        fn()
    per = {k: [] for k in calls}
    for _ in range(rounds):
        for k, fn in calls.items():
            per[k].append(median_time(fn, repeat=repeat, warmup=1))
    return {k: float(np.median(v)) for k, v in per.items()}


def speed(lines):
    stack = LayerStack.preset("skin1")
    r = np.linspace(0.0, 20.0, 4096)
    between = LayerStack((stack.layers[0].replace(g=0.62, eta=1.37),))
    sa = np.full(3, 1e-3)  # a' 0.999: every tail node of the closure carries weight
    marble = LayerStack((Layer(sa, np.array([1.0, 1.1, 1.2]), 1.45, math.inf, g=0.35, name="a'=0.999"),))
    calls = {
        "node": lambda: radiance(stack, r, model="exact"),
        "between": lambda: radiance(between, r, model="exact"),
        "between30": lambda: radiance(between, r, view_deg=30.0, model="exact"),
        "low": lambda: radiance(marble, r, model="exact"),
        "flux": lambda: reflectance(between, r, model="exact"),
        "diffq": lambda: radiance(stack, r, model="diffusion"),
        "dipole": lambda: reflectance(stack, r, model="diffusion"),
    }
    t = _interleaved(calls)
    rows = [
        ("node", "`radiance(skin1, model='exact')` (eta 1.3, g 0: one index node, one g node)"),
        ("between", "`radiance(..., model='exact')` at eta 1.37, g 0.62 (4 index x 2 g nodes)"),
        ("between30", "the same towards a camera at 30 degrees (single scattering's line added)"),
        ("low", "a' = 0.999, eta 1.45, g 0.35 (between nodes; low absorption)"),
        ("flux", "`reflectance(..., model='exact')` at eta 1.37, g 0.62 (the flux R(r))"),
        ("diffq", "`radiance(skin1, model='diffusion')` (Kienle-Patterson exitance, one inverse QFHT)"),
        ("dipole", "`reflectance(skin1, model='diffusion')` (the dipole, in space)"),
    ]
    lines += [
        "## 1. Speed: RGB half-space at 4096 radii", "",
        "Median over 7 rounds of each round's median of 15 calls, the calls taking turns round by round.", "",
        "| call | median | ratio to the dipole's R(r) |", "| --- | --- | --- |",
    ]  # fmt: skip
    lines += [f"| {label} | {1e3 * t[k]:.3f} ms | {t[k] / t['dipole']:.2f} |" for k, label in rows]
    lines.append("")
    return t["node"]


CASES = [  # (reduced albedo, eta, g): nodes and points between them
    (0.05, 1.4, 0.0), (0.3, 1.0, 0.0), (0.7, 1.33, 0.0), (0.9, 1.4, 0.0), (0.99, 1.3, 0.0), (0.999, 1.55, 0.0),
    (0.9, 1.4, 0.5), (0.95, 1.33, 0.6), (0.99, 1.45, 0.8), (0.9, 1.3, 0.9), (0.9, 1.33, 0.35), (0.9, 1.4, 0.95),
]  # fmt: skip


def _bin_average(stack, edges, cone_deg, view_deg=0.0):
    """The exact model averaged over each annulus with weight r dr (the first, which holds the 1/r rise of
    the near-beam light, on a geometric grid; the others by a 32-point midpoint rule)."""
    out = np.empty(edges.size - 1)
    rs = np.geomspace(1e-7 * edges[1], edges[1], 600)
    q = radiance(stack, rs, cone_deg=cone_deg, view_deg=view_deg, model="exact")[0]
    out[0] = np.trapezoid(q * rs, rs) / np.trapezoid(rs, rs)
    sub = (np.arange(32) + 0.5) / 32
    rs = (edges[1:-1, None] + np.diff(edges[1:])[:, None] * sub[None, :]).ravel()
    q = radiance(stack, rs, cone_deg=cone_deg, view_deg=view_deg, model="exact")[0].reshape(-1, 32)
    out[1:] = (q * rs.reshape(-1, 32)).sum(axis=1) / rs.reshape(-1, 32).sum(axis=1)
    return out


def _reference(stack, ap, photons, seed, n_theta):
    """The independent Monte Carlo run of a case: (result, L, L_stderr) with uniform radial bins of 0.1 transport
    mean free path (sigma_t' = 1 mm^-1, so mm are mfp) out to 30 mfp or 12 diffusion lengths, n_theta exit bins."""
    st_tr = math.sqrt(3.0 * (1.0 - ap))
    r_max = min(30.0, 12.0 / max(st_tr, 1e-3))
    n_r = max(10, int(round(r_max / 0.1)))
    res = montecarlo.simulate(stack, photons, seed=seed, r_max_mm=r_max, n_r=n_r, n_theta=n_theta)
    return (res, *res.radiance("R"))


def _compared(res, qmc, qe):
    """The bins compared: from 0.05 mfp out, where the reference holds light with a standard error under 1 %."""
    return (qe < 0.01 * qmc) & (res.r_mm >= 0.05) & (qmc > 0)


def accuracy(lines, photons, seed):
    lines += [
        f"## 2. Against the independent Monte Carlo ({photons:.3g} packets per case, seed {seed})", "",
        "Q = pi L / P in the [0, 30] degree exit bin (the model averaged over the same cone); radial bins of "
        "0.1 transport mean free path from 0.05 to 30 mfp (or 12 diffusion lengths), where the reference's "
        "standard error is under 1 %.", "",
        "| a' | eta | g | bins | median abs error | worst | median, dipole read as Lambertian (T_n R_d / pi x pi) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    allerr = []
    for ap, eta, g in CASES:
        stack = _stack(ap, eta, g)
        t0 = time.time()
        res, L, Le = _reference(stack, ap, photons, seed, n_theta=3)
        qmc, qe = math.pi * L[0, :, 0], math.pi * Le[0, :, 0]
        qx = _bin_average(stack, res.r_edges_mm, 30.0)
        ok = _compared(res, qmc, qe)
        rel = np.abs(qx[ok] / qmc[ok] - 1.0)
        dip = float(normal_transmittance(eta)) * reflectance(stack, res.r_mm[ok], model="diffusion")[0]
        dip_err = np.median(np.abs(dip / qmc[ok] - 1.0)) if ok.any() else math.nan
        allerr.extend(rel.tolist())
        med = f"{100 * np.median(rel):.2f} %" if ok.any() else "-"
        worst = f"{100 * np.max(rel):.2f} %" if ok.any() else "-"
        lines.append(f"| {ap:g} | {eta:g} | {g:g} | {ok.sum()} | {med} | {worst} | {100 * dip_err:.0f} % |")
        print(f"case a'={ap} eta={eta} g={g}: {ok.sum()} bins, median {med}, worst {worst} ({time.time() - t0:.0f} s)",
              flush=True)  # fmt: skip
    a = np.array(allerr)
    if a.size:
        lines += ["", f"All bins: {a.size}, median {100 * np.median(a):.2f} %, 95th percentile "
                  f"{100 * np.percentile(a, 95):.2f} %, worst {100 * np.max(a):.2f} %.", ""]  # fmt: skip
    else:  # too few packets for any bin to reach the reference's 1% noise
        lines += ["", "All bins: none reached the reference's 1 % noise (more --photons).", ""]


#: exit-angle bins of the view section, degrees (the reference's uniform 10-degree bins that hold them)
VIEW_BINS = ((0, 10), (20, 30), (40, 50), (50, 60))


def _bin_average_view(stack, edges, lo_deg, hi_deg, nodes=4):
    """The model averaged over an exit-angle bin [lo, hi] with the projected-solid-angle weight cos sin dtheta
    (Gauss-Legendre in sin^2 theta, where that weight is uniform) and over each annulus with weight r dr."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    s2 = math.sin(math.radians(lo_deg)) ** 2 + 0.5 * (x + 1.0) * (math.sin(math.radians(hi_deg)) ** 2
                                                                  - math.sin(math.radians(lo_deg)) ** 2)  # fmt: skip
    out = 0.0
    for s2k, wk in zip(s2, w):
        view = math.degrees(math.asin(math.sqrt(s2k)))
        out = out + 0.5 * wk * _bin_average(stack, edges, 0.0, view_deg=view)
    return out


def views(lines, photons, seed):
    """Q at views 0-60 degrees against the independent Monte Carlo, 10-degree exit bins."""
    lines += [
        f"## 2b. Views 0-60 degrees against the independent Monte Carlo ({photons:.3g} packets per case, seed {seed})", "",
        "Q = pi L / P in 10-degree exit-angle bins (the model averaged over the bin with the projected-solid-angle "
        "weight, 4 Gauss nodes in sin^2 theta); radial bins of 0.1 transport mean free path from 0.05 to 30 mfp (or "
        "12 diffusion lengths), where the reference's standard error is under 1 %. Target (issue #14): median <= 2 %, "
        "worst <= 5 %.", "",
        "| a' | eta | g | " + " | ".join(f"{a}-{b} deg: bins, median, worst" for a, b in VIEW_BINS) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in VIEW_BINS) + " |",
    ]  # fmt: skip
    per_bin = {b: [] for b in VIEW_BINS}
    normal = []  # (signed error, its reference's standard error) of the 0-10 degree bin in 1-mfp annuli
    for ap, eta, g in CASES:
        stack = _stack(ap, eta, g)
        t0 = time.time()
        res, L, Le = _reference(stack, ap, photons, seed, n_theta=9)
        cells = []
        for lo, hi in VIEW_BINS:
            j = lo // 10
            qmc, qe = math.pi * L[0, :, j], math.pi * Le[0, :, j]
            qx = _bin_average_view(stack, res.r_edges_mm, lo, hi)
            ok = _compared(res, qmc, qe)
            rel = qx[ok] / qmc[ok] - 1.0
            per_bin[(lo, hi)].extend(rel.tolist())
            cells.append(f"{ok.sum()}, {100 * np.median(np.abs(rel)):.2f} %, {100 * np.max(np.abs(rel)):.2f} %"
                         if ok.any() else "0, -, -")  # fmt: skip
            if lo == 0:
                normal.extend(_merged_annuli(res, qmc, qe, qx, NORMAL_MERGE))
        lines.append(f"| {ap:g} | {eta:g} | {g:g} | " + " | ".join(cells) + " |")
        print(lines[-1], f"({time.time() - t0:.0f} s)", flush=True)
    lines.append("")
    allerr = []
    for (lo, hi), errs in per_bin.items():
        a = np.array(errs)
        allerr.extend(np.abs(a).tolist())
        if a.size:
            lines.append(f"- {lo}-{hi} degrees: {a.size} bins, median {100 * np.median(np.abs(a)):.2f} %, 95th "
                         f"percentile {100 * np.percentile(np.abs(a), 95):.2f} %, worst {100 * np.max(np.abs(a)):.2f} %; "
                         f"mean signed {100 * np.mean(a):+.2f} %")  # fmt: skip
    a = np.array(allerr)
    if a.size:
        lines += [f"- all: {a.size} bins, median {100 * np.median(a):.2f} %, 95th percentile "
                  f"{100 * np.percentile(a, 95):.2f} %, worst {100 * np.max(a):.2f} %", ""]  # fmt: skip
    if normal:
        d, s = np.array(normal).T
        w = 1.0 / s**2
        lines += [f"The 0-10 degree bin (the camera on the normal) holds too few exits per 0.1-mfp annulus for the 1 % "
                  f"cut; merged into annuli of {NORMAL_MERGE / 10:g} mfp (0.05-30 mfp), those under 1.5 % noise: "
                  f"{d.size} annuli, median |error| {100 * np.median(np.abs(d)):.2f} %, worst {100 * np.max(np.abs(d)):.2f} %, "
                  f"noise-weighted mean {100 * np.sum(w * d) / np.sum(w):+.2f} % +- {100 / math.sqrt(np.sum(w)):.2f} %.",
                  ""]  # fmt: skip


#: reference radial bins (0.1 mfp) merged into one annulus for the 0-10 degree comparison
NORMAL_MERGE = 10


def _merged_annuli(res, qmc, qe, qx, k):
    """(signed error, reference's relative standard error) of the model against the reference over annuli of k
    radial bins (from 0.05 mfp), where the merged reference's noise is under 1.5 %."""
    e = res.r_edges_mm
    area = np.pi * (e[1:] ** 2 - e[:-1] ** 2)
    out = []
    start = int(np.searchsorted(res.r_mm, 0.05))
    for i in range(start, qmc.size - k + 1, k):
        sl = slice(i, i + k)
        A = area[sl].sum()
        ref = (qmc[sl] * area[sl]).sum() / A
        err = math.sqrt(((qe[sl] * area[sl]) ** 2).sum()) / A
        if ref > 0 and err < 0.015 * ref:
            out.append(((qx[sl] * area[sl]).sum() / A / ref - 1.0, err / ref))
    return out


def _direct_vs_tables(run, ei: int, ap: float, order: int) -> np.ndarray:
    """|tables / direct - 1| per radial bin of a direct run at a g between nodes, with the tables' g
    interpolation of ``order``: flux, bins 0.05-20 transport mfp where the run's noise (its groups) is
    under 2 % and the flux within 10^4 of its peak."""
    from layerlux.profiles.halfspace_mc import count_bins

    g = run.g
    a = ap / (1.0 - g + g * ap)
    sa, ssp = 1.0 - ap, ap  # sigma_t' = 1
    # the direct run's R(r) on its own bins: mass per reduced annulus -> per unit area
    e = count_bins(run.grid.n_max(g)).astype(float)
    lo, hi = e[:-1] - 0.5, e[1:] - 0.5
    w = a ** np.sqrt(lo * hi)
    w[:15] = a ** e[:15]
    mass = run.H[ei, :, :, 0] @ w
    groups = run.H_groups_m0[:, ei] @ w
    err = groups.std(axis=0, ddof=1) / math.sqrt(groups.shape[0])
    xe = run.grid.x_edges
    c_g = (1.0 - g) / (1.0 - a * g)
    u = np.sqrt(xe[1:-2] * xe[2:-1]) / c_g  # r sigma_t'
    area = math.pi * (xe[2:-1] ** 2 - xe[1:-2] ** 2) / c_g**2
    direct = mass[1:-1] / area
    saved = exact.G_ORDER
    exact.G_ORDER = order
    try:
        ours = []
        for lo_e, hi_e in zip(xe[1:-2] / c_g, xe[2:-1] / c_g):
            rr = np.geomspace(lo_e, hi_e, 9)
            v = exact.multiple(sa, ssp, float(run.etas[ei]), g, rr, None)
            ours.append(np.trapezoid(v * rr, rr) / np.trapezoid(rr, rr))
    finally:
        exact.G_ORDER = saved
    ok = (u > 0.05) & (u < 20) & (err[1:-1] < 0.02 * mass[1:-1]) & (mass[1:-1] > 0)
    ok &= direct > 1e-4 * direct[u > 0.05].max()
    return np.abs(np.array(ours)[ok] / direct[ok] - 1.0)


def interpolation(lines, check_runs):
    from layerlux.profiles.halfspace_mc import load_run

    tab = exact.table()
    lines += ["## 3. Interpolation between the table's nodes", ""]
    if check_runs:
        runs = [load_run(p) for p in check_runs]
        lines += [
            f"Direct simulations at g between the nodes ({tab.g.tolist()}): "
            + ", ".join(f"g {r.g:g} ({r.n_packets:.3g} packets, seed {r.seed})" for r in runs)
            + ", against the tables' interpolation in g, linear (as shipped: "
            f"`exact.G_ORDER` = {exact.G_ORDER}) and quadratic; flux R(r) per radial bin, radii 0.05-20 transport "
            "mfp where the direct run's noise (8 groups) is under 2 % and the flux within 10^4 of its peak:", "",
            "| g | eta | a' | linear: median | linear: worst | quadratic: median | quadratic: worst |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]  # fmt: skip
        pooled = {1: [], 2: []}
        for run in runs:
            for ei, eta in enumerate(run.etas):
                if eta not in (1.0, 1.4, 1.6):
                    continue
                for ap in (0.5, 0.9, 0.99):
                    d = {o: _direct_vs_tables(run, ei, ap, o) for o in (1, 2)}
                    for o in d:
                        pooled[o].extend(d[o].tolist())
                    lines.append(f"| {run.g:g} | {eta:g} | {ap:g} | "
                                 + " | ".join(f"{100 * np.median(d[o]):.2f} % | {100 * np.max(d[o]):.2f} %" for o in (1, 2))
                                 + " |")  # fmt: skip
        lines += ["", "All bins: " + "; ".join(
            f"{name} median {100 * np.median(pooled[o]):.2f} %, 95th percentile {100 * np.percentile(pooled[o], 95):.2f} %, "
            f"worst {100 * np.max(pooled[o]):.2f} %" for o, name in ((1, "linear"), (2, "quadratic"))) + f" ({len(pooled[1])} bins).", ""]  # fmt: skip
    # index: leave the node 1.4 out and interpolate it from the others
    ei = int(np.argmin(np.abs(tab.etas - 1.4)))
    others = [i for i in range(tab.etas.size) if i != ei]
    lines += ["Index, leave-one-out: the node eta = 1.4 rebuilt by cubic interpolation from the other nodes "
              f"({tab.etas[others].tolist()}), flux per radial bin, g = 0, radii 0.05-20 mfp where the flux is "
              "within 10^4 of its peak:", "",
              "| a' | median abs diff | worst |", "| --- | --- | --- |"]  # fmt: skip
    from layerlux.profiles.exact import _lagrange

    idx, wts = _lagrange(tab.etas[others], 1.4, 3)
    x = tab.x_log_centres
    for ap in (0.5, 0.9, 0.99, 0.999):
        cw = tab.count_weights(0, ap)
        ref = np.log(np.maximum(tab.H[0][ei, 1:-1, :, 0] @ cw, 1e-300))
        est = sum(w * np.log(np.maximum(tab.H[0][others[i], 1:-1, :, 0] @ cw, 1e-300)) for i, w in zip(idx, wts))
        ok = (x > 0.05) & (x < 20) & (ref > np.log(1e-4) + ref[(x > 0.05)].max())
        d = np.abs(np.exp(est[ok] - ref[ok]) - 1.0)
        lines.append(f"| {ap:g} | {100 * np.median(d):.2f} % | {100 * np.max(d):.2f} % |")
    lines.append("")


def accuracy_map(lines, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    aps = np.array([0.05, 0.2, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999, 0.9999])
    etas = (1.0, 1.3, 1.5)
    u = np.geomspace(0.05, 30.0, 40)  # transport mean free paths
    fig, axes = plt.subplots(1, len(etas), figsize=(13, 4), dpi=110, sharey=True)
    lines += ["## 4. Accuracy map: diffusion (Kienle-Patterson exitance) against exact, Q at view 0", "",
              "Median |Q_diffusion / Q_exact - 1| over the radii in each band (transport mean free paths) where "
              "the exact Q is within 10^4 of its value at 0.05 mfp (beyond, '-' and blank in the plot), g = 0.", "",
              "| eta | a' | 0.05-0.5 mfp | 0.5-2 | 2-10 | 10-30 |", "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for ax, eta in zip(axes, etas):
        err = np.zeros((aps.size, u.size))
        for i, ap in enumerate(aps):
            st = _stack(float(ap), eta)
            qe = radiance(st, u, model="exact")[0]
            qd = radiance(st, u, model="diffusion")[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                err[i] = np.abs(qd / qe - 1.0)
            # only where the light has fallen less than 10^4-fold from its value at 0.05 mfp (as a measurement sees it)
            err[i, qe < 1e-4 * qe[0]] = np.nan
            bands = [(0.05, 0.5), (0.5, 2), (2, 10), (10, 30)]
            cells = []
            for lo, hi in bands:
                m = (u >= lo) & (u < hi) & np.isfinite(err[i])
                cells.append(f"{100 * np.median(err[i, m]):.0f} %" if m.any() else "-")
            lines.append(f"| {eta:g} | {ap:g} | " + " | ".join(cells) + " |")
        im = ax.pcolormesh(u, np.arange(aps.size), np.log10(np.clip(err, 1e-3, 10)), vmin=-3, vmax=1, cmap="magma",
                           shading="nearest")
        ax.set_xscale("log")
        ax.set_yticks(np.arange(aps.size), [f"{a:g}" for a in aps])
        ax.set_xlabel("r (transport mean free paths)")
        ax.set_title(f"eta = {eta:g}")
        cs = ax.contour(u, np.arange(aps.size), np.nan_to_num(err, nan=10.0), levels=[0.02, 0.05, 0.2],
                        colors=["w", "c", "y"], linewidths=1)
        ax.clabel(cs, fmt=lambda v: f"{100 * v:.0f}%", fontsize=7)
    axes[0].set_ylabel("reduced albedo a'")
    fig.colorbar(im, ax=axes, label="log10 |diffusion / exact - 1|")
    fig.suptitle("Where diffusion may be used: its error against the exact model (Q at view 0, g = 0)")
    fig.savefig(out / "accuracy_map.png")
    plt.close(fig)
    lines += ["", "![accuracy map](accuracy_map.png)", ""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/reports/exact")
    ap.add_argument("--photons", type=int, default=4_000_000)
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--check-run", nargs="+", default=[],
                    help="g*.npz runs of scripts/make_halfspace_tables.py at g values between the nodes")
    ap.add_argument("--quick", action="store_true", help="speed, interpolation and the map only")
    ap.add_argument("--views-only", action="store_true",
                    help="section 2b alone (views 0-60 degrees), written to views.md in --out")
    ap.add_argument("--speed-only", action="store_true",
                    help="section 1 alone, written to speed.md in --out (README.md is left as it is)")
    ap.add_argument("--accuracy-only", action="store_true",
                    help="sections 2 and 4 alone (the [0, 30] degree cone and the accuracy map), written to "
                         "accuracy.md and accuracy_map.png in --out")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    tab = exact.table()
    lines = ["# The exact half-space model", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             "`benchmarks/bench_exact.py`.", "",
             f"Tables: g nodes {tab.g.tolist()}, index nodes {tab.etas.tolist()}; "
             + ", ".join(f"g {p['g']:g}: {p['packets']:.3g} packets" for p in tab.provenance["per_g"]) + ".", ""]  # fmt: skip
    if args.views_only:
        lines[0] = "# The exact half-space model: views 0-60 degrees"
        lines[2] = lines[2].replace("`benchmarks/bench_exact.py`",
                                    f"`benchmarks/bench_exact.py --views-only --photons {args.photons}`")
        views(lines, args.photons, args.seed)
        lines.append(f"Report made in {time.time() - t0:.0f} s.")
        (out / "views.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        return
    if args.accuracy_only:
        lines[0] = "# The exact half-space model: the [0, 30] degree cone and the accuracy map"
        lines[2] = lines[2].replace("`benchmarks/bench_exact.py`",
                                    f"`benchmarks/bench_exact.py --accuracy-only --photons {args.photons}`")
        accuracy(lines, args.photons, args.seed)
        accuracy_map(lines, out)
        lines.append(f"Report made in {time.time() - t0:.0f} s.")
        (out / "accuracy.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        return
    speed(lines)
    if args.speed_only:
        lines[0] = "# The exact half-space model: speed"
        lines[2] = lines[2].replace("`benchmarks/bench_exact.py`", "`benchmarks/bench_exact.py --speed-only`")
        (out / "speed.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        return
    if not args.quick:
        accuracy(lines, args.photons, args.seed)
    interpolation(lines, args.check_run)
    accuracy_map(lines, out)
    lines.append(f"Report made in {time.time() - t0:.0f} s.")
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
