"""Knob: the photon count of the Monte Carlo reference.

The van de Hulst slab (MCML manual, Wang & Jacques 1992, Table 6.1): mu_a =
10, mu_s = 90 cm^-1, g = 0.75, d = 0.02 cm, index-matched, whose total diffuse
reflectance Rd = 0.09739 and total transmittance Tt = 0.66096 are an exact
(adding-doubling) solution quoted to five decimals (van de Hulst 1980).  In
this module's units: sigma_a = 1.0, sigma_s' = 2.25 mm^-1, d = 0.2 mm.

The slab is grey (the same coefficients in all three channels), so the
simulator traces one channel and copies it: each run is N packets, its
estimate and standard error those of that channel.  Several runs with
different seeds give the actual error's size (RMS over the runs), to set
beside the standard error the simulator reports.

Units: mm, mm^-1, seconds.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from layerlux.profiles import Layer, LayerStack, montecarlo

from ._common import Plot, Row, Section, Series, Table

__all__ = ["VDH_SLAB", "VDH_RD", "VDH_TT", "photon_counts"]

VDH_SLAB = LayerStack((Layer(1.0, 2.25, 1.0, 0.2, g=0.75),), name="van de Hulst slab")
VDH_RD, VDH_TT = 0.09739, 0.66096


def _pooled(value: np.ndarray, stderr: np.ndarray) -> tuple[float, float]:
    """A grey material's value and standard error: its one traced channel (the others are copies)."""
    return float(value[0]), float(stderr[0])


def photon_counts(run) -> Section:
    quick = run.quick
    counts = (1_000, 3_000, 10_000, 30_000, 100_000) + (() if quick else (300_000, 1_000_000))
    seeds = 3 if quick else 5
    compile_s = montecarlo.compile_kernel()
    ref_name = f"van de Hulst 1980: Rd {VDH_RD}, Tt {VDH_TT}"
    rows, pts = [], []
    for n in counts:
        times, dR, dT, seR, seT, rates = [], [], [], [], [], []
        for seed in range(seeds):
            t0 = time.perf_counter()
            res = montecarlo.simulate(VDH_SLAB, n, seed=seed)
            times.append(time.perf_counter() - t0)
            Rd, sR = _pooled(res.diffuse_reflectance, res.diffuse_reflectance_stderr)
            Tt, sT = _pooled(res.total_transmittance, res.total_transmittance_stderr)
            dR.append(Rd - VDH_RD)
            dT.append(Tt - VDH_TT)
            seR.append(sR)
            seT.append(sT)
            traced = int(np.count_nonzero(res.n_scattering_events))  # 1 for this grey slab
            rates.append(traced * n / max(res.elapsed_s, 1e-12))
        rms_R = math.sqrt(statistics.fmean(x * x for x in dR))
        rms_T = math.sqrt(statistics.fmean(x * x for x in dT))
        se_R, se_T = statistics.median(seR), statistics.median(seT)
        err, bar = (rms_R, se_R) if rms_R >= rms_T else (rms_T, se_T)
        t = statistics.median(times)
        rows.append(
            Row(
                f"{n} packets (one channel traced: the slab is grey)",
                t,
                seeds,
                err,
                ref_name,
                error_bar=bar,
                extra={
                    "RMS Rd error": f"{rms_R:.2e}",
                    "reported s.e. Rd": f"{se_R:.2e}",
                    "RMS Tt error": f"{rms_T:.2e}",
                    "reported s.e. Tt": f"{se_T:.2e}",
                    "M packets/s": f"{statistics.median(rates) / 1e6:.2f}",
                },
            )
        )
        pts.append((t, err, bar, str(n)))
    # 1/sqrt(time) through the largest run: what pure statistical noise would do
    t_last, e_last = pts[-1][0], pts[-1][1]
    guide_t = tuple(p[0] for p in pts)
    guide = Series(
        "1/sqrt(time) through the last point",
        guide_t,
        tuple(e_last * math.sqrt(t_last / t) for t in guide_t),
        style="--",
    )
    series = Series(
        "montecarlo.simulate",
        tuple(p[0] for p in pts),
        tuple(p[1] for p in pts),
        error_bars=tuple(p[2] for p in pts),
        point_labels=tuple(p[3] for p in pts),
    )
    table = Table(
        f"{VDH_SLAB.name}: total diffuse reflectance Rd and total transmittance Tt",
        f"RMS error over {seeds} seeds (worse of Rd, Tt)",
        tuple(rows),
        time_name=f"median time over {seeds} seeds",
        note="Error bar: the simulator's own standard error of that quantity (median over the seeds). "
        "An RMS error close to the reported standard error means the error bars are honest; with "
        f"{seeds} seeds the RMS itself is uncertain by about 1/sqrt(2 x {seeds}) = "
        f"{100 / math.sqrt(2 * seeds):.0f} %.",
    )
    intro = (
        "The Monte Carlo reference (`profiles/montecarlo.py`, MCML rules, numba kernel on one core) trades "
        "packets for noise: the standard error falls as 1/sqrt(N), the time grows as N. Measured on the "
        "index-matched van de Hulst slab against its published totals. The kernel's one-off JIT compile or "
        f"cache load is paid before timing ({compile_s:.2f} s here; 0 when an earlier knob already paid it)."
    )
    plot = Plot("montecarlo", "Monte Carlo photon counts (van de Hulst slab)", "RMS error of Rd / Tt", (series, guide))
    return Section("mc", "Monte Carlo photon counts", intro, (table,), (plot,))
