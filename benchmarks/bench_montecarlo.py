"""Speed of the Monte Carlo reference on the van de Hulst slab, against a baseline.

    .venv/bin/python benchmarks/bench_montecarlo.py [--photons N] [--repeats K]

The slab: mu_a = 10, mu_s = 90 cm^-1 (sigma_a = 1.0, sigma_s = 9.0 mm^-1),
g = 0.75, d = 0.2 mm, index-matched (MCML manual, Table 6.1).

Reported: photons/s and scattering events/s of
:func:`layerlux.profiles.montecarlo.simulate` (numba kernel, one core), the
median of ``--repeats`` runs, and the same for a baseline measured in the same
run: a vectorised numpy transport of the same slab, all live packets of a batch
advanced together (exponential step, implicit capture, HG spin, roulette,
radial scoring).  The baseline is simplified to what this slab needs (one
index-matched layer, so no Fresnel), which favours it.  Absolute numbers drift
on a shared machine; the ratio is the figure to compare.

Also reported: the one-off cost of the kernel's JIT compile in a fresh
process with an empty numba cache, and with a warm cache (``cache=True``).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from layerlux.profiles import Layer, LayerStack
from layerlux.profiles import montecarlo as mc

SIGMA_A, SIGMA_S, G, D = 1.0, 9.0, 0.75, 0.2  # mm^-1, mm^-1, -, mm
SLAB = LayerStack((Layer(SIGMA_A, SIGMA_S * (1.0 - G), 1.0, D, g=G),), name="van de Hulst slab")
#: the same medium as an index-matched half-space: ~10x more events per photon
#: and a long tail of few live packets, where batch-vectorised numpy loses most
HALF_SPACE = LayerStack((Layer(SIGMA_A, SIGMA_S * (1.0 - G), 1.0, math.inf, g=G),), name="half-space")


def numpy_slab(n_photons: int, rng: np.random.Generator, *, d: float = D, n_r: int = 200, r_max: float = 10.0 / 3.25):
    """Vectorised numpy MC of the index-matched slab (``d = inf``: half-space): (Rd, Tt, events, R bins)."""
    mu_t = SIGMA_A + SIGMA_S
    albedo = SIGMA_S / mu_t
    dr = r_max / n_r
    x = np.zeros(n_photons)
    y = np.zeros(n_photons)
    z = np.zeros(n_photons)
    ux = np.zeros(n_photons)
    uy = np.zeros(n_photons)
    uz = np.ones(n_photons)
    w = np.ones(n_photons)
    r_bins = np.zeros(n_r + 1)
    rd = tt = 0.0
    events = 0
    while x.size:
        m = x.size
        s = -np.log1p(-rng.random(m)) / mu_t
        safe_uz = np.where(uz == 0.0, 1.0, uz)
        db = np.where(uz > 0, (d - z) / safe_uz, np.where(uz < 0, -z / safe_uz, np.inf))
        out = s >= db
        if out.any():
            up = out & (uz < 0)
            xo = x[up] + ux[up] * db[up]
            yo = y[up] + uy[up] * db[up]
            ir = np.minimum((np.hypot(xo, yo) / dr).astype(np.int64), n_r)
            r_bins += np.bincount(ir, weights=w[up], minlength=n_r + 1)
            rd += w[up].sum()
            tt += w[out & (uz > 0)].sum()
            keep = ~out
            x, y, z, ux, uy, uz, w, s = (a[keep] for a in (x, y, z, ux, uy, uz, w, s))
            m = x.size
            if m == 0:
                break
        x += ux * s
        y += uy * s
        z += uz * s
        w *= albedo  # implicit capture
        events += m
        xi = rng.random(m)
        tmp = (1.0 - G * G) / (1.0 - G + 2.0 * G * xi)
        ct = np.clip((1.0 + G * G - tmp * tmp) / (2.0 * G), -1.0, 1.0)
        st = np.sqrt(1.0 - ct * ct)
        psi = 2.0 * math.pi * rng.random(m)
        cp, sp = np.cos(psi), np.sin(psi)
        near = np.abs(uz) > 0.99999
        den = np.sqrt(np.where(near, 1.0, 1.0 - uz * uz))
        nux = np.where(near, st * cp, st * (ux * uz * cp - uy * sp) / den + ux * ct)
        nuy = np.where(near, st * sp, st * (uy * uz * cp + ux * sp) / den + uy * ct)
        nuz = np.where(near, np.where(uz > 0, ct, -ct), -st * cp * den + uz * ct)
        ux, uy, uz = nux, nuy, nuz
        low = w < 1e-4
        if low.any():
            survive = rng.random(m) < 0.1
            w = np.where(low & survive, w / 0.1, w)
            keep = ~(low & ~survive)
            x, y, z, ux, uy, uz, w = (a[keep] for a in (x, y, z, ux, uy, uz, w))
    return rd / n_photons, tt / n_photons, events, r_bins


def _compile_cost() -> tuple[float, float]:
    """(cold, warm) seconds of compile_kernel() in fresh processes, own numba cache dir."""
    code = "from layerlux.profiles import montecarlo as m; print(m.compile_kernel())"
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = []
        for _ in range(2):  # first: empty cache (compile and write); second: load it
            proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            out.append(float(proc.stdout.strip().splitlines()[-1]))
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photons", type=int, default=200_000, help="packets per channel for the numba kernel")
    ap.add_argument("--baseline-photons", type=int, default=100_000, help="packets for the numpy baseline")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    cold, warm = _compile_cost()
    print(f"kernel JIT compile: {cold:.2f} s with an empty cache, {warm:.2f} s loading the cache (cache=True)")
    mc.compile_kernel()

    _compare("van de Hulst slab", SLAB, D, args.photons, args.baseline_photons, args.repeats)
    print("  (published: Rd 0.09739, Tt 0.66096)")
    _compare("same medium, index-matched half-space", HALF_SPACE, math.inf,
             args.photons // 10, args.baseline_photons // 10, args.repeats)  # fmt: skip


def _compare(title, stack, d, photons, baseline_photons, repeats) -> None:
    mc_ev, mc_ph = [], []
    for k in range(repeats):
        res = mc.simulate(stack, photons, seed=k)
        mc_ev.append(res.n_scattering_events.sum() / res.elapsed_s)
        traced = int(np.count_nonzero(res.n_scattering_events))  # a grey material traces one channel
        mc_ph.append(traced * res.n_photons / res.elapsed_s)
    np_ev, np_ph = [], []
    for k in range(repeats):
        t0 = time.perf_counter()
        rd, tt, events, _ = numpy_slab(baseline_photons, np.random.default_rng(k), d=d)
        dt = time.perf_counter() - t0
        np_ev.append(events / dt)
        np_ph.append(baseline_photons / dt)
    res_rd = float(res.diffuse_reflectance.mean())
    res_tt = float(res.total_transmittance.mean())

    med = statistics.median
    print(f"{title}, median of {repeats} runs (one core each):")
    print(
        f"  montecarlo.simulate (numba): {med(mc_ev) / 1e6:7.2f} M scattering events/s, "
        f"{med(mc_ph) / 1e6:6.3f} M photons/s   ({photons} photons x 3 channels; Rd {res_rd:.4f}, Tt {res_tt:.4f})"
    )
    print(
        f"  numpy vectorised baseline:   {med(np_ev) / 1e6:7.2f} M scattering events/s, "
        f"{med(np_ph) / 1e6:6.3f} M photons/s   ({baseline_photons} photons; Rd {rd:.4f}, Tt {tt:.4f})"
    )
    print(f"  ratio numba / numpy: {med(mc_ev) / med(np_ev):.1f}x (events/s), {med(mc_ph) / med(np_ph):.1f}x (photons/s)")


if __name__ == "__main__":
    main()
