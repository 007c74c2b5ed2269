"""Two-layer fits with the exact model in the loop, on synthetic Monte Carlo captures: capture -> acquire -> fit.

A coat 0.15-2 transport mean free paths thick over a half-space (indices and
g given, as a capture records them), 1e6 Monte Carlo packets per channel
(``--photons``) through the MCML-style reference of
``layerlux.profiles.montecarlo`` (a kernel separate from the fit's layered
histories), the synthetic camera's 15-degree exit bin and its noise, then
``acquire``; fitted with the defaults of ``fit_profile`` (model "auto": the
layered Monte Carlo histories, reweighted and rescaled, with short rounds
from several coat thicknesses as the global stage, ending on the mean of
MC_SEEDS seeds' models) from one generic template for every case (coat sigma_a 0.01, sigma_s' 1
mm^-1, 0.5 mm; base sigma_a 0.1, sigma_s' 1 mm^-1), the coat's coefficients
one value for all channels or per channel, its thickness, and the base's
coefficients per channel free.  Reports per parameter the error against the
truth and z = error / sigma, the fit's status (its chi^2 test, with the
capture's and the model's own Monte Carlo noise in the error bars), its time
and its Monte Carlo simulations, against the issue's targets:

* every parameter whose 1-sigma is under 10% within 2 sigma of the truth in
  >= 90% of cases, thickness within 10%, fit time <= 60 s on 2 cores.

    .venv/bin/python benchmarks/fit_layered_exact.py [--photons N] [--cache DIR] [--out FILE] [--cases 0,2]
        [--mc-packets N]

Appearances are cached like benchmarks/fit_accuracy.py's (same helpers, same cache folder).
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
from fit_accuracy import acquire, fit, mc_appearance, setup_for  # noqa: E402

from layerlux.fit.driver import LAYERED_GLOBAL, LAYERED_STARTS, MC_SEEDS  # noqa: E402
from layerlux.profiles import Layer, LayerStack, layered_mc  # noqa: E402

HERE = Path(__file__).resolve().parent
TARGETS = dict(within=0.90, thickness=0.10, time_s=60.0)


def _cases() -> list[tuple[str, LayerStack, bool]]:
    """(name, truth, coat per channel?)."""
    base1 = Layer([0.05, 0.3, 0.6], [1.0, 1.1, 1.2], 1.4, math.inf, name="base")
    base2 = Layer([0.03, 0.08, 0.2], [1.5, 1.2, 1.0], 1.4, math.inf, name="base")
    base3 = Layer([0.01, 0.02, 0.05], [2.0, 2.0, 2.0], 1.45, math.inf, name="base")
    return [
        ("thin coat (0.15 mfp)", LayerStack((Layer(0.02, 3.0, 1.5, 0.05, name="coat"), base1)), False),
        ("coat 0.9 mfp", LayerStack((Layer(0.05, 2.0, 1.5, 0.45, name="coat"), base2)), False),
        ("coat 1 mfp, RGB", LayerStack((Layer([0.02, 0.05, 0.1], [1.0, 1.0, 1.0], 1.4, 1.0, name="coat"), base2)), True),
        ("coat 2 mfp, g 0.5", LayerStack((Layer(0.1, 4.0, 1.3, 0.5, g=0.5, name="coat"), base3)), False),
    ]


def _template(truth: LayerStack) -> LayerStack:
    coat, base = truth.layers
    return LayerStack((Layer(0.01, 1.0, coat.eta, 0.5, g=coat.g, name="coat"),
                       Layer(0.1, 1.0, base.eta, math.inf, g=base.g, name="base")))  # fmt: skip


def _truth_of(label: str, truth: LayerStack) -> float:
    layer_s, _, rest = label.partition(".")
    layer = truth.layers[int(layer_s[len("layers["):-1])]
    name, _, chan = rest.partition("[")
    if name == "thickness":
        return float(layer.thickness)
    arr = np.asarray(getattr(layer, name), float)
    return float(arr["RGB".index(chan[0])]) if chan else float(arr[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photons", type=int, default=1_000_000)
    ap.add_argument("--cache", default=str(HERE.parent / "out" / "fit_accuracy_cache"))
    ap.add_argument("--out", default=str(HERE / "reports" / "fit_layered_exact.md"))
    ap.add_argument("--cases", default=None, help="comma-separated case numbers (default all)")
    ap.add_argument("--mc-packets", type=int, default=None,
                    help="packets per channel of the fit's layered simulations (default: the fit's, 3e5)")
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    cases = _cases()
    pick = range(len(cases)) if not args.cases else [int(x) for x in args.cases.split(",")]
    t_all = time.time()
    lines: list[str] = []
    tally = dict(n=0, within=0, thick=[], times=[], status=[])
    for i in pick:
        name, truth, rgb = cases[i]
        cfg = setup_for(truth)
        t0 = time.time()
        app = mc_appearance(truth, cfg, args.photons, 17 + i, cache)
        prof = acquire(app, truth, cfg, 18 + i)
        t_cap = time.time() - t0
        free = (["0.sigma_a", "0.sigma_s_prime"] if rgb else ["0.sigma_a:shared", "0.sigma_s_prime:shared"]) + [
            "0.thickness", "1.sigma_a", "1.sigma_s_prime"]
        sims0 = layered_mc.CACHE.simulations
        res, notes, dt = fit(prof, _template(truth), free, bounds={"thickness": (0.01, 5.0)}, mc_packets=args.mc_packets)
        sims = layered_mc.CACHE.simulations - sims0
        coat = truth.layers[0]
        tau = float(np.mean(coat.sigma_t_prime)) * coat.thickness
        lines += [f"### {i}: {name}", "",
                  f"Truth: {truth.label}; coat {coat.thickness:g} mm = {tau:.2f} transport mean free paths; capture "
                  f"{args.photons:.0e} packets a channel, pitch {cfg.pitch_mm:g} mm, beam {cfg.beam_radius_mm:g} mm "
                  f"({t_cap:.0f} s to make or load).", ""]  # fmt: skip
        if res is None:
            lines += [f"Fit failed: {notes}", ""]
            print(f"{i} {name}: failed {notes}", flush=True)
            continue
        lines += [f"Fit: **{res.status}** ({res.message}); {res.n_evaluations} evaluations, {sims} Monte Carlo "
                  f"simulations, **{dt:.1f} s**. {('Noise: ' + res.model_noise + '.') if res.model_noise else ''}", "",
                  "| parameter | fitted | 1-sigma | truth | error | z | counted (sigma < 10%) |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        for k, lab in enumerate(res.labels):
            if lab.startswith("scale"):
                continue
            v, s, t = float(res.values[k]), float(res.stderr[k]), _truth_of(lab, truth)
            z = (v - t) / s if s > 0 and math.isfinite(s) else math.nan
            counted = math.isfinite(s) and s < 0.1 * abs(v)
            if counted:
                tally["n"] += 1
                tally["within"] += int(abs(z) <= 2.0)
            if lab.endswith("thickness"):
                tally["thick"].append(v / t - 1.0)
            lines.append(f"| {lab} | {v:.4g} | {s:.3g} | {t:.4g} | {100 * (v / t - 1):+.1f}% | {z:+.2f} | "
                         f"{'yes' if counted else 'no'} |")  # fmt: skip
        lines.append("")
        tally["times"].append(dt)
        tally["status"].append(res.status)
        print(f"{i} {name}: {res.status}, {dt:.1f} s, {sims} sims, thickness {100 * tally['thick'][-1]:+.1f}%", flush=True)
    share = tally["within"] / tally["n"] if tally["n"] else math.nan
    worst_t = max((abs(x) for x in tally["thick"]), default=math.nan)
    head = ["# Two-layer fits with the exact model (layered Monte Carlo histories)", "",
            f"Made by `benchmarks/fit_layered_exact.py{'' if args.mc_packets is None else f' --mc-packets {args.mc_packets}'}` "
            f"on {machine()}, {time.time() - t_all:.0f} s in all.", "",
            "| target | measured | met |", "| --- | --- | --- |",
            f"| parameters with sigma < 10% within 2 sigma: >= {100 * TARGETS['within']:.0f}% | "
            f"{tally['within']} of {tally['n']} ({100 * share:.0f}%) | {'yes' if share >= TARGETS['within'] else 'no'} |",
            f"| thickness within {100 * TARGETS['thickness']:.0f}% | worst {100 * worst_t:.1f}% "
            f"({', '.join(f'{100 * x:+.1f}%' for x in tally['thick'])}) | {'yes' if worst_t <= TARGETS['thickness'] else 'no'} |",
            f"| fit time <= {TARGETS['time_s']:.0f} s | {', '.join(f'{t:.0f}' for t in tally['times'])} s | "
            f"{'yes' if tally['times'] and max(tally['times']) <= TARGETS['time_s'] else 'no'} |",
            f"| status | {', '.join(tally['status'])} | |", "",
            "Each fit starts from the same generic template, with the fit's default global stage "
            f"({LAYERED_GLOBAL!r}: short rounds from {', '.join(f'{f:g}' for f in LAYERED_STARTS)} x the template's "
            f"coat thickness; fit/driver.py); each ends on the mean of {MC_SEEDS} seeds' models (MC_SEEDS), and "
            "the error bars include what that mean's noise moves the fitted values by.", ""]  # fmt: skip
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(head + lines) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
