"""Knobs of the profile core: grid size, Hankel method, multipole pairs, thin-layer switch.

The stack for the first two is the one the 2-D FFT comparison has always used
(``benchmarks/bench_profile.py``): 0.5 mm of marble over semi-infinite skin1,
Jensen et al. (2001) coefficients.  Its profile is computed with
``layer_model="diffusion"`` (multipole over dipole), because that is the model
the slow references implement; the thin-layer model's accuracy is a matter
for Monte Carlo (the last table of this module).

Error measure of the profile tables: the largest relative error over the radii
that hold 99 % of the reference's energy, worst channel
(:func:`layerlux.bench._common.energy_window_error`), on 301 radii in
[0, 15] mm.  Times are for those same 301 radii.

Units: mm, mm^-2, seconds.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from layerlux.profiles import (
    Layer,
    LayerStack,
    effective_layers,
    energy_radius,
    grid_profiles,
    multipole,
    montecarlo,
    preset_layer,
    profile_grid,
    reference,
    reflectance,
    total_reflectance,
    total_transmittance,
)
from layerlux.profiles.adding import add_all
from layerlux.profiles.hankel import HankelPlan, log_grid
from layerlux.profiles.model import _layer_transforms, _resample

from ._common import Plot, Row, Section, Series, Table, energy_window_error, measure
from .baselines import fft2d_reflectance

__all__ = [
    "ProfileCase",
    "grid_reflectance",
    "radial_samples",
    "hankel_method",
    "multipole_and_thin",
    "BENCH_STACK",
]

BENCH_STACK = LayerStack((preset_layer("marble", 0.5), preset_layer("skin1")), name="marble 0.5 mm / skin1")
R_CHECK = np.linspace(0.0, 15.0, 301)
#: the self-convergence reference: QFHT on the library's span with 16x its points
DENSE_N = 65536
#: direct quadrature settings (r_max mm, k_max rad/mm) of the full reference.  Measured on
#: this stack: at (60, 60) the quadrature is 1.3e-4 from the dense QFHT, at (30, 80)
#: 1.5e-6 and at (30, 100) 1.5e-6 again, so k_max (the transform of the
#: 0.25 mm-deep source decays as e^{-k z_s}) is what limits it, and (30, 80) has converged.
QUADRATURE_REF = (30.0, 80.0)
FFT_HALF_WIDTH_MM = 40.0


def grid_reflectance(
    stack: LayerStack, r_mm, n: int, *, method: str = "qfht", kernel: str = "linear", layer_model: str = "diffusion"
) -> np.ndarray:
    """R(r_mm) as :func:`layerlux.profiles.reflectance` computes it, but on a
    log grid of ``n`` points over the library's own span (:func:`profile_grid`)
    and with the QFHT ``kernel`` selectable: the grid size is the knob.

    For a stack whose light sees only a half-space the library evaluates the
    dipole in space and has no grid; this function is for layered stacks.
    """
    span = profile_grid(stack)
    r_grid = log_grid(span[0], span[-1], n)
    plan = HankelPlan(r_grid, method=method, kernel=kernel)
    total = add_all(_layer_transforms(effective_layers(stack), plan.k, layer_model))
    # a radiant exitance is never negative: clip as the library does
    return _resample(r_grid, np.maximum(plan.inverse(total.R_down), 0.0), np.asarray(r_mm, dtype=float))


@dataclass(frozen=True)
class ProfileCase:
    """The benchmark stack, its check radii and its references.

    Attributes
    ----------
    reference : (3, n) float
        The most accurate profile this run can afford: direct quadrature
        (full run) or the dense QFHT (``--quick``, where the quadrature's
        ~15 s would be half the budget).
    dense : (3, n) float
        QFHT with :data:`DENSE_N` points.
    quadrature_time_s : float
        Wall time of the one quadrature run (nan in --quick).
    """

    stack: LayerStack
    r_mm: np.ndarray
    reference: np.ndarray
    reference_name: str
    dense: np.ndarray
    dense_name: str
    quadrature_time_s: float
    quadrature_vs_dense: float

    @classmethod
    def build(cls, *, quick: bool) -> "ProfileCase":
        stack, r = BENCH_STACK, R_CHECK
        dense = grid_reflectance(stack, r, DENSE_N)
        dense_name = f"QFHT n={DENSE_N}"
        if quick:
            return cls(stack, r, dense, dense_name + " (self-convergence)", dense, dense_name, math.nan, math.nan)
        rm, km = QUADRATURE_REF
        t0 = time.perf_counter()
        quad, _ = reference.stack_profiles(stack, r, r_max=rm, k_max=km)
        dt = time.perf_counter() - t0
        name = f"direct quadrature (r_max {rm:g} mm, k_max {km:g}/mm)"
        return cls(stack, r, quad, name, dense, dense_name, dt, energy_window_error(dense, quad, r))


def _fmt(x: float) -> str:
    return f"{x:.2e}"


def radial_samples(run) -> Section:
    case: ProfileCase = run.profile_case
    ns = (256, 512, 1024, 2048, 4096, 8192, 16384) + (() if run.quick else (32768,))
    repeat = 5 if run.quick else 20
    span = profile_grid(case.stack)
    default_n = span.size
    rows, pts = [], []
    for n in ns:
        t, k, R = measure(lambda: grid_reflectance(case.stack, case.r_mm, n), repeat=repeat)
        err = energy_window_error(R, case.reference, case.r_mm)
        extra = {"ln r step": f"{math.log(span[-1] / span[0]) / (n - 1):.5f}"}
        if not run.quick:
            extra[f"error vs {case.dense_name}"] = _fmt(energy_window_error(R, case.dense, case.r_mm))
        label = f"n = {n}" + (" (library default)" if n == default_n else "")
        rows.append(Row(label, t, k, err, case.reference_name, extra=extra))
        pts.append((t, err, str(n)))
    t, k, R = measure(lambda: reflectance(case.stack, case.r_mm, layer_model="diffusion"), repeat=repeat)
    lib = Row(
        f"reflectance() as shipped (n = {default_n})",
        t,
        k,
        energy_window_error(R, case.reference, case.r_mm),
        case.reference_name,
        extra={"ln r step": f"{math.log(span[-1] / span[0]) / (default_n - 1):.5f}"}
        | ({} if run.quick else {f"error vs {case.dense_name}": _fmt(energy_window_error(R, case.dense, case.r_mm))}),
    )
    series = Series("QFHT (linear kernel)", *zip(*[(p[0], p[1]) for p in pts]), point_labels=tuple(p[2] for p in pts))
    intro = (
        f"`profiles.reflectance` computes a layered profile on a log-spaced grid chosen from the stack's own "
        f"scales ({span[0]:.3g} to {span[-1]:.4g} mm for {case.stack.name}; the library picks n = {default_n}, "
        "a step of about 0.004 in ln r). Here the span is kept and the number of points varied. The QFHT's "
        "error falls with the square of the step until it meets the floor of the reference."
    )
    notes = []
    if not run.quick:
        notes.append(
            f"The dense QFHT ({case.dense_name}) and the direct quadrature agree to {_fmt(case.quadrature_vs_dense)}: "
            "two independent methods, so either is accurate to about that."
        )
    else:
        notes.append(
            "In --quick the reference is the QFHT itself on 16x the library's points (a self-convergence "
            "check); the full report measures against the independent direct quadrature."
        )
    table = Table(
        f"{case.stack.name}: R(r) on 301 radii in [0, 15] mm, layer_model='diffusion'",
        "max rel. error (99 % energy radii)",
        tuple(rows) + (lib,),
    )
    plot = Plot("grid", "Radial samples of the profile grid", "max relative error", (series,))
    return Section("grid", "Radial samples of the profile grid", intro, (table,), (plot,), tuple(notes))


def hankel_method(run) -> Section:
    case: ProfileCase = run.profile_case
    stack, r = case.stack, case.r_mm
    quick = run.quick
    repeat = 5 if quick else 20
    n_default = profile_grid(stack).size
    ref = case.reference
    rows: list[Row] = []
    families: dict[str, list[tuple[float, float, str]]] = {}

    def add(family, label, t, k, R, point):
        err = energy_window_error(R, ref, r)
        rows.append(Row(label, t, k, err, case.reference_name))
        families.setdefault(family, []).append((t, err, point))

    t, k, R = measure(lambda: reflectance(stack, r, layer_model="diffusion"), repeat=repeat)
    add("QFHT", f"QFHT, linear kernel (default), n = {n_default}", t, k, R, "linear")
    for kern, name in (("cell", "cell kernel"), ("sampled", "Siegman's point-sampled kernel")):
        t, k, R = measure(lambda: grid_reflectance(stack, r, n_default, kernel=kern), repeat=repeat)
        add("QFHT", f"QFHT, {name}, n = {n_default}", t, k, R, kern)
    t, k, R = measure(lambda: reflectance(stack, r, method="fftlog", layer_model="diffusion"), repeat=repeat)
    add("FFTLog", f"FFTLog (scipy.fft.fht), n = {n_default}", t, k, R, "")
    t, k, R = measure(lambda: grid_reflectance(stack, r, 4 * n_default, method="fftlog"), repeat=repeat)
    add("FFTLog", f"FFTLog, n = {4 * n_default}", t, k, R, "")

    # the quadrature costs ~ (r_max k_max)^2: --quick affords one small setting
    settings = ((20.0, 40.0),) if quick else ((20.0, 40.0), (30.0, 40.0), (30.0, 60.0))
    for rm, km in settings:
        t, k, (R, _) = measure(lambda: reference.stack_profiles(stack, r, r_max=rm, k_max=km), repeat=1, warmup=0)
        add("direct quadrature", f"direct quadrature, r_max {rm:g} mm, k_max {km:g}/mm", t, k, R, f"{rm:g}/{km:g}")
    if not quick:
        rm, km = QUADRATURE_REF
        rows.append(
            Row(
                f"direct quadrature, r_max {rm:g} mm, k_max {km:g}/mm (the reference)",
                case.quadrature_time_s,
                1,
                case.quadrature_vs_dense,
                f"{case.dense_name} (cross-check)",
            )
        )
        point = (case.quadrature_time_s, case.quadrature_vs_dense, f"{rm:g}/{km:g} (ref.)")
        families["direct quadrature"].append(point)

    sizes = ((256, 3), (512, 3)) if quick else ((512, 3), (1024, 3), (2048, 3))
    for n, reps in sizes:
        t, k, R = measure(lambda: fft2d_reflectance(stack, r, n, FFT_HALF_WIDTH_MM), repeat=reps, warmup=0)
        pitch_um = 2e3 * FFT_HALF_WIDTH_MM / n
        add("2-D FFT baseline", f"2-D FFT baseline {n}x{n}, pitch {pitch_um:.0f} um", t, k, R, f"{n}")

    series = tuple(
        Series(fam, tuple(p[0] for p in pts), tuple(p[1] for p in pts), point_labels=tuple(p[2] for p in pts))
        for fam, pts in families.items()
    )
    ours = rows[0].time_s
    rows = [dataclasses.replace(row, extra={"time / QFHT default": f"{row.time_s / ours:,.1f}x"}) for row in rows]
    intro = (
        "The inverse Hankel transform that takes the stack's closed-form transfer functions back to R(r): "
        "Siegman's quasi-fast Hankel transform with product integration (the default; its kernel variants "
        "too), Hamilton's FFTLog, the slow direct Gauss-Legendre quadrature of `profiles/reference.py` (which "
        "also computes the layer profiles in space and transforms them, nothing in closed form), and the 2-D "
        f"FFT method of Donner & Jensen 2005 (profiles on an N x N pixel square {2 * FFT_HALF_WIDTH_MM:g} mm "
        "wide, five FFTs, adding per frequency, one inverse FFT)."
    )
    table = Table(
        f"{stack.name}: R(r) on 301 radii in [0, 15] mm, layer_model='diffusion'",
        "max rel. error (99 % energy radii)",
        tuple(rows),
        note="FFT and quadrature timings run on one thread; the quadrature's J0 matrix products may use BLAS threads.",
    )
    plot = Plot("hankel", "Hankel method", "max relative error", series)
    return Section("hankel", "The Hankel method", intro, (table,), (plot,))


# -- multipole pairs and the thin-layer switch -------------------------------------------------
PAIR_SLAB = preset_layer("skimmilk", 2.0)
THIN_ALBEDO = 0.9
THIN_ETA = 1.4
THIN_SIGMA_T_PRIME = 2.0  # mm^-1


def _slab(tau: float) -> LayerStack:
    """A slab in air of optical thickness tau = sigma_t' d, albedo' 0.9, eta 1.4, g = 0."""
    a = THIN_ALBEDO
    layer = Layer((1 - a) * THIN_SIGMA_T_PRIME, a * THIN_SIGMA_T_PRIME, THIN_ETA, tau / THIN_SIGMA_T_PRIME)
    return LayerStack((layer,), name=f"slab tau {tau:g}")


def multipole_and_thin(run) -> Section:
    quick = run.quick
    layer = PAIR_SLAB
    stack = LayerStack((layer,), name="skim milk, 2 mm slab in air")
    r_hi = 1.5 * float(np.max(energy_radius(stack, 0.999)))
    r = np.linspace(0.0, r_hi, 301)
    repeat = 5 if quick else 20
    ref_tol = 1e-12
    R_ref, T_ref, n_ref = multipole.profiles(r, layer, tol=ref_tol, max_pairs=100000)
    ref_name = f"spatial multipole, tol {ref_tol:g} ({n_ref} pairs)"

    def err(R, T):
        return max(energy_window_error(R, R_ref, r), energy_window_error(T, T_ref, r))

    rows, pts_fixed, pts_tol = [], [], []
    for m in (0, 1, 2, 4, 8, 16):
        t, k, (R, T, n) = measure(lambda: multipole.profiles(r, layer, tol=1e-300, max_pairs=m), repeat=repeat)
        e = err(R, T)
        rows.append(Row(f"{m} image pairs each side (fixed)", t, k, e, ref_name))
        pts_fixed.append((t, e, str(m)))
    for tol in (1e-2, 1e-3, 1e-4, 1e-6, 1e-8):
        t, k, (R, T, n) = measure(lambda: multipole.profiles(r, layer, tol=tol), repeat=repeat)
        e = err(R, T)
        label = f"adaptive, tol {tol:g} -> {n} pairs" + (" (library default tol)" if tol == 1e-6 else "")
        rows.append(Row(label, t, k, e, ref_name))
        pts_tol.append((t, e, f"{tol:g}"))

    def hankel_path():
        rg, R, T = grid_profiles(stack, layer_model="diffusion")
        return _resample(rg, R, r), _resample(rg, T, r)

    t, k, (R, T) = measure(hankel_path, repeat=repeat)
    e_h = err(R, T)
    rows.append(Row("Hankel domain: all pairs in closed form + QFHT (what reflectance() does)", t, k, e_h, ref_name))
    pairs_table = Table(
        f"{stack.name}: R(r) and T(r) on 301 radii in [0, {r_hi:.3g}] mm, multipole only",
        "max rel. error of R and T (99 % energy radii)",
        tuple(rows),
    )

    # -- the thin-layer switch against Monte Carlo --------------------------------------
    taus = (0.1, 0.5, 2.0, 10.0) if quick else (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
    photons = 30_000 if quick else 300_000  # one traced channel: the grey slab's three are copies
    models = ("diffusion", "thin", "auto")
    thin_rows = []
    per_model: dict[str, list[tuple[float, float, float, str]]] = {m: [] for m in models}
    for tau in taus:
        slab = _slab(tau)
        res = montecarlo.simulate(slab, photons, seed=11)
        # per unit power entering (the models' convention); the slab is grey, so the
        # simulator traced one channel (the others are copies of it)
        ent = 1.0 - res.specular_reflectance[0]
        R_mc = float(res.diffuse_reflectance[0] / ent)
        T_mc = float(res.total_transmittance[0] / ent)
        R_se = float(res.diffuse_reflectance_stderr[0] / ent)
        T_se = float(res.total_transmittance_stderr[0] / ent)
        mc_name = f"Monte Carlo, {photons} packets: R {R_mc:.4f} +/- {R_se:.4f}, T {T_mc:.4f} +/- {T_se:.4f}"
        for m in models:
            t, k, _ = measure(lambda: grid_profiles(slab, layer_model=m), repeat=repeat)
            Rm = float(total_reflectance(slab, layer_model=m)[0])
            Tm = float(total_transmittance(slab, layer_model=m)[0])
            e = max(abs(Rm - R_mc), abs(Tm - T_mc))
            thin_rows.append(
                Row(
                    f"tau {tau:g}, layer_model={m!r}",
                    t,
                    k,
                    e,
                    mc_name,
                    error_bar=max(R_se, T_se),
                    extra={"model R": f"{Rm:.4f}", "model T": f"{Tm:.4f}"},
                )
            )
            per_model[m].append((t, e, max(R_se, T_se), f"{tau:g}"))
    thin_table = Table(
        f"Slabs in air, albedo' {THIN_ALBEDO:g}, eta {THIN_ETA:g}, g = 0, sigma_t' {THIN_SIGMA_T_PRIME:g}/mm; "
        "tau = sigma_t' d",
        "max(|R - R_MC|, |T - T_MC|) of the totals",
        tuple(thin_rows),
        time_name="median time of R(r), T(r)",
        note="T includes the unscattered light. Error bar: the larger Monte Carlo standard error of R and T.",
    )
    plots = (
        Plot(
            "multipole_pairs",
            "Multipole image pairs (skim milk slab)",
            "max relative error of R, T",
            (
                Series(
                    "fixed pair count", *zip(*[p[:2] for p in pts_fixed]), point_labels=tuple(p[2] for p in pts_fixed)
                ),
                Series("adaptive tol", *zip(*[p[:2] for p in pts_tol]), point_labels=tuple(p[2] for p in pts_tol)),
                Series("Hankel domain, closed form", (t,), (e_h,), style="s"),
            ),
        ),
        Plot(
            "thin_layer",
            "Thin-layer switch against Monte Carlo (points: tau)",
            "max |total - MC| of R and T",
            tuple(
                Series(
                    f"layer_model={m!r}",
                    tuple(p[0] for p in pts),
                    tuple(p[1] for p in pts),
                    error_bars=tuple(p[2] for p in pts),
                    point_labels=tuple(p[3] for p in pts),
                    style="o",
                )
                for m, pts in per_model.items()
            ),
        ),
    )
    intro = (
        "A finite slab's multipole (Donner & Jensen 2005, eq. 8-10) is an infinite sum of image-source pairs. "
        "Evaluated in space it must be truncated (by a pair count or a tolerance on the last pair's energy); "
        "in the Hankel domain each sum is a geometric series and the library sums it exactly, then pays one "
        "inverse transform. The thin-layer switch picks, per layer, the multipole ('diffusion'), the two-flux "
        "thin-layer model ('thin') or a blend by optical thickness ('auto', the default); its error is "
        "measured against Monte Carlo totals."
    )
    return Section("multipole", "Multipole pairs and the thin-layer switch", intro, (pairs_table, thin_table), plots)
