"""Energy consistency of the profiles over random sweeps: 2 pi int r R dr against the total.

    .venv/bin/python benchmarks/bench_exact_energy.py [--stacks 10000] [--out benchmarks/reports/exact/energy.md]
    .venv/bin/python benchmarks/bench_exact_energy.py --layered 10000 [--mc 40] [--out .../energy_layered.md]

Random half-spaces (seeded): sigma_s' log-uniform in [0.1, 10] mm^-1, sigma_a / sigma_s'
log-uniform in [1e-7, 3], eta uniform in [1.0, 2.0], g uniform in [0, 0.9] (interpolated
between the table's nodes). The profile R(r) (single scattering included) is integrated by the
trapezoid rule in ln r on one grid for the three channels, from 1e-4 of the smallest to 1e4 of the
largest transport mean free path (4000 radii for 8 decades, 1000 more per decade between the channels);
the total is the tables' own bin sums plus the closed-form single scattering
(:func:`layerlux.profiles.total_reflectance`). Reports the distribution of the relative
difference, the count outside 0.5 %, any non-finite or negative value, and the time per stack.

``--layered N``: N random stacks of 1-3 layers (the same coefficient ranges, thickness
log-uniform in [0.01, 10] mm, the last layer semi-infinite half the time). The diffusion model
(``model="diffusion"``: the multipole / thin-layer combination in the Hankel domain) on its own
log grid (:func:`layerlux.profiles.grid_profiles`, up to 14 decades of radius), integrated by the
trapezoid rule in ln r, against ``total_reflectance(model="diffusion")`` (the transform at k = 0);
and ``--mc K`` of the stacks on which ``model="exact"`` runs the layered Monte Carlo, whose profile
and total come from the same histories (K seconds or so each).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from layerlux.profiles import Layer, LayerStack, models_used, reflectance, total_reflectance  # noqa: E402
from layerlux.profiles.layered_mc import events_estimate  # noqa: E402
from layerlux.profiles.model import grid_profiles  # noqa: E402

#: the Monte Carlo check takes stacks whose simulation costs at most this many events per channel (seconds each)
MC_EVENTS = 1.5e7


def random_stack(rng) -> LayerStack:
    """1-3 layers: sigma_s' 0.1-10 mm^-1, sigma_a / sigma_s' 1e-7-3, eta 1-2, g 0-0.9, d 0.01-10 mm."""
    n = int(rng.integers(1, 4))
    layers = []
    for j in range(n):
        ssp = 10 ** rng.uniform(-1, 1, 3)
        sa = ssp * 10 ** rng.uniform(-7, math.log10(3), 3)
        d = math.inf if (j == n - 1 and rng.random() < 0.5) else float(10 ** rng.uniform(-2, 1))
        layers.append(Layer(sa, ssp, float(rng.uniform(1.0, 2.0)), d, g=float(rng.uniform(0.0, 0.9))))
    return LayerStack(tuple(layers))


def _describe(stack: LayerStack, c: int) -> str:
    return " / ".join(f"({layer.sigma_a[c]:.3g}, {layer.sigma_s_prime[c]:.3g}, {layer.eta:.2f}, {layer.thickness:.3g})"
                      for layer in stack.layers)  # fmt: skip


def _summary(a: np.ndarray, worst_note: str = "") -> list[str]:
    """Table rows of the distribution of |2 pi int r R dr / total - 1| over profiles."""
    return [f"| median abs difference | {100 * np.median(a):.4f} % |",
            f"| 99th percentile | {100 * np.percentile(a, 99):.3f} % |",
            f"| worst | {100 * a.max():.3f} %{worst_note} |",
            f"| profiles outside 0.5 % | {int(np.sum(a > 0.005))} of {a.size} |"]  # fmt: skip


def layered(args) -> list[str]:
    rng = np.random.default_rng(args.seed)
    rel, rows, bad, mc_pool = [], [], 0, []
    t0 = time.perf_counter()
    for i in range(args.layered):
        stack = random_stack(rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # negative multipole lobes are clipped and warned; counted below
            r, R, _ = grid_profiles(stack)
            total = total_reflectance(stack, model="diffusion")
        if not (np.all(np.isfinite(R)) and np.all(R >= 0) and np.all((total >= 0) & (total <= 1))):
            bad += 1
        d = np.trapezoid(2 * np.pi * r**2 * R, np.log(r), axis=1) / total - 1.0
        rel.extend(np.abs(d).tolist())
        rows.extend((abs(d[c]), d[c], _describe(stack, c), math.log10(r[-1] / r[0])) for c in range(3) if abs(d[c]) > 0.005)
        if (len(mc_pool) < args.mc and len(stack.layers) > 1 and events_estimate(stack) <= MC_EVENTS
                and models_used(stack, "exact")[0][0] == "exact (Monte Carlo)"):  # fmt: skip
            mc_pool.append(stack)
        if (i + 1) % 2000 == 0:
            print(f"{i + 1} stacks, {time.perf_counter() - t0:.0f} s", flush=True)
    dt = time.perf_counter() - t0
    a = np.abs(np.array(rel))
    lines = [
        "# Energy of layered stacks: 2 pi int r R dr against the total", "",
        f"Machine: {machine()}; `benchmarks/bench_exact_energy.py --layered {args.layered} --mc {args.mc} --seed "
        f"{args.seed}`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
        f"{args.layered} random stacks of 1-3 layers x 3 channels: sigma_s' 0.1-10 mm^-1, sigma_a / sigma_s' "
        "1e-7-3, eta 1-2, g 0-0.9, thickness 0.01-10 mm, the last layer semi-infinite half the time.", "",
        "## Diffusion (`model='diffusion'`), on the model's own grid", "",
        "| | value |", "| --- | --- |", *_summary(a),
        f"| stacks with a non-finite or negative R, or a total outside [0, 1] | {bad} |",
        f"| time per stack (grid profiles and the total) | {1e3 * dt / args.layered:.2f} ms |", "",
    ]  # fmt: skip
    if rows:
        rows.sort(reverse=True)
        lines += ["The profiles outside 0.5 %, worst first (at most 12; per layer top down: sigma_a, sigma_s' mm^-1, "
                  "eta, thickness mm):", "", "| difference | decades of radius in the grid | layers |",
                  "| --- | --- | --- |"]  # fmt: skip
        lines += [f"| {100 * sd:+.2f} % | {dec:.1f} | {desc} |" for _, sd, desc, dec in rows[:12]]
        lines.append("")
    if mc_pool:
        t1 = time.perf_counter()
        rel_mc = []
        for stack in mc_pool:
            r = np.geomspace(1e-4 * float(np.min(stack.layers[0].mfp)), 1e3, 6000)
            R = reflectance(stack, r, model="exact")
            total = total_reflectance(stack, model="exact")
            rel_mc.extend(np.abs(np.trapezoid(2 * np.pi * r**2 * R, np.log(r), axis=1) / total - 1.0).tolist())
        am = np.array(rel_mc)
        lines += ["## Exact (`model='exact'`, the layered Monte Carlo), the first "
                  f"{len(mc_pool)} stacks of two or more layers on which it runs at <= {MC_EVENTS:.1e} events", "",
                  "R(r) at 6000 radii from 1e-4 of the top layer's mean free path to 1 m, against the histories' total. "
                  "The histories' radial bins end at twice the Monte Carlo's r_max (at most 200 mm): what leaves "
                  "beyond is in the total, not in R(r).", "",
                  "| | value |", "| --- | --- |", *_summary(am),
                  f"| time per stack | {(time.perf_counter() - t1) / len(mc_pool):.1f} s |", ""]  # fmt: skip
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stacks", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--layered", type=int, default=0, help="sweep this many layered stacks instead (see above)")
    ap.add_argument("--mc", type=int, default=40, help="with --layered: stacks checked with the layered Monte Carlo")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.layered:
        lines = layered(args)
        out = Path(args.out or "benchmarks/reports/exact/energy_layered.md")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("\n".join(lines))
        print("\n".join(lines))
        return
    args.out = args.out or "benchmarks/reports/exact/energy.md"
    rng = np.random.default_rng(args.seed)
    rel, bad, worst = [], 0, None
    t0 = time.perf_counter()
    for i in range(args.stacks):
        ssp = 10 ** rng.uniform(-1, 1, 3)
        sa = ssp * 10 ** rng.uniform(-7, math.log10(3), 3)
        eta = float(rng.uniform(1.0, 2.0))
        g = float(rng.uniform(0.0, 0.9))
        stack = LayerStack((Layer(sa, ssp, eta, math.inf, g=g),))
        mfp = 1.0 / (sa + ssp)
        # one grid for the three channels: 1e-4 of the smallest to 1e4 of the largest mean free path
        r = np.geomspace(1e-4 * mfp.min(), 1e4 * mfp.max(), 4000 + int(1000 * math.log10(mfp.max() / mfp.min())))
        R = reflectance(stack, r, model="exact")
        integral = np.trapezoid(2 * np.pi * r**2 * R, np.log(r), axis=1)
        total = total_reflectance(stack, model="exact")
        if not (np.all(np.isfinite(R)) and np.all(R >= 0) and np.all((total >= 0) & (total <= 1))):
            bad += 1
        d = integral / total - 1.0
        rel.extend(d.tolist())
        k = int(np.argmax(np.abs(d)))
        if worst is None or abs(d[k]) > abs(worst[0]):
            worst = (float(d[k]), float(sa[k]), float(ssp[k]), eta, g)
        if (i + 1) % 1000 == 0:
            print(f"{i + 1} stacks, {time.perf_counter() - t0:.0f} s", flush=True)
    dt = time.perf_counter() - t0
    a = np.abs(np.array(rel))
    lines = [
        "# Energy of the exact half-space model: 2 pi int r R dr against the total", "",
        f"Machine: {machine()}; `benchmarks/bench_exact_energy.py --stacks {args.stacks} --seed {args.seed}`, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
        f"{args.stacks} random half-spaces x 3 channels ({a.size} profiles): sigma_s' 0.1-10 mm^-1, "
        "sigma_a / sigma_s' 1e-7-3, eta 1-2, g 0-0.9.", "",
        "| | value |", "| --- | --- |",
        *_summary(a, f" (sigma_a {worst[1]:.3g}, sigma_s' {worst[2]:.3g}, eta {worst[3]:.3f}, g {worst[4]:.3f})"),
        f"| stacks with a non-finite or negative R, or a total outside [0, 1] | {bad} |",
        f"| time per stack (R(r) of 3 channels on 4000+ radii, single scattering's quadrature included, and the totals) | {1e3 * dt / args.stacks:.2f} ms |",
        "",
    ]  # fmt: skip
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
