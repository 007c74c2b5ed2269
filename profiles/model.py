"""R(r) and T(r) of a whole LayerStack: the public entry points of the core.

Units: r in mm, R(r) and T(r) in mm^-2 per unit power entering the top face
(the Fresnel loss of the incident beam itself is not included, as in Jensen et
al. 2001; multiply by :func:`layerlux.profiles.fresnel.normal_transmittance`
for a collimated beam through a mismatched surface).  2 pi int r R(r) dr is the
total diffuse reflectance.  Outputs are (3, n), channel first.

What is modelled is only what the stack requires:

* a single semi-infinite layer is the dipole, evaluated directly in space;
* a single finite layer is the multipole with all image pairs (or the
  thin-layer model), summed exactly in the Hankel domain and transformed back
  once (no adding);
* a finite layer thinner than a few transport mean free paths is modelled by
  the two-flux thin-layer model (:mod:`layerlux.profiles.thin_layer`),
  blended smoothly into the multipole as its optical thickness grows;
* otherwise each layer's transforms come in closed form (the dipole and
  multipole terms are exponentials in q = sqrt(sigma_tr^2 + k^2)), they are
  added bottom-up in the Hankel domain (:mod:`layerlux.profiles.adding`) and
  one inverse transform gives R(r) (and T(r) for a finite stack);
* a finite layer with sigma_tr d >= 20 in every channel is optically thick:
  light that reaches its bottom face is attenuated by e^-20 ~ 2e-9 on the way
  down alone, so it is treated as semi-infinite and the layers below it are
  dropped (T(r) is then zero to about 2e-9 of the incident power).

The radial grid is chosen from the stack's own scales (:func:`profile_grid`);
results on the caller's radii are interpolated from it in log R - log r.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from . import dipole, multipole, thin_layer
from . import exact as _exact
from .choices import LAYER_MODELS, MODELS
from .adding import LayerTransforms, add_all
from .fresnel import interface_etas, normal_transmittance
from .hankel import HankelPlan, log_grid
from .dipole import _as_radii
from .layer import Layer, LayerStack, as_stack

__all__ = [
    "reflectance",
    "transmittance",
    "radiance",
    "radiance_peak",
    "models_used",
    "MODELS",
    "total_reflectance",
    "total_transmittance",
    "profile_grid",
    "grid_profiles",
    "energy_radius",
    "effective_layers",
    "OPTICALLY_THICK",
    "ProfileValidityWarning",
]

#: sigma_tr * thickness above which a finite layer is treated as semi-infinite.
OPTICALLY_THICK = 20.0
#: log step of the radial grid; the QFHT's error scales with its square
_DLN = 0.004
#: the coarser step for spans that 8192 points at _DLN cannot cover
_DLN_WIDE = 0.006
_N_MIN, _N_MAX = 1024, 8192


def effective_layers(stack: LayerStack) -> list[tuple[Layer, float, float | None]]:
    """The layers that the light can see, with (eta_top, eta_bottom) of each.

    Top-down, stopping at the first optically thick layer, which is returned as
    semi-infinite (``eta_bottom`` None).
    """
    stack = as_stack(stack)
    out = []
    for layer, (eta_top, eta_bottom) in zip(stack.layers, interface_etas(stack)):
        if not layer.semi_infinite and np.all(layer.sigma_tr * layer.thickness >= OPTICALLY_THICK):
            out.append((layer.replace(thickness=math.inf), eta_top, None))
            break
        out.append((layer, eta_top, eta_bottom))
    return out


def profile_grid(stack: LayerStack, r_mm=None) -> np.ndarray:
    """The log-spaced radial grid (mm) on which the stack's profiles are computed.

    From the stack's own optical scales: the low end is 1e-3 of the smallest
    source depth or source-to-face distance (below it every profile is flat),
    the high end 40 diffusion lengths 1/sigma_tr of the most translucent layer
    (where the profile has fallen by about e^-40), or 1e5 transport mean free
    paths where a layer does not absorb and the profile decays only as a power
    law.  Radii beyond it get R = 0 (the profile is below ~1e-15 of its peak
    there).  The step is 0.004 in ln r, whatever the stack (0.006 for spans
    that 8192 points cannot cover), and the point count a power of two from
    1024 to 8192; the points to spare extend the grid below the low end.  A fixed
    step keeps the QFHT's kernel, which depends on the step and the point
    count only, shared by all stacks with the same count: a material edit or
    a new trial in a fit reuses it instead of computing it again (~20 ms).
    ``r_mm`` is accepted for API symmetry and validated, but does not move
    the grid.
    """
    if r_mm is not None:
        _as_radii(r_mm)
    eff = effective_layers(stack)
    small = []
    large = []
    for layer, eta_top, eta_bottom in eff:
        if layer.semi_infinite:
            small.append(layer.mfp)
        else:
            z_s, zb0, zbd, d = multipole.geometry(layer, eta_top=eta_top, eta_bottom=eta_bottom)
            small.extend([z_s, d - z_s])
            large.append(np.full(3, d))
        large.append(layer.mfp)
        s = layer.sigma_tr
        large.append(np.where(s > 0, 40.0 / np.where(s > 0, s, 1.0), 1e5 * layer.mfp))
    r_lo = 1e-3 * float(np.min(np.concatenate(small)))
    r_hi = float(np.max(np.concatenate(large)))
    span = math.log(r_hi / r_lo)
    dln = _DLN if span <= _DLN * (_N_MAX - 1) else _DLN_WIDE
    n = int(2 ** math.ceil(math.log2(max(span / dln + 1.0, 2.0))))
    n = min(max(n, _N_MIN), _N_MAX)
    if (n - 1) * dln < span:
        # beyond what N_MAX points cover at the coarser step the top is cut: such a
        # request is far outside where any energy remains
        return log_grid(r_lo, r_lo * math.exp(dln * (n - 1)), n)
    # the spare points go below r_lo, where the profile is flat: above r_hi the
    # transform's noise floor, weighted by r^2, would add up to visible energy
    return log_grid(r_hi * math.exp(-dln * (n - 1)), r_hi, n)



def _layer_transforms(eff, k: np.ndarray, layer_model: str = "auto") -> list[LayerTransforms]:
    """Hankel-domain transforms of every effective layer on frequencies k.

    Finite layers: the multipole ("diffusion"), the re-parameterised two-flux
    model ("thin", :mod:`layerlux.profiles.thin_layer`), or ("auto") a blend
    of the two weighted by :func:`thin_layer.diffusion_weight`, smooth in the
    layer's optical thickness.
    """
    if layer_model not in LAYER_MODELS:
        raise ValueError(f"layer_model must be one of {LAYER_MODELS}, got {layer_model!r}")
    out = []
    for i, (layer, eta_top, eta_bottom) in enumerate(eff):
        if layer.semi_infinite:
            R = dipole.reflectance_hat(k, layer, eta=eta_top)
            out.append(LayerTransforms(R, np.zeros_like(R)))
            continue
        w = _multipole_weight(layer, layer_model)
        parts = np.zeros((4, 3, k.size))
        if np.any(w > 0):
            R, T = multipole.hat(k, layer, eta_top=eta_top, eta_bottom=eta_bottom)
            Ru, Tu = multipole.hat(k, layer, eta_top=eta_bottom, eta_bottom=eta_top)
            parts += w[None, :, None] * np.stack([R, T, Ru, Tu])
        if np.any(w < 1):
            thin = thin_layer.transforms(k, layer, eta_top=eta_top, eta_bottom=eta_bottom, top_of_stack=(i == 0))
            parts += (1.0 - w)[None, :, None] * np.stack(thin)
        out.append(LayerTransforms(*parts))
    return out


def _multipole_weight(layer: Layer, layer_model: str) -> np.ndarray:
    """(3,) weight of a finite layer's multipole against its thin-layer model (1 - it): 1 for "diffusion", 0 for
    "thin", :func:`thin_layer.diffusion_weight` for "auto"."""
    if layer_model == "auto":
        return thin_layer.diffusion_weight(layer)
    return np.ones(3) if layer_model == "diffusion" else np.zeros(3)


def grid_profiles(stack: LayerStack, r_mm=None, *, method: str = "qfht", layer_model: str = "auto"):
    """R and T of the stack on its own log grid (:func:`profile_grid`).

    Returns
    -------
    r_grid : (N,) float, mm
    R, T : (3, N) float, mm^-2
    """
    stack = as_stack(stack)
    r_grid = profile_grid(stack, r_mm)
    eff = effective_layers(stack)
    if len(eff) == 1 and eff[0][0].semi_infinite:
        layer, eta_top, _ = eff[0]
        R = dipole.reflectance(r_grid, layer, eta=eta_top)
        return r_grid, R, np.zeros_like(R)
    plan = HankelPlan(r_grid, method=method)
    total = add_all(_layer_transforms(eff, plan.k, layer_model))
    # the leading thin layers' own reflection is a sum of Gaussians in closed form: inverted analytically, it
    # leaves the transform the rest of the profile, whose dynamic range it can hold (see _thin_run_reflection).
    # The top layer's alone first; the thin layers below it too only when the profile then misses energy (its
    # integral against the transform at the grid's lowest k, which is the total to (k_min r)^2): their sums grow
    # with every layer (7 and 24 terms for two and three) and are seldom needed
    R, lost = _invert_reflection(plan, r_grid, total.R_down, _thin_run_reflection(eff, layer_model, further=False))
    energy = np.trapezoid(2.0 * np.pi * r_grid**2 * R, np.log(r_grid), axis=1)
    k0 = total.R_down[:, 0]
    if np.any(np.abs(energy - k0) > 1e-3 * np.abs(k0)):
        spike = _thin_run_reflection(eff, layer_model, further=True)
        if len(spike) > 1:
            R, lost = _invert_reflection(plan, r_grid, total.R_down, spike)
    if eff[-1][0].semi_infinite:  # nothing comes out of the bottom
        T = np.zeros_like(R)
    else:
        T, lost_T = _clip_negative(r_grid, _cut_floor(plan.inverse(total.T_down)))
        lost = max(lost, lost_T)
    if lost > NEGATIVE_LOBE_WARN:
        warnings.warn(
            f"the diffusion profile of {stack.label} is negative over part of its range "
            f"(Donner & Jensen's flux from a multipole layer about a mean free path thick with "
            f"unequal boundary conditions); clipped at zero, {100 * lost:.2g}% of the energy",
            ProfileValidityWarning,
            stacklevel=3,
        )
    return r_grid, R, T


class ProfileValidityWarning(UserWarning):
    """The diffusion model is being used outside the range where it is sound."""


#: fraction of a profile's energy in negative lobes above which a warning is given
NEGATIVE_LOBE_WARN = 1e-3


def _invert_reflection(plan: HankelPlan, r_grid: np.ndarray, R_hat: np.ndarray, spike: dict):
    """(R(r) on r_grid, the clipped fraction): the transform less ``spike`` (a sum of Gaussians {c: amplitude}),
    inverted, its floor cut and negative lobes clipped, plus the spike in closed form."""
    if not spike:
        return _clip_negative(r_grid, _cut_floor(plan.inverse(R_hat)))
    c = np.array(list(spike))
    amp = np.array(list(spike.values()))  # (terms, 3)
    rest = R_hat - amp.T @ np.exp(-c[:, None] * plan.k[None, :] ** 2)
    # what the subtraction leaves at rounding level is cancellation, not profile (a coat whose own reflection is
    # all of it leaves 1e-17 of noise, which the inverse would read as half negative)
    rest[np.abs(rest) <= 1e-13 * np.max(np.abs(R_hat), axis=-1, keepdims=True)] = 0.0
    R, lost = _clip_negative(r_grid, _cut_floor(plan.inverse(rest)))
    return R + (amp / (4.0 * np.pi * c[:, None])).T @ np.exp(-(r_grid[None, :] ** 2) / (4.0 * c[:, None])), lost


#: terms kept of the Gaussian sums of :func:`_thin_run_reflection` (relative amplitude below which a term is dropped)
_SPIKE_TERMS, _SPIKE_DROP = 400, 1e-6


def _gauss_key(c: float) -> float:
    """An exponent as a dictionary key: 13 significant digits, so that sums formed in another order merge (a
    rounding to fixed decimals would lose a thin coat's exponent, (d / mm)^2 / 8 ~ 1e-13 for d = 1e-6 mm)."""
    return float(f"{c:.13g}")


def _gauss_mul(a: dict, b: dict) -> dict:
    """Product of two sums of Gaussians {c: amplitude (3,)} = sum amp exp(-c k^2): exponents add."""
    out: dict = {}
    for ca, va in a.items():
        for cb, vb in b.items():
            key = _gauss_key(ca + cb)
            out[key] = out.get(key, 0.0) + va * vb
    return _gauss_trim(out)


def _gauss_trim(x: dict) -> dict:
    if not x:
        return x
    top = max(float(np.max(np.abs(v))) for v in x.values())
    kept = {c: v for c, v in x.items() if float(np.max(np.abs(v))) > _SPIKE_DROP * top}
    if len(kept) > _SPIKE_TERMS:
        kept = dict(sorted(kept.items(), key=lambda cv: -float(np.max(np.abs(cv[1]))))[:_SPIKE_TERMS])
    return kept


def _thin_run_reflection(eff, layer_model: str, further: bool = True) -> dict:
    """The reflection of the stack's leading two-flux thin layers on their own, as a sum of Gaussians
    {c: amplitude (3,)}: R(k) = sum amp exp(-c k^2), in space amp exp(-r^2 / 4c) / (4 pi c).

    Each thin layer's transforms are its totals times exp(-(d k)^2 / 8)
    (:func:`layerlux.profiles.thin_layer.transforms`), so the adding of the
    leading layers that are thin in every channel is a sum of Gaussians
    (their inter-reflections a geometric series, summed term by term).  The
    top layer alone counts with its thin share (1 - diffusion weight) when
    it is blended.  A coat of 0.01 mm puts about 1e4 R_d / mm^2 at the beam;
    over a base that hardly absorbs (sigma_a / sigma_s' ~ 1e-6) the diffuse
    body is 1e9 below it, at the transform's floor, and was lost (a tenth of
    the energy).  Empty when the top layer is semi-infinite or the multipole's alone; the top layer alone unless
    ``further``.
    """
    layer = eff[0][0]
    if layer.semi_infinite:
        return {}
    w = _multipole_weight(layer, layer_model)
    if np.all(w >= 1):
        return {}
    run = [0]
    if further and np.all(w == 0):
        while (run[-1] + 1 < len(eff) and not eff[run[-1] + 1][0].semi_infinite
               and np.all(_multipole_weight(eff[run[-1] + 1][0], layer_model) == 0)):  # fmt: skip
            run.append(run[-1] + 1)
    acc: dict = {}
    for i in reversed(run):
        lay, e_top, e_bot = eff[i]
        c = lay.thickness**2 / 8.0
        Rd, Td = thin_layer.totals(lay, eta_top=e_top, eta_bottom=e_bot, collimated=(i == 0), from_top=True)
        Ru, Tu = thin_layer.totals(lay, eta_top=e_top, eta_bottom=e_bot, collimated=False, from_top=False)
        if not acc:
            acc = {_gauss_key(c): (1.0 - w) * Rd if i == 0 else Rd}
            continue
        # R = R_i + T_i^+ R_below T_i^- sum_n (R_i^- R_below)^n
        loop = _gauss_mul({_gauss_key(c): Ru}, acc)
        term = _gauss_mul({_gauss_key(2.0 * c): Td * Tu}, acc)
        series = dict(term)
        for _ in range(200):
            term = _gauss_mul(term, loop)
            if not term or max(float(np.max(np.abs(v))) for v in term.values()) < _SPIKE_DROP * float(np.max(Rd + Td)):
                break
            for key, v in term.items():
                series[key] = series.get(key, 0.0) + v
        series = _gauss_trim(series)
        series[_gauss_key(c)] = series.get(_gauss_key(c), 0.0) + Rd
        acc = series
    return acc


#: the inverse transform's error floor relative to a profile's peak (QFHT, linear kernel: ~1e-10 measured)
TRANSFORM_FLOOR = 1e-9


def _cut_floor(f: np.ndarray) -> np.ndarray:
    """Zero each profile beyond the first radius (outward of its peak) where it falls under the transform's
    floor, :data:`TRANSFORM_FLOOR` of its peak.

    Beyond it the inverse transform returns its own error, a plateau of about
    1e-10 of the peak out to the grid's end, which 2 pi r dr weights by r^2:
    a 0.5 mm coat with sigma_a 2e-5 mm^-1 over skin (a grid to 5000 mm) drew
    2-12% of its energy from that plateau.  What is cut is below the floor,
    so it cannot be told from the error anyway.
    """
    f = np.array(f, dtype=float, copy=True)
    peak = np.max(np.abs(f), axis=-1)
    top = np.argmax(np.abs(f), axis=-1)
    for c in range(f.shape[0]):
        if peak[c] <= 0:
            continue
        below = np.nonzero(np.abs(f[c, top[c]:]) < TRANSFORM_FLOOR * peak[c])[0]
        if below.size:
            f[c, top[c] + below[0]:] = 0.0
    return f


def _clip_negative(r_grid: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
    """Clip a profile at zero; return it and the clipped fraction of |energy|.

    Negative values come from two places: the inverse transform's error floor
    (about 1e-9 of the peak with the linear QFHT kernel: harmless), and the
    multipole's Fick-law flux itself, which goes negative away from the source
    for slabs about one transport mean free path thick whose two faces have
    very different extrapolation distances (the image sources then draw the
    flux towards the nearer extrapolated boundary).  A radiant exitance is
    never negative, so both are clipped; the second is reported.
    """
    w = r_grid**2 * np.gradient(np.log(r_grid))  # r dr on the log grid
    # only what is clearly below the transform's floor counts as a lobe
    floor = 1e-6 * np.max(np.abs(f), axis=-1, keepdims=True)
    neg = np.where(f < -floor, f, 0.0)
    total = np.abs(f) @ w
    lost = float(np.max(np.divide(-(neg @ w), total, out=np.zeros_like(total), where=total > 0)))
    return np.maximum(f, 0.0), lost


def _resample(r_grid: np.ndarray, f: np.ndarray, r_out: np.ndarray) -> np.ndarray:
    """Interpolate (3, N) profiles to r_out in log f - log r; flat below the
    grid (profiles are flat at r << mean free path), zero above it."""
    tiny = 1e-300
    x = np.log(r_grid)
    xo = np.log(np.maximum(r_out, r_grid[0]))
    out = np.empty((f.shape[0], r_out.size))
    for c in range(f.shape[0]):
        logf = np.log(np.maximum(f[c], tiny))
        out[c] = np.exp(np.interp(xo, x, logf))
    out[out < 1e-290] = 0.0
    out[:, r_out > r_grid[-1]] = 0.0
    return out


#: default relative error a model may have for model="auto" to take it
DEFAULT_TOLERANCE = 0.02


def _check_model(model: str, tolerance: float) -> None:
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not (0.0 < tolerance < 1.0):
        raise ValueError(f"tolerance must be a relative error in (0, 1), got {tolerance!r}")


def _diffusion_asked(model: str, tolerance: float, method: str | None, layer_model: str) -> str:
    """The model to use: under "auto", a diffusion option chosen by name (``layer_model`` other than "auto",
    ``method`` other than "qfht") asks for the diffusion model it belongs to."""
    _check_model(model, tolerance)
    # checked here, once for every entry point (some return before the diffusion code that used them)
    if not isinstance(layer_model, str) or layer_model not in LAYER_MODELS:
        raise ValueError(f"layer_model must be one of {LAYER_MODELS}, got {layer_model!r}")
    if method is not None and (not isinstance(method, str) or method not in ("qfht", "fftlog")):
        raise ValueError(f"method must be one of ('qfht', 'fftlog'), got {method!r}")
    if model == "auto" and (layer_model != "auto" or (method is not None and method != "qfht")):
        return "diffusion"
    return model


def models_used(stack: LayerStack, model: str = "auto", *, tolerance: float = DEFAULT_TOLERANCE) -> list[list[str]]:
    """Which model serves each effective layer and channel: a list (per layer) of 3 strings.

    ``"exact (tables)"``: a half-space inside the tables' range of eta and g
    (:mod:`layerlux.profiles.exact`), which costs about what the dipole does.
    ``"exact (Monte Carlo)"``: any other stack, by the reweighted Monte Carlo
    histories of :mod:`layerlux.profiles.layered_mc` (seconds for the first
    call of a geometry, a reweighting after it).  Diffusion's error on such
    stacks is tens of percent near the beam (benchmarks/reports/exact), well
    above any tolerance, so "auto" takes the Monte Carlo as well, unless its
    estimated cost (:func:`layerlux.profiles.layered_mc.events_estimate`)
    exceeds 5e7 scattering events per channel (1e9 for "exact"), or a
    semi-infinite bottom layer does not absorb in some channel (its packets
    would never end): then ``"diffusion (<why>)"``.  ``"diffusion"`` when it
    was asked for.

    ``tolerance`` (under "auto"): a half-space inside the tables' range is
    served by diffusion, ``"diffusion (measured error N% <= tolerance)"``,
    in each channel where diffusion's measured error for it
    (:mod:`layerlux.profiles.diffusion_error`: the worst radius band's median
    error of Q, interpolated on a map) is within ``tolerance``; the others by
    the tables.  The map's smallest entry is about 44% (near the beam, at any
    albedo), so below that tolerance the choice is always exact.  Stacks of
    several layers have no map and keep the Monte Carlo.
    """
    _check_model(model, tolerance)
    return _served_by(effective_layers(as_stack(stack)), model, tolerance)


def _served_by(eff, model: str, tolerance: float = DEFAULT_TOLERANCE) -> list[list[str]]:
    """:func:`models_used` of the effective layers ``eff``, for a model name and tolerance already checked."""
    if model == "diffusion":
        return [["diffusion"] * 3 for _ in eff]
    if len(eff) == 1 and eff[0][0].semi_infinite:
        layer, eta_top, _ = eff[0]
        if _exact.in_range(eta_top, layer.g):
            if model == "auto":
                from . import diffusion_error

                if tolerance >= diffusion_error.smallest_error():
                    err = diffusion_error.half_space_error(eta_top, layer.sigma_s_prime / layer.sigma_t_prime, layer.g)
                    return [[f"diffusion (measured error {100 * e:.0f}% <= tolerance)" if e <= tolerance
                             else "exact (tables)" for e in err]]  # fmt: skip
            return [["exact (tables)"] * 3]
    why = _mc_refusal(eff, model)
    name = "exact (Monte Carlo)" if why is None else f"diffusion ({why})"
    return [[name] * 3 for _ in eff]


def _effective_stack(eff, name: str | None = None) -> LayerStack:
    """The stack of the effective layers (:func:`effective_layers`): what the light can see."""
    return LayerStack([layer for layer, _, _ in eff], name=name)


def _mc_refusal(eff, model: str) -> str | None:
    """Why the layered Monte Carlo cannot serve the effective stack, or None when it can."""
    from . import layered_mc

    stack = _effective_stack(eff)
    bottom = stack.layers[-1]
    if bottom.semi_infinite and np.any(bottom.sigma_a <= 0):
        return "a semi-infinite bottom layer without absorption has no finite Monte Carlo"
    limit = layered_mc.EXACT_EVENTS if model == "exact" else layered_mc.AUTO_EVENTS
    est = layered_mc.events_estimate(stack)
    if est > limit:
        return f"the Monte Carlo would take about {est:.1e} scattering events per channel, over the {limit:.0e} limit"
    return None


def _exact_layer(stack: LayerStack, model: str, tolerance: float, per_channel: bool = True):
    """How the exact model serves the stack: ("tables", layer, eta, channels), ("mc", effective stack), or None
    (diffusion).

    ``channels``: those the tables serve (a tuple, never empty); under "auto" a half-space's others are within
    ``tolerance`` for diffusion (:func:`models_used`).  ``per_channel`` False: the tables serve all three once
    any channel needs them (the renderer and the fit, which take one model for a material).  None is warned
    when "exact" was asked for.  ``model`` and ``tolerance`` are checked by the public callers.
    """
    eff = effective_layers(as_stack(stack))
    used = _served_by(eff, model, tolerance)[0]
    tables = tuple(c for c in range(3) if used[c] == "exact (tables)")
    if tables:
        layer, eta_top, _ = eff[0]
        return "tables", layer, eta_top, (tables if per_channel else (0, 1, 2))
    if used[0] == "exact (Monte Carlo)":
        return "mc", _effective_stack(eff, as_stack(stack).name)
    if model == "exact":
        warnings.warn(f"{as_stack(stack).label}: model='exact' falls back to {used[0]}", ProfileValidityWarning,
                      stacklevel=3)  # fmt: skip
    return None


def _mixed(chans: tuple, exact_rows: np.ndarray, diffusion) -> np.ndarray:
    """The tables' rows for ``chans`` (len(chans), ...) and the others' from ``diffusion()`` (3, ...), (3, ...)."""
    if len(chans) == 3:
        return exact_rows
    out = np.array(diffusion(), dtype=float)
    out[list(chans)] = exact_rows
    return out


def _top_single(stack: LayerStack, fn) -> np.ndarray:
    """Per channel, the closed-form single scattering of the top layer (events above its bottom face)."""
    top = stack.layers[0]
    return np.stack([fn(float(top.sigma_a[c]), float(top.sigma_s_prime[c]), top.eta, top.g, top.thickness)
                     for c in range(3)])  # fmt: skip


def reflectance(stack: LayerStack, r_mm, *, model: str = "auto", tolerance: float = DEFAULT_TOLERANCE,
                method: str = "qfht", layer_model: str = "auto") -> np.ndarray:  # fmt: skip
    """Reflectance profile R(r) of the stack, mm^-2 per unit power entering, shape (3, n).

    ``model``: "exact" (radiative transfer: the tabulated Monte Carlo for a
    half-space, the reweighted Monte Carlo histories of
    :mod:`layerlux.profiles.layered_mc` for other stacks, single scattering
    included), "diffusion" (the dipole, the
    multipole and the thin-layer model, multiple scattering only) or "auto"
    (:func:`models_used` says which serves the stack).  ``method`` selects
    the diffusion path's inverse Hankel transform ("qfht" or "fftlog"; unused
    for a single semi-infinite layer, where the dipole is evaluated directly);
    ``layer_model`` ("auto", "diffusion" or "thin") its model of finite layers
    (:func:`_layer_transforms`); under ``model="auto"`` choosing either of them
    by name (``method="fftlog"``, ``layer_model`` "diffusion" or "thin") asks
    for the diffusion model, as it does in :func:`transmittance` and the totals.
    """
    model = _diffusion_asked(model, tolerance, method, layer_model)
    r = _as_radii(r_mm)
    ex = _exact_layer(stack, model, tolerance)
    if ex is not None and ex[0] == "mc":
        from . import layered_mc

        single = _top_single(ex[1], lambda sa, ssp, eta, g, d: _exact.single_flux(sa, ssp, eta, g, r, d))
        return layered_mc.profiles(ex[1], r, what="R") + single
    def diffusion():
        r_grid, R, _ = grid_profiles(stack, r, method=method, layer_model=layer_model)
        return _resample(r_grid, R, r)

    if ex is not None:
        _, layer, eta, ch = ex
        sa, ssp = layer.sigma_a[list(ch)], layer.sigma_s_prime[list(ch)]
        R = _exact.multiple(sa, ssp, eta, layer.g, r, None)
        R = R + np.stack([_exact.single_flux(float(a), float(b), eta, layer.g, r) for a, b in zip(sa, ssp)])
        return _mixed(ch, R, diffusion)
    return diffusion()


def transmittance(stack: LayerStack, r_mm, *, model: str = "auto", tolerance: float = DEFAULT_TOLERANCE,
                  method: str = "qfht", layer_model: str = "auto") -> np.ndarray:  # fmt: skip
    """Diffuse transmittance profile T(r) through the bottom face, mm^-2, (3, n).

    Identically zero for a stack with a semi-infinite bottom layer (every
    model).  Under the exact model (the Monte Carlo, :func:`models_used`) it is
    the scattered light; the ballistic part, a delta at r = 0, is not in it.
    """
    model = _diffusion_asked(model, tolerance, method, layer_model)
    r = _as_radii(r_mm)
    stack = as_stack(stack)
    if stack.semi_infinite or effective_layers(stack)[-1][0].semi_infinite:
        return np.zeros((3, r.size))
    ex = _exact_layer(stack, model, tolerance)  # warns when "exact" cannot be had
    if ex is not None:
        from . import layered_mc

        return layered_mc.profiles(ex[1], r, what="T")
    r_grid, _, T = grid_profiles(stack, r, method=method, layer_model=layer_model)
    return _resample(r_grid, T, r)


def _check_view(view_deg, cone_deg) -> tuple[float, float]:
    for name, v, hi in (("view_deg", view_deg, 90.0), ("cone_deg", cone_deg, 90.0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v < hi):
            raise ValueError(f"{name} must be an angle in [0, {hi:g}) degrees from the normal, got {v!r}")
    if cone_deg > 0 and view_deg != 0:
        raise ValueError(f"cone_deg applies to a camera on the normal (view_deg 0), got view_deg {view_deg!r}")
    return float(view_deg), float(cone_deg)


def radiance(stack: LayerStack, r_mm, *, view_deg: float = 0.0, cone_deg: float = 0.0, model: str = "auto",
             tolerance: float = DEFAULT_TOLERANCE, packets: int | None = None, seed: int = 0) -> np.ndarray:  # fmt: skip
    """Q(r) = pi L(r) / P: pi times the radiance towards a camera, per unit power *incident* on the sample, (3, n), mm^-2.

    This is the quantity :mod:`layerlux.acquire` measures.  The Fresnel loss
    of the beam at entry and the Fresnel transmission and refraction at exit
    are included; ``view_deg`` is the camera's angle from the normal in air
    (ring average for an oblique camera), ``cone_deg`` > 0 averages over the
    exit cone [0, cone_deg] about the normal (what a Monte Carlo angle bin
    holds).  With the exact model single scattering is included for r > 0;
    what leaves exactly at r = 0 (single scattering seen from the normal) is
    :func:`radiance_peak`.  With the diffusion model Q is Kienle & Patterson's
    exitance (:mod:`layerlux.profiles.diffusion_radiance`), multiple
    scattering only, with no angular resolution within a cone (``cone_deg``
    has no effect there).  ``packets``: Monte Carlo packets per channel where
    the layered Monte Carlo serves (default
    :data:`layerlux.profiles.layered_mc.DEFAULT_PACKETS`; its noise falls as
    1 / sqrt(packets)) and ``seed`` its seed.
    """
    _check_model(model, tolerance)
    if packets is not None and (isinstance(packets, bool) or not isinstance(packets, (int, np.integer)) or packets < 1000):
        raise ValueError(f"packets must be an integer >= 1000, got {packets!r}")
    view_deg, cone_deg = _check_view(view_deg, cone_deg)
    r = _as_radii(r_mm)
    ex = _exact_layer(stack, model, tolerance)

    def diffusion():
        from .diffusion_radiance import radiance as diffusion_radiance

        return diffusion_radiance(as_stack(stack), r, view_angle_deg=view_deg)

    if ex is None:
        return diffusion()
    if ex[0] == "mc":
        from . import layered_mc

        single = _top_single(ex[1], lambda sa, ssp, eta, g, d: _exact.single(sa, ssp, eta, g, r, view_deg, cone_deg, d))
        if cone_deg == 0:
            from . import layered_single

            single = single + layered_single.radiance(ex[1], r, view_deg)  # the deeper layers' direct singles
        n = layered_mc.DEFAULT_PACKETS if packets is None else int(packets)
        return layered_mc.profiles(ex[1], r, what="Q", view_deg=view_deg, cone_deg=cone_deg, n_photons=n,
                                   seed=int(seed)) + single  # fmt: skip
    _, layer, eta, ch = ex
    return _mixed(ch, _tables_radiance(layer, eta, r, view_deg, cone_deg, ch), diffusion)


def _tables_radiance(layer: Layer, eta: float, r: np.ndarray, view_deg: float, cone_deg: float,
                     channels=(0, 1, 2)) -> np.ndarray:  # fmt: skip
    """Q(r) of a half-space from the tables, for the given channels only, (len(channels), n) (see :func:`radiance`)."""
    ch = list(channels)
    sa, ssp = np.asarray(layer.sigma_a, float)[ch], np.asarray(layer.sigma_s_prime, float)[ch]
    t_in = float(normal_transmittance(eta))
    q = t_in * _exact.multiple(sa, ssp, eta, layer.g, r, view_deg, cone_deg)
    return q + _exact.single(sa, ssp, eta, layer.g, r, view_deg, cone_deg)


def radiance_peak(stack: LayerStack, *, view_deg: float = 0.0, cone_deg: float = 0.0, model: str = "auto",
                  tolerance: float = DEFAULT_TOLERANCE) -> np.ndarray:  # fmt: skip
    """The part of Q concentrated at r = 0: int Q dA of the light leaving exactly at the entry point, (3,).

    Dimensionless (Q in mm^-2 times area).  For a half-space under the exact
    model it is single scattering seen along the normal (view 0, no cone):
    pi a T_in T_F(1) p(-1) / (2 eta^2).  Convolve it with the beam as a delta
    function at r = 0.  Zero for an oblique camera or a cone (the same light
    is then a function of r in :func:`radiance`) and for the diffusion model.
    """
    _check_model(model, tolerance)
    view_deg, cone_deg = _check_view(view_deg, cone_deg)
    ex = _exact_layer(stack, model, tolerance)
    if ex is None or view_deg > 0 or cone_deg > 0:
        return np.zeros(3)
    if ex[0] == "mc":
        from . import layered_single

        # the top layer's and (at r = 0 as well) the deeper layers' direct singles
        top = _top_single(ex[1], lambda sa, ssp, eta, g, d: _exact.peak(sa, ssp, eta, g, 0.0, d))
        return top + layered_single.peak(ex[1])
    _, layer, eta, ch = ex
    return np.array([_exact.peak(float(layer.sigma_a[c]), float(layer.sigma_s_prime[c]), eta, layer.g, 0.0)
                     if c in ch else 0.0 for c in range(3)])  # fmt: skip


def _totals(stack: LayerStack, layer_model: str) -> LayerTransforms:
    eff = effective_layers(as_stack(stack))
    return add_all(_layer_transforms(eff, np.zeros(1), layer_model))


def total_reflectance(stack: LayerStack, *, model: str = "auto", tolerance: float = DEFAULT_TOLERANCE,
                      layer_model: str = "auto") -> np.ndarray:  # fmt: skip
    """Total diffuse reflectance 2 pi int r R(r) dr per unit power entering, (3,).

    Exact model: the tables' total mass at the material's albedo plus single
    scattering; diffusion: the transform at k = 0.
    """
    model = _diffusion_asked(model, tolerance, None, layer_model)
    ex = _exact_layer(stack, model, tolerance)
    if ex is not None and ex[0] == "mc":
        from . import layered_mc

        single = _top_single(ex[1], _exact.single_total)
        return np.clip(layered_mc.totals(ex[1])[0] + single, 0.0, 1.0)
    if ex is not None:
        _, layer, eta, ch = ex
        tot = sum(_exact.totals(layer.sigma_a[list(ch)], layer.sigma_s_prime[list(ch)], eta, layer.g))
        return np.clip(_mixed(ch, tot, lambda: _totals(stack, layer_model).R_down[:, 0]), 0.0, 1.0)
    return np.clip(_totals(stack, layer_model).R_down[:, 0], 0.0, 1.0)


def total_transmittance(stack: LayerStack, *, model: str = "auto", tolerance: float = DEFAULT_TOLERANCE,
                        layer_model: str = "auto") -> np.ndarray:  # fmt: skip
    """Total transmittance 2 pi int r T(r) dr, (3,); zero for a half-space.

    With the thin-layer model it includes the unscattered light; under the
    exact model (the Monte Carlo) it is the scattered light only."""
    model = _diffusion_asked(model, tolerance, None, layer_model)
    stack = as_stack(stack)
    if stack.semi_infinite or effective_layers(stack)[-1][0].semi_infinite:
        _exact_layer(stack, model, tolerance)  # warns when "exact" cannot be had
        return np.zeros(3)
    ex = _exact_layer(stack, model, tolerance)
    if ex is not None:
        from . import layered_mc

        return np.clip(layered_mc.totals(ex[1])[1], 0.0, 1.0)
    return np.clip(_totals(stack, layer_model).T_down[:, 0], 0.0, 1.0)


def energy_radius(stack: LayerStack, fraction: float = 0.999) -> np.ndarray:
    """Radius (mm) within which ``fraction`` of the diffuse reflectance emerges, (3,)."""
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not (0.0 < fraction < 1.0):
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
    r, R, _ = grid_profiles(stack)
    # 2 pi int r R dr = 2 pi int r^2 R d(ln r): trapezoid in ln r
    g = 2.0 * np.pi * r**2 * R
    dx = np.diff(np.log(r))
    cum = np.concatenate([np.zeros((3, 1)), np.cumsum(0.5 * (g[:, 1:] + g[:, :-1]) * dx, axis=1)], axis=1)
    cum += (np.pi * r[0] ** 2 * R[:, :1])  # the disc below the grid, where R is flat
    out = np.empty(3)
    for c in range(3):
        target = fraction * cum[c, -1]
        out[c] = np.interp(target, cum[c], r) if cum[c, -1] > 0 else 0.0
    return out
