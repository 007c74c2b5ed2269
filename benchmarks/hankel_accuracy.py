"""Accuracy of the Hankel transforms: QFHT (three kernels) against FFTLog.

On one log grid (1e-4 .. 1e3 mm, 4096 points, as the profile grid uses):

* forward transforms of analytic pairs -- a Gaussian, exp(-a r) (a cusp at 0);
* the inverse of the dipole's closed-form transform (each term z (1 + s d)
  e^(-s d) / d^3 transforms to 2 pi e^(-|z| q): :mod:`layerlux.profiles.dipole`),
  against the dipole in space;
* a forward-inverse round trip of exp(-r)(1 + r);
* the large-k error floor of the forward Gaussian (what a round trip and any
  forward transform of a tabulated profile inherits).

Errors are max |error| / max |exact| over the interior (k or r in [1e-2, 1e2])
for the pairs, and max relative error for r < 20 mm for the dipole.

    .venv/bin/python benchmarks/hankel_accuracy.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, median_time  # noqa: E402

from layerlux.profiles import dipole, preset_layer  # noqa: E402
from layerlux.profiles.hankel import HankelPlan, log_grid  # noqa: E402


def measure(method: str, kernel: str, n: int = 4096) -> dict:
    r = log_grid(1e-4, 1e3, n)
    plan = HankelPlan(r, method=method, kernel=kernel)
    k = plan.k
    ik = (k > 1e-2) & (k < 1e2)
    out = {}
    s = 0.7
    g = plan.forward(np.exp(-(r**2) / (2 * s**2)))
    gx = 2 * np.pi * s**2 * np.exp(-(k**2) * s**2 / 2)
    out["gaussian"] = np.max(np.abs(g - gx)[ik]) / gx.max()
    out["gaussian floor k>50"] = np.max(np.abs(g - gx)[k > 50]) / gx.max()
    a = 1.3
    e = plan.forward(np.exp(-a * r))
    ex = 2 * np.pi * a / (a**2 + k**2) ** 1.5
    out["exp(-ar)"] = np.max(np.abs(e - ex)[ik]) / ex.max()
    layer = preset_layer("marble")
    back = plan.inverse(dipole.reflectance_hat(k, layer))
    exact = dipole.reflectance(r, layer)
    core = r < 20
    out["dipole inverse (rel, r<20)"] = np.max(np.abs(back / exact - 1)[:, core])
    f = np.exp(-r) * (1 + r)
    rt = plan.inverse(plan.forward(f))
    ir = (r > 1e-2) & (r < 1e1)
    out["round trip"] = np.max(np.abs(rt - f)[ir]) / f.max()
    F3 = dipole.reflectance_hat(k, layer)
    out["time inverse (3 ch)"] = median_time(lambda: plan.inverse(F3), repeat=50)
    return out


def main() -> None:
    print(f"machine: {machine()}")
    cases = [("qfht", "linear"), ("qfht", "cell"), ("qfht", "sampled"), ("fftlog", "linear")]
    results = {c: measure(*c) for c in cases}
    keys = list(next(iter(results.values())))
    print("| quantity | " + " | ".join(f"{m} ({kern})" if m == "qfht" else m for m, kern in cases) + " |")
    print("| --- " * (len(cases) + 1) + "|")
    for key in keys:
        vals = []
        for c in cases:
            v = results[c][key]
            vals.append(f"{v * 1e3:.3f} ms" if key.startswith("time") else f"{v:.2e}")
        print(f"| {key} | " + " | ".join(vals) + " |")


if __name__ == "__main__":
    main()
