"""What the renderer needs of a material: its terms, from one forward model.

Units: mm, mm^-1; cell values in mm^-2 per unit entering power.

The radiance leaving a surface point x towards the camera (w_o) is split as

    L(x, w_o) = 1/pi [sum_j v_j T_cell[x, j]] K(mu_i(x), mu_o)  +  L_1(x, w_o)
                (multiple scattering)                              (single scattering)

* ``v`` (:attr:`MaterialTerms.values`): the multiple-scattering flux
  profile R_m(r) of a normally incident pencil beam (per unit entering
  power) on the basis's cells, dotted with the precomputed transports as in
  the seed paper (sec. 7.2).
* ``K`` (:attr:`MaterialTerms.exit`): how that light leaves: pi L / M for a
  broad beam entering at internal cosine mu_i, seen at mu_o in air, over the
  exitance M that the same beam would give at normal incidence.  For a
  half-space it comes from the exact incidence tables
  (:mod:`layerlux.profiles.incidence`), so that a flat half-space under
  uniform light gets the exact multiple scattering for every pair of angles
  (ring-averaged in azimuth); mu_i(x) is the irradiance-weighted entering
  cosine of the lights at x (:func:`layerlux.render.lighting.incidence_cosines`).
  For a layered stack served by the Monte Carlo the angular shape of the
  exit at normal incidence is used for every mu_i (there is no oblique
  Monte Carlo of stacks yet).  The diffusion model has no K: its exit is the
  Fresnel transmittance times a Lambertian 1/pi, as before.
* the oblique-incidence shift: light entering at alpha_t diffuses from a
  point sin(alpha_t) / sigma_t' further along its travel (Wang & Jacques
  1995); the per-vertex multiple scattering is moved by that much
  (:mod:`layerlux.render.shift`, one sparse product per edit).
* ``L_1``: single scattering of the top layer in closed form (Hanrahan &
  Krueger 1993, :func:`layerlux.profiles.incidence.single_radiance`) per
  pixel and per light, with the shadow-map visibility, for directional and
  point lights (not for the environment map).

What stays approximate (measured in ``benchmarks/render_vs_mitsuba.py``):
the profile is that of a flat half-space (curvature, thin parts and light
crossing them are not modelled), the incidence cosine is taken at the
receiving point, single scattering uses the irradiance at the exit point,
and the multiple-scattering exit is averaged in azimuth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MaterialTerms", "material_terms", "EXIT_MU_OUT", "RENDER_MODELS"]

#: exit cosines (in air) the K table is sampled at for the shaders, uniform in [0, 1]
EXIT_MU_OUT = 32
#: what the renderer's ``model`` may be
RENDER_MODELS = ("auto", "exact", "diffusion")


@dataclass(frozen=True, eq=False)
class MaterialTerms:
    """A material as the renderer draws it.

    values : (3, n_cells) mm^-2 -- the multiple-scattering profile on the cells
    eta : index of the top layer (surface reflection, exit Fresnel)
    model : what made the terms ("exact (tables)", "exact (Monte Carlo)", "diffusion (...)")
    exit : (3, U, EXIT_MU_OUT) or None -- K on entering cosines mu_in (increasing, uniform) by exit cosines
    exit_mu_in : (U,) the entering cosines of ``exit`` (internal), increasing and uniform
    single_albedo : (3,) single-scattering albedo of the top layer (0: no single-scattering term)
    g : the top layer's Henyey-Greenstein g
    single_depth : (3,) optical depth sigma_t d of the top layer (inf for a half-space)
    single_sigma_t : (3,) extinction sigma_t of the top layer, mm^-1 (the traced single scattering's)
    shift_mm : (3,) 1 / sigma_t' of the top layer, mm: the oblique-incidence shift per unit sin(alpha_t)
        (:mod:`layerlux.render.shift`; 0: none, the diffusion model's terms)
    """

    values: np.ndarray
    eta: float
    model: str
    exit: np.ndarray | None = None
    exit_mu_in: np.ndarray | None = None
    single_albedo: np.ndarray = field(default_factory=lambda: np.zeros(3))
    g: float = 0.0
    single_depth: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    single_sigma_t: np.ndarray = field(default_factory=lambda: np.ones(3))
    shift_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def exact(self) -> bool:
        return self.exit is not None


def _check_model(model: str) -> None:
    if model not in RENDER_MODELS:
        raise ValueError(f"model must be one of {', '.join(RENDER_MODELS)}, got {model!r}")


def _grid(basis, r_mm):
    from .renderer import profile_grid_for

    return profile_grid_for(basis) if r_mm is None else np.asarray(r_mm, dtype=float)


def _exit_table_halfspace(layer, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """K for a half-space from the incidence tables, (3, U, O), and the entering cosines (U,), increasing."""
    from layerlux.profiles import incidence

    mu_in = np.asarray(incidence.table().mu, float)[::-1]  # increasing
    mu_out = np.linspace(0.0, 1.0, EXIT_MU_OUT)
    Q = incidence.multiple_radiance(layer.sigma_a, layer.sigma_s_prime, eta, layer.g, mu_in[:, None],
                                    mu_out[None, :])  # fmt: skip
    norm = incidence.multiple_moments(layer.sigma_a, layer.sigma_s_prime, eta, layer.g)[:, 0, 0]  # M at mu_in = 1
    return Q / np.maximum(norm, 1e-300)[:, None, None], mu_in


def _exit_table_layered(stack) -> tuple[np.ndarray, np.ndarray]:
    """K for a Monte Carlo stack: the normal-incidence exit shape for every entering cosine, (3, 2, O)."""
    from layerlux.profiles import layered_mc
    from layerlux.profiles.exact import radiance_rows

    mom = layered_mc.exit_moments(stack)  # (3, M) per entering power
    mu_out = np.linspace(0.0, 1.0, EXIT_MU_OUT)
    Q = np.pi * radiance_rows(mu_out, mom.shape[1], float(stack.layers[0].eta)) @ mom.T  # (O, 3)
    K = np.maximum(Q.T / np.maximum(mom[:, :1], 1e-300), 0.0)
    return np.repeat(K[:, None, :], 2, axis=1), np.array([0.0, 1.0])


def _shift(layer) -> np.ndarray:
    """1 / sigma_t' of a layer, mm: the oblique-incidence shift per unit sin(alpha_t) (Wang & Jacques 1995)."""
    return 1.0 / (np.asarray(layer.sigma_a, float) + np.asarray(layer.sigma_s_prime, float))


def _single_params(layer, depth_mm: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    sigma_s = np.asarray(layer.sigma_s_prime, float) / (1.0 - layer.g)
    st = np.asarray(layer.sigma_a, float) + sigma_s
    depth = st * depth_mm if math.isfinite(depth_mm) else np.full(3, np.inf)
    return sigma_s / st, float(layer.g), depth, st


def material_terms(stack, basis, *, model: str = "auto", r_mm=None) -> MaterialTerms:
    """The renderer's terms of ``stack`` on the cells of ``basis`` (module notes).

    ``model``: "auto" and "exact" take the exact model where
    :func:`layerlux.profiles.models_used` says it serves the stack (the
    tables, or the layered Monte Carlo), "diffusion" the diffusion models
    (the profile of :func:`layerlux.profiles.reflectance` with
    ``model="diffusion"``, no single scattering, a Lambertian exit).
    ``r_mm``: the radii the profile is sampled on (default: the basis's knot grid).
    """
    from layerlux.profiles import exact as _exact
    from layerlux.profiles import layer as _layer
    from layerlux.profiles import model as _model

    _check_model(model)
    stack = _layer.as_stack(stack)
    r = _grid(basis, r_mm)
    eta_top = float(stack.layers[0].eta)
    if model != "diffusion":
        ex = _model._exact_layer(stack, model, _model.DEFAULT_TOLERANCE, per_channel=False)
        if ex is not None and ex[0] == "tables":
            _, layer, eta, _ = ex
            R = _exact.multiple(layer.sigma_a, layer.sigma_s_prime, eta, layer.g, r, None)
            K, mu_in = _exit_table_halfspace(layer, eta)
            a, g, depth, st = _single_params(layer, math.inf)
            return MaterialTerms(basis.cell_values(basis.project(r, R)), eta_top, "exact (tables)", K, mu_in, a, g,
                                 depth, st, _shift(layer))  # fmt: skip
        if ex is not None:
            from layerlux.profiles import layered_mc

            eff = ex[1]
            R = layered_mc.profiles(eff, r, what="R")
            K, mu_in = _exit_table_layered(eff)
            top = eff.layers[0]
            a, g, depth, st = _single_params(top, math.inf if top.semi_infinite else float(top.thickness))
            return MaterialTerms(basis.cell_values(basis.project(r, R)), eta_top, "exact (Monte Carlo)", K, mu_in,
                                 a, g, depth, st, _shift(top))  # fmt: skip
    # what served (with the reason when the exact model was asked for and could not serve)
    used = _model.models_used(stack, model)[0][0] if model != "diffusion" else "diffusion"
    R = _model.reflectance(stack, r, model="diffusion")
    return MaterialTerms(basis.cell_values(basis.project(r, R)), eta_top, used)
