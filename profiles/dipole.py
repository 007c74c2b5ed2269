"""The dipole diffusion profile of a semi-infinite layer (Jensen et al. 2001).

Units: r in mm, coefficients in mm^-1, R_d(r) in mm^-2 per unit power entering
the medium (Jensen's convention: the Fresnel loss of the incident beam at the
surface is not included), so 2 pi int r R_d(r) dr is the total diffuse
reflectance.  Outputs are (3, n): channel first.

Every term of the dipole and the multipole is a point source of the form

    f_z(r) = z (1 + sigma_tr d) exp(-sigma_tr d) / d^3,   d = sqrt(r^2 + z^2)

(z signed), whose zeroth-order Hankel transform with the 2 pi convention,
F(k) = 2 pi int f(r) J0(k r) r dr, is 2 pi sgn(z) exp(-|z| q) with
q = sqrt(sigma_tr^2 + k^2) (f_z = -d/dz [e^(-sigma_tr d) / d], and e^(-s d) / d transforms to 2 pi e^(-|z| q) / q).  Both forms
are here so that the stack can be added in the Hankel domain without a forward
numerical transform.
"""

from __future__ import annotations

import numpy as np

from .fresnel import boundary_coefficient
from .layer import Layer

__all__ = ["reflectance", "reflectance_hat", "total_reflectance", "source_depths"]


def _pole(r_mm: np.ndarray, z: np.ndarray, sigma_tr: np.ndarray) -> np.ndarray:
    """f_z(r) for signed depths z (3, ...) broadcast against r (n,)."""
    d = np.sqrt(r_mm**2 + z**2)
    return z * (1.0 + sigma_tr * d) * np.exp(-sigma_tr * d) / d**3


def _q(k: np.ndarray, sigma_tr: np.ndarray) -> np.ndarray:
    return np.sqrt(sigma_tr[:, None] ** 2 + np.asarray(k, dtype=float)[None, :] ** 2)


def source_depths(layer: Layer, eta: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Real and virtual source depths z_r = 1/sigma_t', z_v = z_r + 4 A D (mm, (3,)).

    Jensen et al. 2001, eq. 5-6.  ``eta`` is the relative index at the surface
    (layer over air by default).
    """
    A = boundary_coefficient(layer.eta if eta is None else eta)
    z_r = layer.mfp
    z_v = z_r + 4.0 * A * layer.diffusion_coefficient
    return z_r, z_v


def _as_radii(r_mm) -> np.ndarray:
    try:
        raw = np.asarray(r_mm) if not isinstance(r_mm, (str, bytes)) else None
    except (TypeError, ValueError):  # a ragged list
        raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        kind = type(r_mm).__name__ if raw is None else f"{raw.dtype} values"
        raise ValueError(f"r_mm must be a 1-D array of radii in mm (real numbers), got {kind}")
    r = raw.astype(float)
    if r.ndim != 1:
        raise ValueError(f"r_mm must be a 1-D array of radii in mm, got shape {r.shape}")
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError("r_mm must hold finite radii >= 0 mm")
    return r


def reflectance(r_mm, layer: Layer, *, eta: float | None = None) -> np.ndarray:
    """Dipole R_d(r), mm^-2, shape (3, n).  Jensen et al. 2001, eq. 4.

    R_d(r) = alpha'/(4 pi) [ f_{z_r}(r) + f_{z_v}(r) ]  (the virtual source is
    negative and sits at -z_v, so its term enters with a plus sign).
    """
    r = _as_radii(r_mm)
    z_r, z_v = source_depths(layer, eta)
    s = layer.sigma_tr[:, None]
    return layer.albedo_prime[:, None] / (4.0 * np.pi) * (
        _pole(r[None, :], z_r[:, None], s) + _pole(r[None, :], z_v[:, None], s)
    )


def reflectance_hat(k, layer: Layer, *, eta: float | None = None) -> np.ndarray:
    """Hankel transform of the dipole: (alpha'/2)(e^{-z_r q} + e^{-z_v q}), (3, nk).

    ``k`` is the angular spatial frequency in rad/mm.
    """
    z_r, z_v = source_depths(layer, eta)
    q = _q(k, layer.sigma_tr)
    return 0.5 * layer.albedo_prime[:, None] * (np.exp(-z_r[:, None] * q) + np.exp(-z_v[:, None] * q))


def total_reflectance(layer: Layer, *, eta: float | None = None) -> np.ndarray:
    """Jensen's closed-form total diffuse reflectance of the dipole, (3,).

    R_d = (alpha'/2)(1 + exp(-(4/3) A sqrt(3(1-alpha')))) exp(-sqrt(3(1-alpha'))),
    Jensen et al. 2001, eq. 7.
    """
    A = boundary_coefficient(layer.eta if eta is None else eta)
    a = layer.albedo_prime
    s = np.sqrt(3.0 * (1.0 - a))
    return 0.5 * a * (1.0 + np.exp(-4.0 / 3.0 * A * s)) * np.exp(-s)
