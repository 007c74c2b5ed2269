"""Knob: the model of a stack — diffusion (the fast mode) against the exact model it approximates.

Half-spaces over reduced albedo x refractive index (g = 0, sigma_t' = 1 mm^-1,
so radii are in transport mean free paths): Q = pi L / P towards a camera on
the normal from ``radiance(model="diffusion")`` (Kienle & Patterson's
exitance) against ``radiance(model="exact")`` (the tabulated Monte Carlo with
its single scattering, itself within 0.6% median / 2.9% worst of independent
Monte Carlo runs: benchmarks/reports/exact/), on 4096 radii from 0.05 to 30
mfp, wherever the exact Q is within 10^4 of its value at 0.05 mfp.  This is
the accuracy map a user reads to see where the fast model may be used; the
full map with its figure is ``benchmarks/bench_exact.py``.

Units: mm, seconds.
"""

from __future__ import annotations

import math

import numpy as np

from layerlux.profiles import Layer, LayerStack, radiance

from ._common import Plot, Row, Section, Series, Table, measure

__all__ = ["models"]

#: radial bands (transport mean free paths) of the accuracy map
BANDS = ((0.05, 0.5), (0.5, 2.0), (2.0, 10.0), (10.0, 30.0))


def _half_space(ap: float, eta: float) -> LayerStack:
    return LayerStack((Layer((1.0 - ap) / ap, 1.0, eta, math.inf, name=f"a' {ap:g}, eta {eta:g}"),))


def models(run) -> Section:
    quick = run.quick
    aps = (0.2, 0.9, 0.99) if quick else (0.05, 0.2, 0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999)
    etas = (1.0, 1.4) if quick else (1.0, 1.3, 1.5)
    reps = 3 if quick else 10
    u = np.geomspace(0.05, 30.0, 4096)
    rows, series = [], []
    for eta in etas:
        pts = []
        for ap in aps:
            st = _half_space(ap, eta)
            t_x, k_x, qe = measure(lambda: radiance(st, u, model="exact"), repeat=reps)
            t_d, k_d, qd = measure(lambda: radiance(st, u, model="diffusion"), repeat=reps)
            qe, qd = qe[0], qd[0]
            live = qe >= 1e-4 * qe[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                err = np.abs(qd / qe - 1.0)
            bands = {}
            for lo, hi in BANDS:
                m = live & (u >= lo) & (u < hi)
                bands[f"{lo:g}-{hi:g} mfp"] = f"{100 * np.median(err[m]):.1f} %" if m.any() else "-"
            med = float(np.median(err[live]))
            extra = dict(bands, **{"exact's time": f"{1e3 * t_x:.2f} ms"})
            rows.append(Row(f"eta {eta:g}, a' {ap:g}: diffusion", t_d, k_d, med, "the exact model", extra=extra))
            pts.append((t_d, med, f"{ap:g}"))
        series.append(Series(f"diffusion, eta {eta:g} (labels: a')", tuple(p[0] for p in pts), tuple(p[1] for p in pts),
                             point_labels=tuple(p[2] for p in pts), style="o"))  # fmt: skip
    table = Table(
        "Q at view 0 of half-spaces (g 0): diffusion against the exact model, 4096 radii",
        "median |diffusion / exact - 1| (0.05-30 mfp)",
        tuple(rows),
        note="Per band: the median over the band's radii. The exact model's own time is beside it (same radii, "
        "same run). Below a' ~ 0.9 and within ~2 mfp of the beam diffusion is tens of percent off or worse; the "
        "profiles core's model='auto' uses the exact model wherever it exists.",
    )
    intro = (
        "Which model of a stack is good enough where: the fast diffusion model (dipole with Kienle & Patterson's "
        "radiance) against the exact model (tabulated Monte Carlo with closed-form single scattering), on "
        "half-spaces over reduced albedo and index."
    )
    plot = Plot("models", "Diffusion against the exact model (half-spaces, Q at view 0)",
                "median |diffusion / exact - 1|", tuple(series))  # fmt: skip
    return Section("models", "The model of a stack: diffusion against exact", intro, (table,), (plot,))
