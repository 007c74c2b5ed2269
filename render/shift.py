"""The oblique-incidence shift of multiple scattering on a mesh: a material-independent operator.

Units: mm; the shift field is dimensionless (sin of the refraction angle along the surface).

Light entering a turbid medium at an angle alpha_t (inside, from the
normal) does not diffuse from its entry point: the centre of its diffuse
reflectance moves forward along the light's travel by

    Delta = sin(alpha_t) / sigma_t'                      (Wang & Jacques 1995)

(sigma_t' = sigma_a + sigma_s' of the top layer; derived from the diffusion
source at one transport mean free path along the refracted beam, and
checked there against Monte Carlo).  The transports sum the normal-incidence
profile about each entry point, so the renderer applies the shift to the
per-vertex multiple-scattering radiance f (the dot product's result):

    f_shifted(x) = f(x - Delta t(x)) ~ f(x) - Delta (t . grad f)(x),

with t(x) the irradiance-weighted travel of the refracted light along the
surface at x (|t| = sin alpha_t; where no light reaches x, that of the
nearest lit vertex: its light came from there).  ``D`` = the directional
derivative t . grad, as a sparse (n, n) matrix: per vertex a least-squares
gradient in the tangent plane over its ``K_NEIGHBOURS`` nearest vertices.
It depends on the mesh, the lights, the shadows and the top layer's index
(the refraction), not on the absorption or scattering: it is built once with
the renderer, and each edit costs one sparse product.  On a flat, uniformly
lit surface f is constant and the shift changes nothing (the flat half-space
stays exact).

Reference: L. Wang, S. L. Jacques, "Use of a laser beam with an oblique
angle of incidence to measure the reduced scattering coefficient of a turbid
medium", Applied Optics 34, 2362 (1995).
"""

from __future__ import annotations

import numpy as np

from .lighting import Lighting, entering_light
from .mesh import Mesh

__all__ = ["K_NEIGHBOURS", "travel_along_surface", "directional_derivative"]

#: neighbours of the least-squares gradient
K_NEIGHBOURS = 8


def travel_along_surface(mesh: Mesh, lighting: Lighting, visibility, eta: float) -> np.ndarray:
    """t (n, 3): the entering light's direction of travel inside, projected on the surface, irradiance-weighted.

    Its length is sin(alpha_t) of the refracted light (0 for light along the
    normal).  Directional lights and point lights count (the environment,
    diffuse, has no net direction and is left out).  A vertex that no light
    reaches takes the vector of its nearest lit vertex.
    """
    from scipy.spatial import cKDTree

    n = mesh.normals
    tot = np.zeros((mesh.n_vertices, 3))
    wsum = np.zeros(mesh.n_vertices)
    for d, cos, w in entering_light(mesh, lighting, visibility, eta):
        tang = d + cos[:, None] * n  # the travel's part along the surface: |.| = sin(theta_i) in air
        sin_i = np.linalg.norm(tang, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(sin_i[:, None] > 1e-12, tang / np.maximum(sin_i, 1e-300)[:, None], 0.0)
        tot += (w * (sin_i / eta))[:, None] * unit  # Snell: sin(alpha_t) = sin(theta_i) / eta
        wsum += w
    lit = wsum > 0
    t = np.zeros_like(tot)
    t[lit] = tot[lit] / wsum[lit, None]
    if lit.any() and not lit.all():
        _, j = cKDTree(mesh.positions_mm[lit]).query(mesh.positions_mm[~lit])
        t[~lit] = t[lit][j]
    return t


def directional_derivative(mesh: Mesh, t: np.ndarray, k: int = K_NEIGHBOURS):
    """D (n, n) scipy.sparse.csr_matrix: (D f)_i = t_i . grad f at vertex i, by least squares in its tangent plane."""
    from scipy.sparse import csr_matrix
    from scipy.spatial import cKDTree

    p = mesh.positions_mm
    nrm = mesh.normals
    nv = mesh.n_vertices
    k = int(min(k, nv - 1))
    if k < 2:
        return csr_matrix((nv, nv))
    _, idx = cKDTree(p).query(p, k=k + 1)
    nb = idx[:, 1:]  # (n, k), the vertex itself left out
    # a tangent basis per vertex
    a = np.where(np.abs(nrm[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(nrm, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(nrm, e1)
    dp = p[nb] - p[:, None, :]  # (n, k, 3)
    X = np.stack([np.einsum("nkc,nc->nk", dp, e1), np.einsum("nkc,nc->nk", dp, e2)], axis=-1)  # (n, k, 2)
    XtX = np.einsum("nki,nkj->nij", X, X) + 1e-12 * np.eye(2)
    tt = np.stack([np.einsum("nc,nc->n", t, e1), np.einsum("nc,nc->n", t, e2)], axis=-1)  # (n, 2)
    # (D f)_i = tt_i . (X^T X)^-1 X^T (f_nb - f_i) = sum_j alpha_ij (f_j - f_i)
    alpha = np.einsum("ni,nki->nk", np.linalg.solve(XtX, tt[..., None])[..., 0], X)  # (n, k)
    rows = np.repeat(np.arange(nv), k + 1)
    cols = np.concatenate([nb, np.arange(nv)[:, None]], axis=1).ravel()
    vals = np.concatenate([alpha, -alpha.sum(axis=1, keepdims=True)], axis=1).ravel()
    return csr_matrix((vals, (rows, cols)), shape=(nv, nv))
