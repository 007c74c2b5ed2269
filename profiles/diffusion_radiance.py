"""Diffusion theory's radiance towards a camera: fluence and flux at the surface, weighted.

Units: r in mm, coefficients in mm^-1, angles in degrees where the name says
so (``*_deg``).  The measured quantity is that of
:class:`layerlux.acquire.RadialProfile`: Q(r) = pi L(r) / P_incident in mm^-2,
the radiance L towards the camera per unit beam power *incident* on the
sample, times pi.  Per-channel arrays are (3, n), channel first.

The radiance model
------------------
Diffusion theory writes the radiance just inside the top face, travelling
outwards at internal angle theta_i from the normal, as the first two terms of
its spherical-harmonic expansion (Kienle & Patterson, JOSA A 14(1), 246,
1997, eq. 5-8; d'Eon, "A better dipole", 2012, sec. 3):

    L_i(r, theta_i) = phi(r) / (4 pi) + 3 j(r) cos(theta_i) / (4 pi),

with phi the fluence rate at the surface and j = D dphi/dz the outward Fick
flux (Jensen et al. 2001's R_d(r): the profiles core's ``reflectance``).
Three ways of turning that into what the camera reads, Q = pi L / P_incident
(the entering power is 1 - R_sp of the incident, R_sp = ((eta - 1) /
(eta + 1))^2 at normal incidence), all of the form Q = w_phi phi + w_j j
(:func:`radiance_weights`):

``"exitance"`` (the default)
    Kienle & Patterson's exitance, the P1 radiance transmitted through the
    Fresnel boundary and integrated over the hemisphere,

        M(r) = C_phi phi(r) + C_E j(r),  C_phi = (1 - 2 C1) / 4,  C_E = (1 - 3 C2) / 2,

    C1, C2 the first and second moments of the Fresnel reflectance seen from
    inside (:func:`fresnel_moments`; d'Eon 2012, eq. 11-12), read by the
    camera as a Lambertian radiance, pi L = M.  The weights are normalised
    by 2 A C_phi + C_E so that where the core's extrapolated boundary
    condition phi = 2 A j holds (far from the beam) M is exactly the core's
    j: the radiance model then changes the profile's *shape* near the beam,
    where phi / j is not 2 A, and not its far-field level.  (With d'Eon's
    A = (1 + 3 C2) / (1 - 2 C1) the factor is 1; the core uses Jensen's
    A = (1 + F_dr) / (1 - F_dr), whence the normalisation.)
``"kp"``
    The P1 radiance itself in the camera's direction: refraction keeps
    L / n^2 up to the Fresnel transmittance T_F, so

        Q = (1 - R_sp) T_F(theta_i) / (4 eta^2) [phi + 3 cos(theta_i) j],

    sin theta_o = eta sin theta_i for a camera at view angle theta_o.
``"lambertian"``
    Q = (1 - R_sp) R_d(r): the flux read as a cosine-lobe exitance (no
    radiance model), for comparison.

Against the Monte Carlo's exit radiance in its first angle bin ([0, 15]
degrees, what the synthetic camera records), over 1-10 transport mean free
paths from the beam, for high-albedo Jensen materials: "kp" reads 15-35% high
at every radius (the P1 angular distribution is more forward-peaked than the
transported light's, which leaves close to Lambertian), "exitance" 0-15%
high with the core's point source and within about 5% with the extended
source below, and "lambertian" has the wrong shape (1.2-1.3 near the beam,
0.8-0.95 beyond); benchmarks/reports/fit_accuracy.md, section 1, has the
numbers per material.

Fluence at the surface.  Each dipole or multipole point source of charge s
at depth z contributes s e^{-sigma_tr d} / (4 pi D d) to phi at the surface
(d the distance to it), whose Hankel transform is
s e^{-|z| q} / (2 D q), q = sqrt(sigma_tr^2 + k^2) (the closed form of :mod:`layerlux.profiles.dipole`).  Summing the images in closed form as the core does for
the flux (:mod:`layerlux.profiles.multipole`) gives, for the dipole,

    Phi^(k) = alpha' / (2 D q) (e^{-z_r q} - e^{-z_v q}),

and for a slab (geometry of :func:`layerlux.profiles.multipole.geometry`,
2L = 2 (d + z_b0 + z_bd)), with S(a, b) = (e^{-a q} + e^{-b q}) / (1 - e^{-2Lq}),

    Phi_R^ = alpha' / (2 D q) [S(z_s, 2L - z_s) - S(z_s + 2 z_b0, 2L - z_s - 2 z_b0)]
    Phi_T^ = alpha' / (2 D q) [S(d - z_s, 2L - d + z_s) - S(d + 2 z_bd - z_s, d + z_s + 2 z_b0)]

at the entry face and the far face.  Far from the source both tend to
2 A j, the extrapolated boundary condition; near it the fluence is smaller
(for eta = 1.3 about 0.44 of 2 A j at r = 0), which is why pi L / R_d is not
a constant.  Where the core uses the two-flux thin-layer model
(:mod:`layerlux.profiles.thin_layer`), the two-flux field itself gives the
fluence at the face, phi = 2 (F + B) = 2 (1 + r_0) / (1 - r_0) j = 2 A j.

A stack.  The top layer's own light and the light coming back up from the
part B below it are separated in the adding formula
(:mod:`layerlux.profiles.adding`): with X = T_1^+ R_B^ / (1 - R_1^- R_B^)
the power entering the top layer from below,

    j^ = R_1^+ + T_1^- X,        Phi^ = Phi_{R,1}^+ + Phi_{T,1}^- X,

where Phi_{T,1}^- is the top layer's far-face fluence for light entering its
bottom face.

References
----------
A. Kienle, M. S. Patterson, "Improved solutions of the steady-state and the
time-resolved diffusion equations for reflectance from a semi-infinite
turbid medium", JOSA A 14(1), 246-254 (1997).
E. d'Eon, "A better dipole", Technical report (2012).
H. W. Jensen et al., "A Practical Model for Subsurface Light Transport",
SIGGRAPH 2001.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from . import dipole, multipole, thin_layer
from .adding import add_all
from .fresnel import boundary_coefficient, fresnel_reflectance, normal_transmittance
from .hankel import HankelPlan, log_grid
from .layer import Layer, LayerStack
from .choices import LAYER_MODELS, RADIANCE_MODELS, SOURCES
from .model import _layer_transforms, effective_layers

__all__ = [
    "RADIANCE_MODELS",
    "SOURCES",
    "radiance_weights",
    "fresnel_moments",
    "dipole_fluence_hat",
    "multipole_fluence_hat",
    "extended_source_hat",
    "surface_hat",
    "model_grid",
    "radiance",
]

#: relative level below which a model profile is held constant (the transform's error floor)
_FLOOR = 1e-9
#: log step of the model grid; the QFHT's error is about 1e-5 at this step
#: against the core's own grid (tests/test_fit_forward.py)
_DLN = 0.008


def radiance_weights(eta: float, view_angle_deg: float = 0.0, model: str = "kp") -> tuple[float, float]:
    """(w_phi, w_j) with Q = w_phi phi + w_j j per unit *incident* power (see the module notes).

    ``eta`` is the top layer's index (air above), ``view_angle_deg`` the
    camera's angle from the normal, in air, in [0, 90).
    """
    if model not in RADIANCE_MODELS:
        raise ValueError(f"radiance model must be one of {RADIANCE_MODELS}, got {model!r}")
    if not (0.0 <= view_angle_deg < 90.0):
        raise ValueError(f"view_angle_deg must be in [0, 90) degrees, got {view_angle_deg!r}")
    entering = float(normal_transmittance(eta))
    if model == "lambertian":
        return 0.0, entering
    if model == "exitance":
        c1, c2 = fresnel_moments(eta)
        c_phi, c_e = 0.25 * (1.0 - 2.0 * c1), 0.5 * (1.0 - 3.0 * c2)
        # normalised so that the exitance is the Fick flux j where phi = 2 A j
        norm = 2.0 * float(boundary_coefficient(eta)) * c_phi + c_e
        return entering * c_phi / norm, entering * c_e / norm
    sin_i = math.sin(math.radians(view_angle_deg)) / eta
    cos_i = math.sqrt(max(1.0 - sin_i * sin_i, 0.0))
    t_f = 1.0 - float(fresnel_reflectance(cos_i, eta))
    w = entering * t_f / (4.0 * eta * eta)
    return w, 3.0 * cos_i * w


_x, _w = np.polynomial.legendre.leggauss(200)
#: Gauss-Legendre nodes and weights on [0, 1] for the Fresnel moments
_GL_T, _GL_W = 0.5 * (_x + 1.0), 0.5 * _w


@lru_cache(maxsize=256)
def fresnel_moments(eta: float) -> tuple[float, float]:
    """C1 = int_0^1 F(mu) mu dmu and C2 = int_0^1 F(mu) mu^2 dmu of the Fresnel reflectance seen from inside.

    (d'Eon 2012, sec. 3; Gauss-Legendre in t with mu = mu_c + (1 - mu_c) t^2
    above the critical cosine mu_c, where F is smooth in t.)
    """
    t, wt = _GL_T, _GL_W
    mu_c = math.sqrt(1.0 - 1.0 / eta**2) if eta > 1.0 else 0.0
    mu = mu_c + (1.0 - mu_c) * t**2
    jac = 2.0 * (1.0 - mu_c) * t
    F = fresnel_reflectance(mu, eta)
    # below mu_c, F = 1 (total internal reflection)
    c1 = 0.5 * mu_c**2 + float(np.sum(wt * F * mu * jac))
    c2 = mu_c**3 / 3.0 + float(np.sum(wt * F * mu**2 * jac))
    return c1, c2


def _q(k: np.ndarray, sigma_tr: np.ndarray) -> np.ndarray:
    return np.sqrt(sigma_tr[:, None] ** 2 + np.asarray(k, dtype=float)[None, :] ** 2)


def dipole_fluence_hat(k, layer: Layer, *, eta: float | None = None) -> np.ndarray:
    """Hankel transform of the dipole's surface fluence, alpha'/(2 D q)(e^{-z_r q} - e^{-z_v q}), (3, nk).

    Per unit power entering; in mm^-2 times mm (fluence rate over flux has the
    unit of 1 / D's inverse: phi / j ~ 2 A is dimensionless, phi in mm^-2).
    """
    z_r, z_v = dipole.source_depths(layer, eta)
    q = _q(k, layer.sigma_tr)
    D = layer.diffusion_coefficient[:, None]
    # e^{-z_r q} (1 - e^{-(z_v - z_r) q}) / q, without cancellation as q -> 0
    return 0.5 * layer.albedo_prime[:, None] / D * np.exp(-z_r[:, None] * q) * -np.expm1(-(z_v - z_r)[:, None] * q) / q


def multipole_fluence_hat(k, layer: Layer, *, eta_top: float | None = None, eta_bottom: float | None = None):
    """(Phi_R^, Phi_T^): surface fluence at the entry and the far face of a slab, each (3, nk).

    Same geometry as :func:`layerlux.profiles.multipole.hat` (light enters
    through the top face; swap the indices for light from below).
    """
    z_s, zb0, zbd, d = multipole.geometry(layer, eta_top=eta_top, eta_bottom=eta_bottom)
    two_L = (2.0 * (d + zb0 + zbd))[:, None]
    z_s, zb0, zbd = z_s[:, None], zb0[:, None], zbd[:, None]
    q = _q(k, layer.sigma_tr)
    den = -np.expm1(-two_L * q)

    def pair(a, b, c, e):
        # S(a, b) - S(c, e): real images minus virtual ones
        return (np.exp(-a * q) + np.exp(-b * q) - np.exp(-c * q) - np.exp(-e * q)) / den

    pre = 0.5 * layer.albedo_prime[:, None] / (layer.diffusion_coefficient[:, None] * q)
    phi_R = pre * pair(z_s, two_L - z_s, z_s + 2 * zb0, two_L - z_s - 2 * zb0)
    phi_T = pre * pair(d - z_s, two_L - d + z_s, d + 2 * zbd - z_s, d + z_s + 2 * zb0)
    return np.maximum(phi_R, 0.0), np.maximum(phi_T, 0.0)


def extended_source_hat(k, layer: Layer, *, eta: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Phi^, j^) of a half-space lit by a beam whose first scattering is spread along its path, (3, nk) each.

    The point-source dipole puts all of the reduced-scattered light at one
    depth z_r = 1 / sigma_t'.  Spreading it as the collimated beam deposits
    it, sigma_s' e^{-sigma_t' z} dz, and giving each depth its own dipole (the
    image at -(z + 2 z_b)), integrates in closed form in the Hankel domain
    (the beam-integrated dipole of photon beam diffusion, Habel et al.,
    "Photon Beam Diffusion", CGF 32(4), 2013, here with the core's D and z_b):

        j^(k)   = (sigma_s' / 2)     (1 + e^{-2 z_b q}) / (sigma_t' + q)
        Phi^(k) = sigma_s' / (2 D q) (1 - e^{-2 z_b q}) / (sigma_t' + q)

    At k = 0, j^ differs from Jensen's total R_d only in e^{-x} -> 1/(1 + x),
    x = sqrt(3 (1 - alpha')).  This is not the profiles core's model (a fit
    with it gives parameters whose core rendering differs slightly from the
    measurement); it is closer to the Monte Carlo near the beam, where the
    point source puts all the light at one depth (fit_accuracy.md, sec. 1-2).
    """
    A = boundary_coefficient(layer.eta if eta is None else eta)
    D = layer.diffusion_coefficient[:, None]
    z_b = 2.0 * A * D
    q = _q(k, layer.sigma_tr)
    ss = layer.sigma_s_prime[:, None]
    att = 1.0 / (layer.sigma_t_prime[:, None] + q)
    j = 0.5 * ss * (1.0 + np.exp(-2.0 * z_b * q)) * att
    phi = ss / (2.0 * D * q) * -np.expm1(-2.0 * z_b * q) * att
    return phi, j


def surface_hat(stack: LayerStack, k, *, layer_model: str = "auto", source: str = "point") -> tuple[np.ndarray, np.ndarray]:
    """Hankel transforms (Phi^, j^) of the fluence and the flux at the top face, (3, nk) each.

    Per unit power entering the top face; with ``source="point"`` j^ is the
    core's R^(k) for the stack.  See the module notes for the adding of the
    top layer's fluence.  ``source="extended"`` (:func:`extended_source_hat`)
    applies where the top layer is a half-space (or optically thick);
    elsewhere it is the core's point source.
    """
    if layer_model not in LAYER_MODELS:
        raise ValueError(f"layer_model must be one of {LAYER_MODELS}, got {layer_model!r}")
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    k = np.asarray(k, dtype=float)
    eff = effective_layers(stack)
    top, eta_top, eta_bottom = eff[0]
    if top.semi_infinite:
        if source == "extended":
            return extended_source_hat(k, top, eta=eta_top)
        return dipole_fluence_hat(k, top, eta=eta_top), dipole.reflectance_hat(k, top, eta=eta_top)
    parts = _layer_transforms(eff, k, layer_model)
    first = parts[0]
    # the top layer's fluence, blended like its flux (profiles.model._layer_transforms)
    w = {"diffusion": np.ones(3), "thin": np.zeros(3)}.get(layer_model)
    if w is None:
        w = thin_layer.diffusion_weight(top)
    w = w[:, None]
    phi_R = np.zeros((3, k.size))
    phi_T_up = np.zeros((3, k.size))
    if np.any(w > 0):
        phi_R += w * multipole_fluence_hat(k, top, eta_top=eta_top, eta_bottom=eta_bottom)[0]
        phi_T_up += w * multipole_fluence_hat(k, top, eta_top=eta_bottom, eta_bottom=eta_top)[1]
    if np.any(w < 1):
        Rd, _, _, Tu = thin_layer.transforms(k, top, eta_top=eta_top, eta_bottom=eta_bottom, top_of_stack=True)
        two_A = 2.0 * float(boundary_coefficient(eta_top))
        phi_R += (1.0 - w) * two_A * Rd
        phi_T_up += (1.0 - w) * two_A * Tu
    if len(parts) == 1:
        return phi_R, first.R_down
    below = add_all(parts[1:])
    X = first.T_down * below.R_down / (1.0 - first.R_up * below.R_down)
    return phi_R + phi_T_up * X, first.R_down + first.T_up * X


def model_grid(r_max_mm: float, *, r_min_mm: float) -> np.ndarray:
    """The fixed log grid (mm) of a forward model: from r_min_mm to 50 r_max_mm (and >= 100 mm)."""
    if not (r_max_mm > 0 and r_min_mm > 0):
        raise ValueError(f"model grid radii must be > 0 mm, got r_min {r_min_mm!r}, r_max {r_max_mm!r}")
    hi = max(50.0 * r_max_mm, 100.0)
    n = int(2 ** math.ceil(math.log2(math.log(hi / r_min_mm) / _DLN)))
    return log_grid(r_min_mm, hi, max(n, 512))


def radiance(stack: LayerStack, r_mm, *, view_angle_deg: float = 0.0, model: str = "exitance",
             layer_model: str = "auto", source: str = "point") -> np.ndarray:  # fmt: skip
    """Q(r) = pi L(r) / P_incident of a point beam at the radii ``r_mm`` under diffusion theory, (3, n), mm^-2.

    Computed on :func:`model_grid` by one inverse transform and interpolated
    in log Q - log r.
    """
    r = np.asarray(r_mm, dtype=float)
    if r.ndim != 1 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError("r_mm must be a 1-D array of finite radii >= 0 mm")
    mfp = min(float(np.min(layer.mfp)) for layer in stack.layers)
    grid = model_grid(max(float(r.max()) if r.size else 1e-3, 1e-3), r_min_mm=1e-3 * mfp)
    plan = HankelPlan(grid)
    w_phi, w_j = radiance_weights(stack.layers[0].eta, view_angle_deg, model)
    phi, j = surface_hat(stack, plan.k, layer_model=layer_model, source=source)
    Q = plan.inverse(w_phi * phi + w_j * j if w_phi else w_j * j)
    Q = np.maximum(Q, _FLOOR * np.max(Q, axis=-1, keepdims=True))
    x = np.log(grid)
    xo = np.log(np.maximum(r, grid[0]))
    return np.stack([np.exp(np.interp(xo, x, np.log(np.maximum(Q[c], 1e-300)))) for c in range(Q.shape[0])])
