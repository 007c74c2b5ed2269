"""The project's Monte Carlo side by side with MCML 1.2.2 on the same machine: time per packet and the totals.

MCML (Wang, Jacques & Zheng 1995) is not part of this repository and no build
recipe is kept here: build it yourself from its published C source with
``gcc -O3`` and pass the executable:

    .venv/bin/python benchmarks/bench_mcml.py --mcml /path/to/mcml --out benchmarks/reports/mcml.md
    [--photons 1000000]

For each stack the same number of packets is traced by MCML (one run, its
wall time around the process, input and output included: under 1% of the run
at 1e6 packets), by :func:`layerlux.profiles.montecarlo.simulate` (one grey
channel, numba compile excluded) and by the layered exact model's recorder
(:func:`layerlux.profiles.layered_mc.simulate_histories`, which also keeps
every exit).  Reported: the medians of ``--repeat`` runs, the ratio of
packets per second (ours / MCML's: above 1 is faster), and the diffuse
reflectance and transmittance of both, with our standard errors (MCML's
all-or-none rules and roulette are the same as ours, so the two agree within
the combined noise, about sqrt(2) x ours).
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from layerlux.profiles import Layer, LayerStack, layered_mc, montecarlo  # noqa: E402


def _cases():
    return [
        ("van de Hulst slab (a 0.9, g 0.75, tau 2, index-matched)",
         LayerStack((Layer(1.0, 2.25, 1.0, 0.2, g=0.75),))),
        ("coat 0.3 mm over 2 mm base, eta 1.4 / 1.33, g 0.8 / 0.5",
         LayerStack((Layer(0.05, 1.0, 1.4, 0.3, g=0.8), Layer(0.3, 2.0, 1.33, 2.0, g=0.5)))),
        ("skin-like three layers, eta 1.37, g 0.9 / 0 / 0.7",
         LayerStack((Layer(0.1, 1.0, 1.37, 1.0, g=0.9), Layer(0.1, 1.0, 1.37, 1.0, g=0.0),
                     Layer(0.2, 0.6, 1.37, 2.0, g=0.7)))),
    ]  # fmt: skip


def _mci(stack: LayerStack, photons: int, out_name: str) -> str:
    """An MCML input file for the stack: lengths in cm and coefficients in 1/cm (ours are mm and 1/mm)."""
    lines = ["1.0", "1", "", f"{out_name} A", f"{photons}", "0.01 0.01", "10 10 1", "", f"{len(stack.layers)}", "1.0"]
    for layer in stack.layers:
        mus = float(layer.sigma_s_prime[0]) / (1.0 - layer.g)
        d = 1e8 if layer.semi_infinite else layer.thickness / 10.0
        lines.append(f"{layer.eta} {10 * float(layer.sigma_a[0])} {10 * mus} {layer.g} {d}")
    lines.append("1.0")
    return "\n".join(lines) + "\n"


def _rat(mco: Path) -> tuple[float, float]:
    """(diffuse reflectance, transmittance) from MCML's RAT section."""
    text = mco.read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.startswith("RAT"))
    vals = [float(text[i + j].split()[0]) for j in range(1, 5)]
    return vals[1], vals[3]


def run_mcml(exe: str, stack: LayerStack, photons: int) -> tuple[float, float, float]:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "in.mci").write_text(_mci(stack, photons, "out.mco"))
        t0 = time.perf_counter()
        subprocess.run([exe, "in.mci"], cwd=d, check=True, capture_output=True, timeout=3600)
        dt = time.perf_counter() - t0
        rd, tt = _rat(d / "out.mco")
    return dt, rd, tt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mcml", required=True, help="path of an MCML 1.2.2 executable built with gcc -O3")
    ap.add_argument("--photons", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/reports/mcml.md")
    args = ap.parse_args(argv)
    exe = str(Path(args.mcml).resolve())
    if not Path(exe).is_file():
        sys.exit(f"--mcml: no executable at {args.mcml}")
    montecarlo.compile_kernel()
    layered_mc._compile()
    n = args.photons
    lines = ["# The project's Monte Carlo beside MCML 1.2.2", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             f"`benchmarks/bench_mcml.py`, {n:.3g} packets a run, median of {args.repeat} runs; MCML built with "
             "gcc -O3 from its published source (not kept here).", "",
             "| stack | MCML | ours (simulate) | ratio | recorder (layered exact) | ratio | Rd MCML / ours | Tt MCML / ours |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for name, stack in _cases():
        m = [run_mcml(exe, stack, n) for _ in range(args.repeat)]
        t_m = statistics.median(x[0] for x in m)
        ours = []
        for k in range(args.repeat):
            t0 = time.perf_counter()
            res = montecarlo.simulate(stack, n, seed=100 + k, n_r=10, n_theta=1)
            ours.append(time.perf_counter() - t0)
        rec = []
        for k in range(args.repeat):
            t0 = time.perf_counter()
            layered_mc.simulate_histories(stack, 0, n, seed=200 + k)
            rec.append(time.perf_counter() - t0)
        t_o, t_r = statistics.median(ours), statistics.median(rec)
        rd, tt = m[0][1], m[0][2]
        our_rd, our_rd_e = res.diffuse_reflectance[0], res.diffuse_reflectance_stderr[0]
        our_tt = res.diffuse_transmittance[0] + res.unscattered_transmittance[0]
        our_tt_e = math.hypot(res.diffuse_transmittance_stderr[0], res.unscattered_transmittance_stderr[0])
        lines.append(
            f"| {name} | {1e6 * t_m / n:.2f} us/packet | {1e6 * t_o / n:.2f} us | {t_m / t_o:.2f} | "
            f"{1e6 * t_r / n:.2f} us | {t_m / t_r:.2f} | {rd:.5f} / {our_rd:.5f} +- {our_rd_e:.5f} | "
            f"{tt:.5f} / {our_tt:.5f} +- {our_tt_e:.5f} |"
        )
        print(lines[-1], flush=True)
    lines += ["", "Ratio: MCML's time over ours (above 1: ours is faster per packet)."]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
