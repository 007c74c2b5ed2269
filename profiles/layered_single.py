"""Single scattering of the layers below the top one, in closed form (a normal beam, every layer of a stack).

Units: r in mm, coefficients in mm^-1; Q = pi L / P per unit power incident
on the sample, (3, n), channel first.

The top layer's single scattering is :func:`layerlux.profiles.exact.single`
with ``depth_mm`` its thickness.  A packet scattered once at depth s inside a
deeper layer j reached it straight down (the beam is normal to every face),
through the layers above with their attenuation e^(-sigma_t d) and the
interfaces' normal transmittance, and leaves towards a camera at theta_o in
air along the refracted line of sight: at theta_k in layer k
(eta_k sin theta_k = sin theta_o), attenuated by e^(-sigma_t d / mu_k) and
transmitted by each interface's Fresnel factor at that angle.  It leaves at

    r = R_j + s tan theta_j,        R_j = sum_{k<j} d_k tan theta_k,

so, as for a half-space (the radiance's n^2 law and the etendue
eta_j^2 mu_j dOmega_j = mu_o dOmega_o; ring average over the camera's line),

    Q_j(r) = sigma_s,j p_j(-mu_j) T_down T_up e^(-A_j) e^(-sigma_t,j s (1 + 1/mu_j))
             / (2 r tan theta_j eta_j^2 mu_j),      0 <= s < d_j,

with A_j = sum_{k<j} sigma_t,k d_k (1 + 1/mu_k).  Towards a camera on the
normal all of it leaves at r = 0 (:func:`peak`):

    int Q_j dA = pi a_j T_down T_up e^(-2 sum_{k<j} sigma_t,k d_k) (1 - e^(-2 sigma_t,j d_j)) p_j(-1) / (2 eta_j^2).

Split a half-space into identical layers and the terms sum to the
half-space's closed form (tests/test_layered_single.py).  A once-scattered
packet that a face reflects before it leaves is not in these lines: the
layered Monte Carlo tallies it, and leaves out of an oblique camera's window
only the direct singles this module gives
(:func:`layerlux.profiles.layered_mc.camera_window`, ``Histories.direct``).
"""

from __future__ import annotations

import math

import numpy as np

from .exact import _hg
from .fresnel import fresnel_reflectance
from .layer import LayerStack

__all__ = ["radiance", "peak"]


def _crossings(stack: LayerStack, sin_o: float):
    """Per layer k: (mu_k, tan theta_k, T_down to it, T_up from it to air) for a camera at sin theta_o = sin_o,
    the transmissions as products over the faces crossed (normal incidence going down)."""
    layers = stack.layers
    etas = np.array([layer.eta for layer in layers], float)
    sin_k = sin_o / etas
    mu = np.sqrt(1.0 - sin_k**2)
    tan = sin_k / mu
    above = np.concatenate([[1.0], etas[:-1]])  # the medium above each layer
    # down: the beam enters layer k through the faces 0..k at normal incidence
    t_face_down = 1.0 - ((etas - above) / (etas + above)) ** 2
    t_down = np.cumprod(t_face_down)
    # up: from layer k through the faces k..0 at its own angle in each, seen from below (index eta_i / eta_above)
    t_face_up = 1.0 - fresnel_reflectance(mu, etas / above)
    t_up = np.cumprod(t_face_up)
    return mu, tan, t_down, t_up


def _layer_optics(stack: LayerStack):
    """Per layer (L, 3): sigma_s and sigma_t (true, from sigma_s' and g), and the thickness (L,)."""
    ss = np.array([np.asarray(layer.sigma_s_prime, float) / (1.0 - layer.g) for layer in stack.layers])
    st = np.array([np.asarray(layer.sigma_a, float) for layer in stack.layers]) + ss
    d = np.array([layer.thickness for layer in stack.layers], float)
    return ss, st, d


def radiance(stack: LayerStack, r_mm: np.ndarray, view_deg: float) -> np.ndarray:
    """Q(r) of the once-scattered light of every layer below the top one towards a camera at ``view_deg`` > 0
    (ring average), (3, n); zeros for a single layer or at view 0 (where it is :func:`peak`)."""
    r = np.asarray(r_mm, float)
    out = np.zeros((3, r.size))
    sin_o = math.sin(math.radians(view_deg))
    if len(stack.layers) < 2 or sin_o <= 0.0:
        return out
    mu, tan, t_down, t_up = _crossings(stack, sin_o)
    ss, st, d = _layer_optics(stack)
    offset = 0.0  # R_j
    att = np.zeros(3)  # A_j
    for j, layer in enumerate(stack.layers):
        if j > 0:
            s = (r - offset) / tan[j]
            inside = (s >= 0.0) & (r > 0.0) & (s < d[j] if math.isfinite(d[j]) else True)
            if inside.any():
                amp = ss[j] * float(_hg(-mu[j], layer.g)) * t_down[j] * t_up[j] / (2.0 * tan[j] * layer.eta**2 * mu[j])
                with np.errstate(under="ignore"):
                    decay = np.exp(-att[:, None] - st[j][:, None] * s[inside][None, :] * (1.0 + 1.0 / mu[j]))
                out[:, inside] = amp[:, None] * decay / r[inside][None, :]
        if not math.isfinite(d[j]):
            break
        offset += d[j] * tan[j]
        att = att + st[j] * d[j] * (1.0 + 1.0 / mu[j])
    return out


def peak(stack: LayerStack) -> np.ndarray:
    """int Q dA of the once-scattered light of every layer below the top one towards a camera on the normal, (3,)
    (all of it leaves at r = 0); zeros for a single layer."""
    out = np.zeros(3)
    if len(stack.layers) < 2:
        return out
    _, _, t_down, t_up = _crossings(stack, 0.0)
    ss, st, d = _layer_optics(stack)
    depth = np.zeros(3)  # sum_{k<j} sigma_t,k d_k
    for j, layer in enumerate(stack.layers):
        if j > 0:
            inner = -np.expm1(-2.0 * st[j] * d[j]) if math.isfinite(d[j]) else 1.0
            out += (math.pi * (ss[j] / st[j]) * t_down[j] * t_up[j] * float(_hg(-1.0, layer.g)) / (2.0 * layer.eta**2)
                    * np.exp(-2.0 * depth) * inner)  # fmt: skip
        if not math.isfinite(d[j]):
            break
        depth = depth + st[j] * d[j]
    return out

