"""The fit with the exact model in the loop, on synthetic Monte Carlo captures: capture -> acquire -> fit.

Half-spaces at eta 1.0, 1.3, 1.5 and g 0, 0.8, each RGB channel its own
reduced albedo (0.05-0.99 across the set), 1e6 Monte Carlo packets per
channel (``--photons``), the synthetic camera's 15-degree exit bin; fitted
with the defaults (model "auto": the tables, the capture's cone, eta and g
given) and, for comparison, with ``model="diffusion"``.  Reports per channel
the error of sigma_s' and sigma_a against the truth, z = error / sigma, the
fit's status (its chi^2 test, with the capture's own Monte Carlo noise in
the error bars) and its time.

    .venv/bin/python benchmarks/fit_exact_accuracy.py [--photons N] [--cache DIR] [--out FILE]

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

from layerlux.profiles import Layer, LayerStack  # noqa: E402

HERE = Path(__file__).resolve().parent
#: the issue's targets: sigma_s' median / worst, sigma_a median / worst, share of parameters within 2 sigma
TARGETS = dict(ss_median=0.02, ss_worst=0.05, sa_median=0.05, sa_worst=0.15, within=0.90, time_s=2.0)
ALBEDO_SETS = ([0.05, 0.6, 0.99], [0.3, 0.9, 0.98])


def _cases():
    out = []
    k = 0
    for eta in (1.0, 1.3, 1.5):
        for g in (0.0, 0.8):
            ap = np.array(ALBEDO_SETS[k % 2])
            k += 1
            ssp = np.array([1.0, 1.5, 2.0])
            sa = ssp * (1.0 - ap) / ap
            out.append(LayerStack((Layer(sa, ssp, eta, math.inf, g=g, name=f"eta {eta:g} g {g:g}"),)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photons", type=int, default=1_000_000)
    ap.add_argument("--cache", default=str(HERE.parent / "out" / "fit_accuracy_cache"))
    ap.add_argument("--out", default=str(HERE / "reports" / "fit_exact_accuracy.md"))
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    t_all = time.time()
    rows = []
    summary = {"exact": dict(ss=[], sa=[], z=[], t=[], ok=0, n=0), "diffusion": dict(ss=[], sa=[], z=[], t=[], ok=0, n=0)}
    for stack in _cases():
        truth = stack.layers[0]
        cfg = setup_for(stack)
        t0 = time.time()
        app = mc_appearance(stack, cfg, args.photons, 7, cache)
        prof = acquire(app, stack, cfg, 8)
        print(f"{truth.name}: capture {time.time() - t0:.0f} s", flush=True)
        template = LayerStack((Layer(0.01, 1.0, truth.eta, math.inf, g=truth.g),))
        for label, kw in (("exact", {}), ("diffusion", dict(model="diffusion"))):
            res, notes, dt = fit(prof, template, ["sigma_a", "sigma_s_prime"], **kw)
            s = summary[label]
            if res is None:
                rows.append(f"| {truth.name} | {label} | - | - | - | - | failed: {notes} | {dt:.2f} s |")
                continue
            L = res.stack.layers[0]
            es = L.sigma_s_prime / truth.sigma_s_prime - 1
            ea = L.sigma_a / truth.sigma_a - 1
            z = []
            for c, ch in enumerate("RGB"):
                for name, true in (("sigma_a", truth.sigma_a[c]), ("sigma_s_prime", truth.sigma_s_prime[c])):
                    lab = f"layers[0].{name}[{ch}]"
                    if lab in res.labels:
                        z.append((res.value(lab) - true) / res.error(lab) if res.error(lab) > 0 else math.inf)
            s["ss"] += np.abs(es).tolist()
            s["sa"] += np.abs(ea).tolist()
            s["z"] += z
            s["t"].append(dt)
            s["n"] += 1
            s["ok"] += int(res.success)
            rows.append(
                f"| {truth.name} | {label} | {', '.join(f'{a:.3g}' for a in truth.albedo_prime)} | "
                f"{', '.join(f'{100 * x:+.1f}' for x in es)} | {', '.join(f'{100 * x:+.1f}' for x in ea)} | "
                f"{max(abs(v) for v in z):.2g} | {res.status} (reduced chi^2 {res.reduced_chi2:.3g}) | {dt:.2f} s |"
            )
            print(rows[-1], flush=True)
    lines = [
        "# The fit with the exact model, on Monte Carlo captures", "",
        f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
        f"`benchmarks/fit_exact_accuracy.py`, {args.photons:.3g} packets per channel, 15-degree exit bin, "
        "eta and g given.", "",
        "| material | model | albedo' R, G, B | sigma_s' error % | sigma_a error % | max abs z | status | time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |", *rows, "",
        "| model | sigma_s' median / worst | sigma_a median / worst | within 2 sigma | accepted fits | median time |",
        "| --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    for label, s in summary.items():
        if not s["n"]:
            continue
        ss, sa, z = np.array(s["ss"]), np.array(s["sa"]), np.abs(np.array(s["z"]))
        lines.append(f"| {label} | {100 * np.median(ss):.2f} % / {100 * ss.max():.2f} % | {100 * np.median(sa):.2f} % / "
                     f"{100 * sa.max():.2f} % | {100 * np.mean(z <= 2):.0f} % | {s['ok']} of {s['n']} | "
                     f"{np.median(s['t']):.2f} s |")  # fmt: skip
    lines += ["", f"Targets (the fit issue): sigma_s' median <= {100 * TARGETS['ss_median']:g} %, worst <= "
              f"{100 * TARGETS['ss_worst']:g} %; sigma_a median <= {100 * TARGETS['sa_median']:g} %, worst <= "
              f"{100 * TARGETS['sa_worst']:g} %; >= {100 * TARGETS['within']:g} % within 2 sigma; <= "
              f"{TARGETS['time_s']:g} s per RGB half-space.", "", f"Report made in {time.time() - t_all:.0f} s."]  # fmt: skip
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
