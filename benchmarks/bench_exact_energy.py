"""Energy consistency of the exact half-space model over a random sweep: 2 pi int r R dr against the total.

    .venv/bin/python benchmarks/bench_exact_energy.py [--stacks 10000] [--out benchmarks/reports/exact/energy.md]

Random half-spaces (seeded): sigma_s' log-uniform in [0.1, 10] mm^-1, sigma_a / sigma_s'
log-uniform in [1e-7, 3], eta uniform in [1.0, 2.0], g uniform in [0, 0.9] (interpolated
between the table's nodes). The profile R(r) (single scattering included) is integrated by the
trapezoid rule in ln r on one grid for the three channels, from 1e-4 of the smallest to 1e4 of the
largest transport mean free path (4000 radii for 8 decades, 1000 more per decade between the channels);
the total is the tables' own bin sums plus the closed-form single scattering
(:func:`layerlux.profiles.total_reflectance`). Reports the distribution of the relative
difference, the count outside 0.5 %, any non-finite or negative value, and the time per stack.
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

from layerlux.profiles import Layer, LayerStack, reflectance, total_reflectance  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stacks", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--out", default="benchmarks/reports/exact/energy.md")
    args = ap.parse_args(argv)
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
        f"| median abs difference | {100 * np.median(a):.3f} % |",
        f"| 99th percentile | {100 * np.percentile(a, 99):.3f} % |",
        f"| worst | {100 * a.max():.3f} % (sigma_a {worst[1]:.3g}, sigma_s' {worst[2]:.3g}, eta {worst[3]:.3f}, g {worst[4]:.3f}) |",
        f"| profiles outside 0.5 % | {int(np.sum(a > 0.005))} |",
        f"| stacks with a non-finite or negative R, or a total outside [0, 1] | {bad} |",
        f"| time per stack (R(r) of 3 channels on 4000+ radii, single scattering's quadrature included, and the totals) | {1e3 * dt / args.stacks:.2f} ms |",
        "",
    ]  # fmt: skip
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
