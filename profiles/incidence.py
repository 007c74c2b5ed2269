"""A flat half-space lit by a broad beam at any angle: the exact exit radiance, per unit entering power.

Units: cosines; outputs dimensionless (pi L / E_entering, E_entering the
power per unit surface area that crossed into the medium).  What a renderer
needs where the light is locally uniform: how much of the light that entered
comes back, and in which directions, as a function of the angle it came in
at.  :mod:`layerlux.profiles.exact` has the same half-space for a normal
pencil beam resolved in radius; this module has it for every entering angle,
resolved in angle only.

Multiple scattering (n >= 2): tables
------------------------------------
``scripts/make_incidence_table.py`` runs the conservative walks of
:mod:`layerlux.profiles.halfspace_mc` with the beam entering at internal
cosines ``mu_in`` (1 down to 0.1), every index node in one set of walks, and
keeps, per (g, eta, mu_in), the exit mass per scattering-count bin with four
angular moments mu_o^0..mu_o^3 of the exit cosine in air (summed over the
surface).  For a material the bins are weighted by a^n, exactly as in
:mod:`layerlux.profiles.exact` (the same count-bin quadrature and the same
n^-3/2 closure of the histories longer than n_max), and the moments become
the exit radiance on the same basis (:func:`exact.radiance_basis`).  The azimuth of
the exit about the normal is averaged out (the radiance is that of the ring
at mu_o): for oblique light the multiply-scattered light is not quite
symmetric about the normal, and this ring average is an approximation
(stated where it is used).

Single scattering (n = 1): closed form (Hanrahan & Krueger 1993)
----------------------------------------------------------------
Light entering with irradiance E (per unit surface area, after the Fresnel
loss) travels at internal cosine mu_i; scattered once at depth z towards the
internal direction with cosine mu_o it leaves after the path z / mu_o:

    L_inside = a E p(cos Theta) / (mu_i + mu_o),
    pi L_air / E = pi a p(cos Theta) T_F(mu_o) / (eta^2 (mu_i + mu_o))
                   x (1 - exp(-tau_d (1/mu_i + 1/mu_o)))    (a top layer of optical depth tau_d),

Theta the angle between the two propagation directions, T_F the Fresnel
transmittance of the exit, 1 / eta^2 the change of radiance across the
boundary.  The tables' own once-scattered tally is kept as a check of both.

References
----------
P. Hanrahan, W. Krueger, "Reflection from layered surfaces due to subsurface
scattering", SIGGRAPH 1993; A. Kienle, M. S. Patterson, Phys. Med. Biol. 41,
2221 (1996) (one simulation for every albedo).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from .exact import (_hg, _lagrange, _reduced_albedo_to_node, count_weights, radiance_rows, tail_weights,
                    unpack_g_node)
from .fresnel import fresnel_reflectance

__all__ = ["IncidenceTable", "table", "in_range", "multiple_moments", "multiple_radiance", "single_radiance",
           "single_total", "MU_NODES"]  # fmt: skip

TABLE_FORMAT = "layerlux.incidence-table/1"

#: internal entering cosines of the tables (the lowest is held below it)
MU_NODES = (1.0, 0.85, 0.7, 0.55, 0.4, 0.25, 0.1)


@dataclass(frozen=True)
class IncidenceTable:
    """The tables of one file (see the module notes)."""

    g: np.ndarray  # (G,)
    etas: np.ndarray  # (E,)
    mu: np.ndarray  # (U,) entering cosines, decreasing
    n_edges: tuple  # G arrays of count-bin edges
    H: tuple  # G arrays (E, U, NB_g, M): exit mass x mu_o^m per entering packet
    tail_c: np.ndarray  # (G, E, U): C of the n^-3/2 tail beyond n_max
    tail_ang: np.ndarray  # (G, E, U, M): angular moments of the tail, normalised to m = 0
    single: np.ndarray  # (G, E, U): once-scattered exits per entering packet (a = 1), the check
    n_max: np.ndarray  # (G,)
    provenance: dict

    @classmethod
    def from_npz(cls, path) -> "IncidenceTable":
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        if str(d.get("format")) != TABLE_FORMAT:
            raise ValueError(f"{path} is not a {TABLE_FORMAT} file")
        gs = d["g"].astype(float)
        G, E, U = gs.size, d["etas"].size, d["mu"].size
        M = d["H"].shape[-1]
        Hs, edges_l, nmax = [], [], []
        tail_c = np.zeros((G, E, U))
        tail_a = np.zeros((G, E, U, M))
        for i in range(G):
            e, nb, H, n_max, last = unpack_g_node(d, i)  # last: the last octave, the tail's angular distribution
            Hs.append(H)
            edges_l.append(e)
            nmax.append(n_max)
            m0 = H[:, :, last, 0].sum(axis=2)
            with np.errstate(invalid="ignore", divide="ignore"):
                tail_a[i] = np.nan_to_num(H[:, :, last, :].sum(axis=2) / m0[..., None])
            tail_c[i] = 0.5 * d["truncated"][i] * math.sqrt(n_max + 0.5)
        return cls(gs, d["etas"].astype(float), d["mu"].astype(float), tuple(edges_l), tuple(Hs), tail_c, tail_a,
                   d["single"].astype(float), np.array(nmax), json.loads(str(d["provenance"])))  # fmt: skip

    def tail_total(self, gi: int, a: np.ndarray) -> np.ndarray:
        """Mass of the histories longer than n_max for albedos a, (C,) per (E, U): (C, E, U)."""
        w = tail_weights(int(self.n_max[gi]), np.atleast_1d(np.asarray(a, float)))  # (C, K)
        return w.sum(axis=1)[:, None, None] * self.tail_c[gi][None]

    def moments(self, gi: int, a: np.ndarray) -> np.ndarray:
        """Exit moments of multiple scattering for albedos a at g node gi, (C, E, U, M)."""
        cw = count_weights(self.n_edges[gi], a)  # (C, NB)
        body = np.einsum("cb,eubm->ceum", cw, self.H[gi])
        return body + self.tail_total(gi, a)[..., None] * self.tail_ang[gi][None]


def _table_path():
    return resources.files("layerlux.profiles.data").joinpath("incidence_table.npz")


@lru_cache(maxsize=1)
def table() -> IncidenceTable:
    """The incidence table shipped with layerlux (loaded once)."""
    with resources.as_file(_table_path()) as p:
        return IncidenceTable.from_npz(p)


def in_range(eta: float, g: float) -> bool:
    tab = table()
    return float(tab.etas[0]) <= eta <= float(tab.etas[-1]) and float(tab.g[0]) <= g <= float(tab.g[-1])


def multiple_moments(sigma_a, sigma_s_prime, eta: float, g: float) -> np.ndarray:
    """Multiple scattering's exit moments per unit entering power at every table cosine, (C, U, M).

    Moment m is the exit mass times mu_o^m (mu_o the exit cosine in air);
    m = 0 is the total diffuse reflectance of multiple scattering.  Index and
    g between nodes: Lagrange in log at equal reduced albedo, cubic in eta and
    linear in g, as in :mod:`layerlux.profiles.exact`.
    """
    tab = table()
    sa = np.atleast_1d(np.asarray(sigma_a, float))
    ssp = np.atleast_1d(np.asarray(sigma_s_prime, float))
    ap = ssp / (sa + ssp)
    gidx, gw = _lagrange(tab.g, g, 1)
    eidx, ew = _lagrange(tab.etas, eta, 3)
    logs = 0.0
    for gi, wg in zip(gidx, gw):
        a_g, _ = _reduced_albedo_to_node(ap, float(tab.g[gi]))
        mom = tab.moments(gi, a_g)  # (C, E, U, M)
        acc = 0.0
        for ei, we in zip(eidx, ew):
            acc = acc + we * np.log(np.maximum(mom[:, ei], 1e-300))
        logs = logs + wg * acc
    return np.exp(logs)


def _mu_weights(mu_in: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower node, upper node, weight of the upper) for linear interpolation in the entering cosine."""
    mu = table().mu[::-1]  # increasing
    x = np.clip(np.asarray(mu_in, float), mu[0], mu[-1])
    hi = np.clip(np.searchsorted(mu, x, side="left"), 1, mu.size - 1)
    lo = hi - 1
    t = (x - mu[lo]) / (mu[hi] - mu[lo])
    U = mu.size
    return U - 1 - lo, U - 1 - hi, t


def multiple_radiance(sigma_a, sigma_s_prime, eta: float, g: float, mu_in, mu_out) -> np.ndarray:
    """pi L / E of multiple scattering towards exit cosines ``mu_out`` (in air) for entering cosines ``mu_in``.

    ``mu_in`` (internal) and ``mu_out`` broadcast together; one channel gives
    their shape, C channels (C,) + that shape.  Linear in mu_in between the
    table's cosines, held below the lowest (0.1); the radiance in mu_out is
    rebuilt from the moments on :func:`exact.radiance_basis` (ring average about the normal).
    """
    scalar = np.ndim(sigma_a) == 0 and np.ndim(sigma_s_prime) == 0
    mom = multiple_moments(sigma_a, sigma_s_prime, eta, g)  # (C, U, M)
    mi, mo = np.broadcast_arrays(np.asarray(mu_in, float), np.asarray(mu_out, float))
    M = mom.shape[-1]
    lo, hi, t = _mu_weights(mi)
    Q = np.pi * radiance_rows(mo, M, eta)  # (..., M): pi L = Q . moments
    out = (1.0 - t) * np.einsum("c...m,...m->c...", mom[:, lo], Q) + t * np.einsum("c...m,...m->c...", mom[:, hi], Q)
    out = np.maximum(out, 0.0)
    return out[0] if scalar else out


def single_radiance(sigma_a: float, sigma_s_prime: float, eta: float, g: float, mu_in, mu_out_air, cos_phi,
                    depth_mm: float = math.inf) -> np.ndarray:  # fmt: skip
    """pi L / E of single scattering towards an exit cosine in air, for light entering at internal cosine mu_in.

    ``cos_phi``: the cosine of the azimuth between the entering light's
    direction of travel and the exit direction, about the normal (-1: the
    camera on the light's side).  Broadcasts.  ``depth_mm``: only events
    above this depth (a top layer).  Zero beyond the critical angle.
    """
    mu_i = np.clip(np.asarray(mu_in, float), 1e-6, 1.0)
    mu_a = np.clip(np.asarray(mu_out_air, float), 0.0, 1.0)
    sin_o = np.sqrt(1.0 - mu_a * mu_a) / eta
    mu_o = np.sqrt(np.maximum(1.0 - sin_o * sin_o, 1e-12))  # internal exit cosine
    sin_i = np.sqrt(1.0 - mu_i * mu_i)
    # travel directions: in (sin_i, 0, -mu_i), out (sin_o cos phi, sin_o sin phi, mu_o) (z up)
    cos_t = sin_i * sin_o * np.asarray(cos_phi, float) - mu_i * mu_o
    sigma_s = sigma_s_prime / (1.0 - g)
    st = sigma_a + sigma_s
    a = sigma_s / st
    t_f = 1.0 - fresnel_reflectance(mu_o, eta)
    out = np.pi * a * _hg(cos_t, g) * t_f / (eta * eta * (mu_i + mu_o))
    if math.isfinite(depth_mm):
        out = out * -np.expm1(-st * depth_mm * (1.0 / mu_i + 1.0 / mu_o))
    return out


def single_total(a: float, eta: float, g: float, mu_in: float, n: int = 48) -> float:
    """Once-scattered exits per entering packet, all directions (the tables' check): a int L mu_o T dOmega inside."""
    x, w = np.polynomial.legendre.leggauss(n)
    mu_c = math.sqrt(1.0 - 1.0 / eta**2) if eta > 1.0 else 0.0
    t = 0.5 * (x + 1.0)
    mu = mu_c + (1.0 - mu_c) * t * t  # internal exit cosines above the critical one; T_F ~ sqrt(mu - mu_c)
    jac = 2.0 * (1.0 - mu_c) * t * 0.5 * w
    phi = np.pi * (x + 1.0)  # 0 .. 2 pi
    wphi = np.pi * w
    sin_i = math.sqrt(1.0 - mu_in * mu_in)
    sin_o = np.sqrt(1.0 - mu * mu)
    cos_t = sin_i * sin_o[:, None] * np.cos(phi)[None, :] - mu_in * mu[:, None]
    f = _hg(cos_t, g) * (1.0 - fresnel_reflectance(mu, eta))[:, None] * (mu / (mu_in + mu))[:, None]
    return a * float(np.sum(jac[:, None] * wphi[None, :] * f))
