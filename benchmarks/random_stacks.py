"""Random valid stacks through every public function of layerlux.profiles that takes a stack.

Draws N random stacks (1-3 layers) from a seeded numpy RNG and runs each one
through the public stack-level functions, counting per function (and model):
calls, exceptions by type, non-finite outputs, negative outputs, totals
outside [0, 1], R + T > 1 + RT_TOL, outputs of the wrong shape, warnings (by
category, recorded, not raised) and the wall time (median and total).  The
first failing stacks of every category are written as Python expressions that
rebuild them exactly (float repr round-trips).

Ranges (as tests/test_properties.py): sigma_a log-uniform in [1e-6, 1e3]
mm^-1, sigma_s' log-uniform in [1e-4, 1e4] mm^-1 (per channel, independent),
eta uniform in [1, 3] (5% exactly 1), g uniform in [0, 0.95] (5% exactly 0),
thickness log-uniform in [1e-4, 1e3] mm, the last layer semi-infinite with
probability 1/2.  A quarter of the layers are "extreme" draws instead:
reduced albedo a' = 1 - 10^U(-6, -1) or 10^U(-6, -1), optical thickness
sigma_t' d log-uniform in [1e-4, 1e4], sigma_t' log-uniform in [1e-3, 1e4],
and 1 in 40 of them has sigma_a = 0 in one channel (albedo exactly 1, allowed
by Layer: sigma_a >= 0).

Models.  Every stack: model="diffusion".  model="auto" wherever auto is
served by the half-space tables or falls back to diffusion (cheap).  Stacks for
which "auto" would run the Monte Carlo (layered or finite stacks, and
half-spaces outside the tables' eta / g range) are not run under "auto" in
the bulk loop; instead MC_SAMPLE of them (with an estimated cost under
MC_EVENTS_CAP scattering events per channel, so that the subsample takes
minutes, not hours) are run with model="exact".  The public API has no
photon-count option, so the Monte Carlo runs with its default packets.

    .venv/bin/python benchmarks/random_stacks.py --n 10000 [--seed S] [--mc 20]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import traceback
import warnings
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine
from layerlux.profiles import (
    Layer,
    LayerStack,
    layered_mc,
)

from layerlux import profiles as P

#: tolerance on R + T <= 1 (per channel)
RT_TOL = 1e-3
#: Monte Carlo subsample size and the cap on its estimated cost per channel
MC_SAMPLE = 20
MC_EVENTS_CAP = 1.5e7
#: output radii, mm: 0, then 1e-4 .. 1e3
RADII = np.concatenate([[0.0], np.geomspace(1e-4, 1e3, 29)])
#: how many failing stacks to keep per category
KEEP = 5

REPORT = Path(__file__).resolve().parent / "reports" / "random_stacks.md"


# -- drawing ------------------------------------------------------------------------------------
def _logu(rng, lo, hi, size=None):
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size))


def draw_layer(rng, last: bool) -> dict:
    semi = last and rng.random() < 0.5
    eta = 1.0 if rng.random() < 0.05 else float(rng.uniform(1.0, 3.0))
    g = 0.0 if rng.random() < 0.05 else float(rng.uniform(0.0, 0.95))
    if rng.random() < 0.25:
        # extreme: albedo near 0 or near 1, optical thickness 1e-4 .. 1e4
        st = _logu(rng, 1e-3, 1e4, 3)
        if rng.random() < 0.5:
            a = 1.0 - 10.0 ** rng.uniform(-6, -1, 3)
        else:
            a = 10.0 ** rng.uniform(-6, -1, 3)
        ssp = np.clip(a * st, 1e-4, 1e4)
        sa = np.clip((1.0 - a) * st, 1e-6, 1e3)
        if rng.random() < 1 / 40:
            sa[rng.integers(3)] = 0.0
        tau = _logu(rng, 1e-4, 1e4)
        d = float(np.clip(tau / float(np.mean(sa + ssp)), 1e-4, 1e3))
        kind = "extreme"
    else:
        sa = _logu(rng, 1e-6, 1e3, 3)
        ssp = _logu(rng, 1e-4, 1e4, 3)
        d = float(_logu(rng, 1e-4, 1e3))
        kind = "uniform"
    return dict(sigma_a=[float(x) for x in sa], sigma_s_prime=[float(x) for x in ssp], eta=eta,
                thickness=math.inf if semi else d, g=g, kind=kind)  # fmt: skip


def draw_stack(rng) -> list[dict]:
    n = int(rng.integers(1, 4))
    return [draw_layer(rng, i == n - 1) for i in range(n)]


def build(params: list[dict]) -> LayerStack:
    return LayerStack(tuple(Layer(p["sigma_a"], p["sigma_s_prime"], p["eta"], p["thickness"], g=p["g"]) for p in params))


def stack_repr(params: list[dict]) -> str:
    def th(x):
        return "math.inf" if math.isinf(x) else repr(x)

    parts = [f"Layer({p['sigma_a']!r}, {p['sigma_s_prime']!r}, eta={p['eta']!r}, thickness={th(p['thickness'])}, g={p['g']!r})"
             for p in params]  # fmt: skip
    return "LayerStack((" + ", ".join(parts) + ",))"


# -- bookkeeping --------------------------------------------------------------------------------
class Stats:
    def __init__(self):
        self.calls = Counter()
        self.exc = defaultdict(Counter)  # fn -> exception type -> count
        self.cat = defaultdict(Counter)  # fn -> category -> count
        self.warn = defaultdict(Counter)  # fn -> warning category -> count
        self.times = defaultdict(list)
        self.examples = defaultdict(list)  # category -> [(fn, params, detail)]
        self.max_rt_excess = defaultdict(lambda: -math.inf)

    def example(self, category, fn, params, detail):
        key = category
        if len(self.examples[key]) < KEEP and all(p is not params for _, p, _ in self.examples[key]):
            self.examples[key].append((fn, params, detail))

    def flag(self, fn, category, params, detail):
        self.cat[fn][category] += 1
        self.example(f"{category}", fn, params, f"{fn}: {detail}")


def _arrays(out):
    if isinstance(out, tuple):
        return list(out)
    return [out]


def run_one(stats: Stats, fn_key: str, call, params, *, expect_shape=None, unit_interval=False, check=True):
    stats.calls[fn_key] += 1
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = call()
            err = None
        except Exception as exc:  # noqa: BLE001 - counting every kind is the point
            out, err = None, exc
    stats.times[fn_key].append(time.perf_counter() - t0)
    for w in caught:
        stats.warn[fn_key][w.category.__name__] += 1
        stats.example(f"warning {w.category.__name__}", fn_key, params, f"{fn_key}: {str(w.message)[:200]}")
    if err is not None:
        name = type(err).__name__
        stats.exc[fn_key][name] += 1
        tb = traceback.extract_tb(err.__traceback__)[-1]
        where = f"{Path(tb.filename).name}:{tb.lineno}"
        stats.example(f"exception {name}", fn_key, params, f"{fn_key}: {name}: {str(err)[:200]} (at {where})")
        return None
    if not check:
        return out
    for a in _arrays(out):
        a = np.asarray(a, dtype=float)
        if not np.all(np.isfinite(a)):
            bad = a[~np.isfinite(a)]
            stats.flag(fn_key, "non-finite", params, f"{int(bad.size)} non-finite values, e.g. {bad.flat[0]!r}")
            break
    for a in _arrays(out):
        a = np.asarray(a, dtype=float)
        if np.any(a < 0):
            stats.flag(fn_key, "negative", params, f"min {float(np.nanmin(a)):.6g}")
            break
    if expect_shape is not None and np.shape(out) != expect_shape:
        stats.flag(fn_key, "wrong shape", params, f"shape {np.shape(out)}, expected {expect_shape}")
    if unit_interval:
        a = np.asarray(out, dtype=float)
        if np.any(a > 1.0) or np.any(a < 0.0):
            stats.flag(fn_key, "outside [0,1]", params, f"values {a.tolist()}")
    return out


def check_rt(stats: Stats, key: str, R, T, params):
    if R is None or T is None:
        return
    stats.calls[key] += 1
    s = np.asarray(R, float) + np.asarray(T, float)
    excess = float(np.nanmax(s) - 1.0)
    if np.isfinite(excess):
        stats.max_rt_excess[key] = max(stats.max_rt_excess[key], excess)
    if np.any(s > 1.0 + RT_TOL):
        stats.flag(key, "R+T>1", params, f"R {np.asarray(R).tolist()} + T {np.asarray(T).tolist()} = {s.tolist()}")


def run_stack(stats: Stats, stack: LayerStack, params, rng, model: str):
    """The model-dependent functions under one model; returns nothing."""
    n = RADII.size
    view = 0.0 if rng.random() < 0.5 else float(rng.uniform(0.0, 80.0))
    R = run_one(stats, f"total_reflectance[{model}]", lambda: P.total_reflectance(stack, model=model), params,
                expect_shape=(3,), unit_interval=True)  # fmt: skip
    T = run_one(stats, f"total_transmittance[{model}]", lambda: P.total_transmittance(stack, model=model), params,
                expect_shape=(3,), unit_interval=True)  # fmt: skip
    check_rt(stats, f"R+T[{model}]", R, T, params)
    run_one(stats, f"reflectance[{model}]", lambda: P.reflectance(stack, RADII, model=model), params, expect_shape=(3, n))
    run_one(stats, f"transmittance[{model}]", lambda: P.transmittance(stack, RADII, model=model), params,
            expect_shape=(3, n))  # fmt: skip
    run_one(stats, f"radiance[{model}]", lambda: P.radiance(stack, RADII, view_deg=view, model=model), params,
            expect_shape=(3, n))  # fmt: skip
    run_one(stats, f"radiance_peak[{model}]", lambda: P.radiance_peak(stack, model=model), params,
            expect_shape=(3,), unit_interval=True)  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mc", type=int, default=MC_SAMPLE, help="Monte Carlo subsample size")
    ap.add_argument("--report", type=Path, default=REPORT)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    stats = Stats()
    mc_pool = []
    kinds = Counter()
    t_start = time.perf_counter()
    for i in range(args.n):
        params = draw_stack(rng)
        kinds[f"{len(params)} layer(s), {'semi-infinite' if math.isinf(params[-1]['thickness']) else 'finite'}"] += 1
        try:
            stack = build(params)
        except Exception as exc:  # noqa: BLE001
            stats.calls["LayerStack(...)"] += 1
            stats.exc["LayerStack(...)"][type(exc).__name__] += 1
            stats.example(f"exception {type(exc).__name__}", "LayerStack(...)", params, str(exc)[:200])
            continue
        run_one(stats, "models_used[diffusion]", lambda: P.models_used(stack, "diffusion"), params, check=False)
        used = run_one(stats, "models_used[auto]", lambda: P.models_used(stack, "auto"), params, check=False)
        run_one(stats, "effective_layers", lambda: P.effective_layers(stack), params, check=False)
        run_one(stats, "profile_grid", lambda: P.profile_grid(stack), params)
        run_one(stats, "grid_profiles", lambda: P.grid_profiles(stack), params)
        run_one(stats, "energy_radius", lambda: P.energy_radius(stack), params, expect_shape=(3,))
        run_one(stats, "choose_r_max", lambda: P.choose_r_max(stack), params)
        run_stack(stats, stack, params, rng, "diffusion")
        if used is None:
            continue
        if used[0][0] == "exact (Monte Carlo)":
            try:
                est = layered_mc.events_estimate(stack)
            except Exception:  # noqa: BLE001
                est = math.inf
            if est <= MC_EVENTS_CAP:
                mc_pool.append((params, stack))
            stats.calls["(auto would run the MC: not run in the bulk loop)"] += 1
        else:
            run_stack(stats, stack, params, rng, "auto")
        if (i + 1) % 500 == 0:
            print(f"{i + 1} stacks, {time.perf_counter() - t_start:.0f} s", flush=True)
    t_bulk = time.perf_counter() - t_start
    # the Monte Carlo subsample
    picked = []
    if mc_pool and args.mc > 0:
        idx = rng.choice(len(mc_pool), size=min(args.mc, len(mc_pool)), replace=False)
        picked = [mc_pool[int(k)] for k in sorted(idx)]
    t_mc0 = time.perf_counter()
    for params, stack in picked:
        run_stack(stats, stack, params, rng, "exact")
        print(f"MC stack done, {time.perf_counter() - t_mc0:.0f} s", flush=True)
    t_mc = time.perf_counter() - t_mc0
    write_report(args, stats, kinds, t_bulk, t_mc, len(mc_pool), len(picked))
    print(f"wrote {args.report}")


def write_report(args, stats: Stats, kinds, t_bulk, t_mc, pool, picked):
    lines = [
        "# Random valid stacks through the profiles API",
        "",
        f"`.venv/bin/python benchmarks/random_stacks.py --n {args.n} --seed {args.seed} --mc {args.mc}`",
        "",
        f"- machine: {machine()} (shared with another job: times are indicative)",
        f"- N = {args.n} stacks, seed {args.seed}; bulk loop {t_bulk:.0f} s, Monte Carlo subsample {t_mc:.0f} s "
        f"({picked} stacks with model='exact', drawn from {pool} stacks on which 'auto' takes the Monte Carlo "
        f"and whose estimated cost is <= {MC_EVENTS_CAP:.1e} events per channel)",
        "- stacks drawn: " + ", ".join(f"{k}: {v}" for k, v in sorted(kinds.items())),
        "- radii: 0 and 29 log-spaced from 1e-4 to 1e3 mm; radiance view 0 deg or uniform in [0, 80) deg",
        f"- R+T tolerance: {RT_TOL:g} per channel",
        "",
        "Columns: calls; exceptions (by type); non-finite (any output value NaN/inf); negative (any output "
        "< 0); outside [0,1] (totals and radiance_peak); R+T>1 (rows `R+T[...]`, with the largest excess "
        "seen); wrong shape; warnings (by category, recorded); median and total wall time.",
        "",
        "| function | calls | exceptions | non-finite | negative | outside [0,1] | R+T>1 | wrong shape | warnings | median ms | total s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for fn in stats.calls:
        exc = ", ".join(f"{k} {v}" for k, v in stats.exc[fn].most_common()) or "0"
        warn = ", ".join(f"{k} {v}" for k, v in stats.warn[fn].most_common()) or "0"
        c = stats.cat[fn]
        t = stats.times.get(fn, [])
        med = f"{1e3 * statistics.median(t):.2f}" if t else "-"
        tot = f"{sum(t):.1f}" if t else "-"
        rt = str(c["R+T>1"])
        if fn.startswith("R+T"):
            rt += f" (max excess {stats.max_rt_excess[fn]:.3g})"
        lines.append(f"| {fn} | {stats.calls[fn]} | {exc} | {c['non-finite']} | {c['negative']} | {c['outside [0,1]']} | "
                     f"{rt} | {c['wrong shape']} | {warn} | {med} | {tot} |")  # fmt: skip
    lines += ["", "## First failing stacks per category", "",
              "Each: the function, what went wrong, and the stack (paste into Python after "
              "`import math; from layerlux.profiles import Layer, LayerStack`).", ""]  # fmt: skip
    if not stats.examples:
        lines.append("None.")
    for category in sorted(stats.examples):
        lines += [f"### {category}", ""]
        for fn, params, detail in stats.examples[category]:
            kinds = "/".join(p["kind"] for p in params)
            lines += [f"- {detail} [{kinds}]", "", "  ```python", f"  {stack_repr(params)}", "  ```", ""]
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
