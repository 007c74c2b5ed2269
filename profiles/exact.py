"""Exact radiative transfer of a half-space: the tabulated Monte Carlo.

Units: r in mm, coefficients in mm^-1; flux profiles R(r) in mm^-2 per unit
power *entering* the surface; the camera's quantity Q(r) = pi L(r) / P in
mm^-2 per unit power *incident* on the sample (the Fresnel loss of the beam
at entry included).  Outputs are (3, n), channel first.

The model
---------
For a homogeneous half-space every length scales with 1 / sigma_t, and a
history with n scattering events carries the weight a^n of the albedo.  The
tables (:mod:`layerlux.profiles.halfspace_mc`, made by
``scripts/make_halfspace_tables.py``) hold, per Henyey-Greenstein g and
refractive index, the conservative medium's exits binned in reduced radius,
in n and in six angular moments (mu_o^0 .. mu_o^5) of the exit cosine in air.  For a material:

1. multiple scattering (n >= 2): the bins are summed with the weights a^n
   (averaged over each count bin), which is exact up to the tables' noise;
   histories longer than the simulation's cut n_max are closed by their
   diffusion asymptote (count density C n^-3/2 fixed by the mass the cut left,
   a Gaussian lateral spread whose variance per event is measured in the last
   octave of the table, and the angular distribution of that octave), summed
   on fixed quadrature nodes in n (:data:`_TAIL_PANELS`) inside the table and
   in closed form (:func:`tail_integral`) beyond its last radius;
2. the bins' annulus averages become point values by correcting each for the
   local log slope and curvature of the profile, then a cubic in log r;
3. the exit radiance towards a camera at mu_o is rebuilt from the first four
   moments (:data:`RADIANCE_MOMENTS`) as T(mu_i) times a cubic in the internal
   cosine mu_i (:func:`radiance_basis`: the Fresnel transmittance out, which
   plain powers of mu_o cannot follow), its shape smoothed along the radius
   (:data:`ANGLE_SMOOTHING`) while the flux keeps the tallied value; the
   tables also hold the radiance along the normal itself, tallied by a
   collision estimator (``U``: every event after the first scores the
   radiance it sends straight up and out), which the moments cannot pin near
   the beam, where the exit light is peaked: inside 1-3 transport mean free
   paths (:data:`NORMAL_TALLY_X`) a view or cone within 10-20 degrees of the
   normal (:data:`NORMAL_DEG`) takes U's correction to the moments' value
   on the normal (:meth:`HalfspaceTable._projected`);
4. index and g between the table's nodes: Lagrange interpolation of log Q at
   equal reduced albedo a' = sigma_s' / sigma_t' and reduced radius
   r sigma_t' (where the similarity relation makes the profiles nearly
   alike), cubic in eta, linear in g;
5. single scattering (n = 1) in closed form for the true g and eta: for a
   camera at angle theta_o the once-scattered light leaves along the line
   r = z tan(theta_i) of the camera's azimuth (ring average below); at
   theta_o = 0 it all leaves at r = 0 (:func:`peak`).

    Q_1(r) = a T_in T_F(mu_i) p(-mu_i) sigma_t^2 exp(-rho (1 + 1/mu_i) / tan theta_i)
             / (2 eta^2 mu_i tan(theta_i) rho),                 rho = sigma_t r,

with T_in, T_F the Fresnel transmittances at entry and exit and p the HG
phase function per steradian.

References
----------
S. Chandrasekhar, Radiative Transfer (1950), ch. III-IV (the H-function
checks of the tests); A. Kienle, M. S. Patterson, Phys. Med. Biol. 41, 2221
(1996) (one simulation for every albedo); P. Hanrahan, W. Krueger,
SIGGRAPH 1993 (single scattering below a dielectric boundary).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numba
import numpy as np

from .fresnel import fresnel_reflectance, normal_transmittance

__all__ = ["HalfspaceTable", "table", "in_range", "multiple", "single", "single_flux", "peak", "totals"]

TABLE_FORMAT = "layerlux.halfspace-table/1"
#: log bins at the low end whose slope extends the profile below the table
_LOW_FIT = 4
#: a relative level below which a table value counts as empty
_EMPTY = 1e-300
#: angular moments used to rebuild the radiance (four functions of :func:`radiance_basis`; for eta 1 a cubic
#: in mu_o): against Chandrasekhar's H-function reflection law (eta 1, g 0, albedo 0.1-0.999, mu 0.3-1) the
#: cubic is within 0.45%, while the quintic of all six moments the table holds amplifies their noise at
#: mu = 1 to 2% (tests/test_exact.py)
RADIANCE_MOMENTS = 4
#: width (radial bins, 1/24 decade each) of the Gaussian that smooths the angular factor along the radius
ANGLE_SMOOTHING = 2.0
#: reduced radii (transport mean free paths) between which the camera on the normal passes from the tables'
#: collision estimator to the moments' rebuild (HalfspaceTable._projected)
NORMAL_TALLY_X = (1.0, 3.0)
#: width (radial bins) of the Gaussian that smooths U's factor (HalfspaceTable._projected)
NORMAL_SMOOTHING = 1.0
#: order of the Lagrange interpolation between the tables' g nodes (1: linear)
G_ORDER = 1


def _lagrange(nodes: np.ndarray, x: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices and weights of a Lagrange stencil of ``order`` + 1 nodes around x (fewer near the ends)."""
    n = nodes.size
    k = min(order + 1, n)
    i = int(np.searchsorted(nodes, x))
    lo = max(0, min(i - (k + 1) // 2, n - k))
    idx = np.arange(lo, lo + k)
    exact = np.nonzero(np.abs(nodes[idx] - x) <= 1e-12)[0]
    if exact.size:
        return idx[exact[:1]], np.ones(1)
    xs = nodes[idx]
    w = np.ones(k)
    for a in range(k):
        for b in range(k):
            if a != b:
                w[a] *= (x - xs[b]) / (xs[a] - xs[b])
    return idx, w


@dataclass(frozen=True, eq=False)
class HalfspaceTable:
    """The tables of one file, ready to evaluate (see the module notes)."""

    g: np.ndarray  # (G,)
    etas: np.ndarray  # (E,)
    x_edges: np.ndarray  # (X + 1,)
    n_edges: tuple  # G arrays of count-bin edges
    H: tuple  # G arrays (E, X, NB_g, M) float64: exit mass x mu^m per entering packet
    tail_c: np.ndarray  # (G, E) C of the n^-3/2 tail
    tail_kappa: np.ndarray  # (G, E) <x^2> / n of the tail, reduced units
    tail_ang: np.ndarray  # (G, E, M) angular moments of the tail, normalised to m = 0
    n_max: np.ndarray  # (G,) int
    provenance: dict
    #: G arrays (E, X, NB_g) float64: the collision estimator's radiance along the normal (L x area per entering
    #: packet), or None for a table without it
    U: tuple | None = None

    @property
    def n_moments(self) -> int:
        return self.H[0].shape[-1]

    @property
    def x_log_centres(self) -> np.ndarray:
        e = self.x_edges[1:-1]
        return np.sqrt(e[:-1] * e[1:])

    @property
    def dln_x(self) -> float:
        return float(math.log(self.x_edges[2] / self.x_edges[1]))

    @classmethod
    def from_npz(cls, path) -> "HalfspaceTable":
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        if str(d.get("format")) != TABLE_FORMAT:
            raise ValueError(f"{path} is not a {TABLE_FORMAT} file")
        x_lo, x_hi, per_dec = float(d["x_lo"]), float(d["x_hi"]), int(d["per_decade"])
        dln = math.log(10.0) / per_dec
        n_log = int(round(math.log(x_hi / x_lo) / dln))
        x_edges = np.concatenate([[0.0], x_lo * np.exp(dln * np.arange(n_log + 1)), [np.inf]])
        gs = d["g"].astype(float)
        Hs, Us, edges_l, nmax = [], [], [], []
        G, E = gs.size, d["etas"].size
        M = d["H"].shape[-1]
        tail_c = np.zeros((G, E))
        tail_k = np.zeros((G, E))
        tail_a = np.zeros((G, E, M))
        for i in range(G):
            e, nb, H, n_max, last = unpack_g_node(d, i)
            Hs.append(H)
            if "U" in d:
                Us.append(d["U"][i, ..., :nb].astype(np.float64))
            edges_l.append(e)
            nmax.append(n_max)
            # the tail: its mass fixes C; the last octave gives its spread and its angles
            nbar = np.sqrt(e[:-1] * (e[1:] - 1.0))[last]
            m0 = H[:, :, last, 0].sum(axis=1)  # (E, 6)
            rho2 = d["rho2"][i, :, last]
            with np.errstate(invalid="ignore", divide="ignore"):
                kappa_rho = rho2.sum(axis=1) / (m0 * nbar).sum(axis=1)
                ang = H[:, :, last, :].sum(axis=(1, 2)) / m0.sum(axis=1)[:, None]
            tail_c[i] = 0.5 * d["truncated"][i] * math.sqrt(n_max + 0.5)
            tail_k[i] = kappa_rho * (1.0 - gs[i]) ** 2
            tail_a[i] = np.nan_to_num(ang)
        prov = json.loads(str(d["provenance"]))
        return cls(gs, d["etas"].astype(float), x_edges, tuple(edges_l), tuple(Hs), tail_c, tail_k, tail_a,
                   np.array(nmax), prov, tuple(Us) if Us else None)  # fmt: skip

    @lru_cache(maxsize=1)
    def bin_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`_bin_geometry` of the tables' radial bins (computed once)."""
        return _bin_geometry(self.x_edges)

    # -- one node -------------------------------------------------------------------
    def count_weights(self, gi: int, a) -> np.ndarray:
        """Mean of a^n over each count bin of g node ``gi``, with the n^-3/2 density of returns, (NB,) or (C, NB).

        ``a``: an albedo, or an array of C of them.
        """
        return _weights_of(self._count_quadrature(gi), a)

    @lru_cache(maxsize=16)
    def _count_quadrature(self, gi: int):
        return _count_quadrature(self.n_edges[gi])

    @lru_cache(maxsize=256)
    def _projected(self, gi: int, ei: int, key) -> np.ndarray:
        """The table projected on a view, (X, NB): the flux tally times an angular factor smoothed in radius.

        The angular shape of the exit light changes slowly with radius, while
        its polynomial's value at one cosine amplifies the moments' noise
        (most at mu = 1); so the factor (projected / flux) is taken from the
        moments smoothed along ln x by a Gaussian of ANGLE_SMOOTHING bins,
        and the flux itself is left as tallied.

        Along the normal (key ("view", 0.0)) near the beam the factor is the
        tables' own tally of that radiance, the collision estimator U, where
        the table has it: four moments cannot pin the radiance at mu = 1
        where the exit light is peaked or flattened (they read 4-5% high at
        0.1-0.3 mean free paths at g = 0, eta 1.4, against direct counts in
        5- and 10-degree cones of 1.2e7 histories).  Beyond the beam the
        moments' rebuild is unbiased (within 0.5% from 1 mfp out) and its
        tables hold more packets than U's, so the factor passes from U's to
        the moments' between :data:`NORMAL_TALLY_X` transport mean free paths.
        A view or a cone near the normal takes the moments' error on the
        normal as its own (:func:`_normal_weight`): the same direct counts
        put the true radiance averaged over a 5- or 10-degree cone within
        0.5% of its value on the normal near the beam, and 15- and 20-degree
        cones 1-4% above it.
        """
        H = self.H[gi][ei]
        q = self.q(key, ei)
        if key is None:
            return np.ascontiguousarray(H[..., 0])
        from scipy.ndimage import gaussian_filter1d

        Hs = gaussian_filter1d(H, ANGLE_SMOOTHING, axis=0, mode="nearest")
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(Hs[..., 0] > 0, (Hs @ q) / Hs[..., 0], 0.0)
            near = _normal_weight(key) if self.U is not None else 0.0
            if near > 0.0:
                # U's own factor, smoothed less than the moments': near the beam it climbs steeply as x falls
                # (x15 from 0.2 to 0.003 mfp at g 0.75), differently in each count bin, and smoothing U and the
                # flux apart over ANGLE_SMOOTHING bins read it 2-10% low there (measured per bin against the
                # unsmoothed factor); one bin keeps that to ~1% and halves U's own noise (4e5 packets).  Split
                # half-spaces against the tables (benchmarks/layered_camera.py, view 0): 95th percentile 4.8%,
                # worst 10.1% (unsmoothed 4.4 / 14.5%, two bins 5.9 / 10.0%, the moments 5.6 / 13.7%)
                H0 = gaussian_filter1d(H[..., 0], NORMAL_SMOOTHING, axis=0, mode="nearest")
                Us = gaussian_filter1d(self.U[gi][ei], NORMAL_SMOOTHING, axis=0, mode="nearest")
                by_u = np.where(H0 > 0, np.pi * Us / np.where(H0 > 0, H0, 1.0), 0.0)
                by_moments_0 = np.where(Hs[..., 0] > 0, (Hs @ self.q(("view", 0.0), ei)) / Hs[..., 0], 0.0)
                # the moments' error on the normal, taken as the error over a view or cone near it
                factor = factor + near * self._normal_share()[:, None] * (by_u - by_moments_0)
        return np.ascontiguousarray(H[..., 0] * np.maximum(factor, 0.0))

    @lru_cache(maxsize=1)
    def _normal_share(self) -> np.ndarray:
        """(X,) the weight of U's factor per radial bin: 1 inside NORMAL_TALLY_X[0], 0 beyond NORMAL_TALLY_X[1],
        linear in ln x between (bin 0, the core, 1; the last bin, beyond the table, 0)."""
        x0, x1 = NORMAL_TALLY_X
        c = np.concatenate([[0.0], self.x_log_centres, [np.inf]])
        with np.errstate(divide="ignore"):
            s = (math.log(x1) - np.log(np.maximum(c, 1e-300))) / math.log(x1 / x0)
        return np.clip(s, 0.0, 1.0)

    @lru_cache(maxsize=64)
    def _tail_matrix(self, gi: int, ei: int) -> np.ndarray:
        """The Rayleigh mass of every radial bin at each node n_k of the tail's quadrature, (K, X)."""
        n = (float(self.n_max[gi]) + 0.5) / _TAIL_U[0] ** 2
        with np.errstate(under="ignore"):
            cdf = -np.expm1(-(self.x_edges[None, :] ** 2) / (self.tail_kappa[gi, ei] * n[:, None]))
        cdf[:, -1] = 1.0
        return np.diff(cdf, axis=1)

    def q(self, key, ei: int) -> np.ndarray:
        """The angular vector (M,) of a view key (see :func:`_q_vector`) for index node ``ei``."""
        return _q_vector(key, self.n_moments, float(self.etas[ei]))

    def bin_mass(self, gi: int, ei: int, a: float, q: np.ndarray, key="unkeyed") -> np.ndarray:
        """Exit mass of every radial bin, projected on the angular vector q (M,), (X,) or (C, X) for C albedos.

        ``key`` names q so that the projected table is cached (any hashable; "unkeyed" computes it afresh);
        a key's q is that of index node ``ei`` (:meth:`q`).
        """
        Hq = self._projected(gi, ei, key) if key != "unkeyed" else self.H[gi][ei] @ q
        mass = self.count_weights(gi, a) @ Hq.T
        w = tail_weights(int(self.n_max[gi]), a)
        return mass + self.tail_c[gi, ei] * (w @ self._tail_matrix(gi, ei)) * float(self.tail_ang[gi, ei] @ q)

    @lru_cache(maxsize=64)
    def _node_stack(self, gi: int, eis: tuple, key) -> np.ndarray:
        """The projected tables of index nodes ``eis`` at g node ``gi`` and their tails' Rayleigh masses scaled by
        C and the tail's angular factor, as one matrix (NB + K, E' X): what :meth:`bin_mass` sums, for one product
        with the count and tail weights of every albedo (:meth:`bin_masses`)."""
        hq = np.stack([self._projected(gi, ei, key).T for ei in eis])  # (E', NB, X)
        pt = np.stack([self._tail_matrix(gi, ei) * (self.tail_c[gi, ei] * float(self.tail_ang[gi, ei] @ self.q(key, ei)))
                       for ei in eis])  # fmt: skip
        both = np.concatenate([hq, pt], axis=1)  # (E', NB + K, X)
        return np.ascontiguousarray(both.transpose(1, 0, 2).reshape(both.shape[1], -1))

    @lru_cache(maxsize=16)
    def _weight_nodes(self, gi: int):
        """The count bins' 4-point rule and the tail's quadrature of g node ``gi`` as :func:`_albedo_weights`
        takes them."""
        N = float(self.n_max[gi]) + 0.5
        return (*self._count_quadrature(gi), N / _TAIL_U[0] ** 2, 2.0 / math.sqrt(N) * _TAIL_U[1])

    def bin_masses(self, gi: int, eis: tuple, a: np.ndarray, key) -> np.ndarray:
        """:meth:`bin_mass` of C albedos at every index node of ``eis`` at once, (E', C, X); the count and
        tail weights, which do not depend on the index, computed once and applied in one matrix product."""
        both = self._node_stack(gi, eis, key)
        w = _albedo_weights(np.atleast_1d(np.asarray(a, float)), *self._weight_nodes(gi))  # (C, NB + K)
        return (w @ both).reshape(w.shape[0], len(eis), -1).transpose(1, 0, 2)

    def tail_density(self, gi: int, ei: int, a, x: np.ndarray) -> np.ndarray:
        """The tail's exit density per unit reduced area at radii x (no angular factor), (n,) for one albedo,
        (C, n) for an array of C: C / (pi kappa) int a^n n^-5/2 e^(-x^2 / (kappa n)) dn over n > n_max.

        In closed form (:func:`tail_integral`) where x^2 >= 0.01 kappa N: far out the integrand is peaked in
        n more sharply than the tail's quadrature nodes resolve (a few % off at 100 e-folds); nearer, where
        the closed form would cancel, by the quadrature.
        """
        kap = self.tail_kappa[gi, ei]
        N = float(self.n_max[gi]) + 0.5
        x = np.asarray(x, float)
        b = x**2 / kap
        a1 = np.atleast_1d(np.asarray(a, float))
        out = np.empty((a1.size, x.size))
        far = b >= 0.01 * N
        if far.any():
            out[:, far] = tail_integral(int(self.n_max[gi]), a1, b[far])[1]
        if (~far).any():
            # J on the quadrature nodes: the weights carry n^-3/2 dn, the density's integrand one more 1 / n
            n = N / _TAIL_U[0] ** 2
            with np.errstate(under="ignore"):
                out[:, ~far] = (tail_weights(int(self.n_max[gi]), a1) / n) @ np.exp(-b[~far][None, :] / n[:, None])
        out *= self.tail_c[gi, ei] / (np.pi * kap)
        return out[0] if np.ndim(a) == 0 else out


def unpack_g_node(d: dict, i: int):
    """(count edges, bins, H (float64, count bins trimmed), n_max, the last octave's slice) of g node i of a
    table file's arrays (count edges padded with -1)."""
    e = d["n_edges"][i]
    e = e[e >= 0]
    nb = e.size - 1
    return e, nb, d["H"][i, ..., :nb, :].astype(np.float64), int(e[-1] - 1), slice(max(nb - 6, 0), nb)


#: the tail's quadrature over n > n_max: composite Gauss-Legendre in u = sqrt(N / n) (N = n_max + 1/2), on which
#: a^n n^-3/2 dn = 2 N^-1/2 e^(-lambda N / u^2) du is smooth; the panels crowd towards u = 0 (a^n's fall at
#: n ~ 1 / lambda for weak absorption) and u = 1 (its fall within the first n's for strong absorption).
#: Against the closed form (:func:`tail_integral`), lambda N 0-40: the tail's mass
#: within 1e-7, every bin's within 2e-5 (tests/test_exact.py).  (A trapezoid of 240 nodes in ln n, used before,
#: was 0.6% off at lambda N = 2 and 25% at 19.)
_TAIL_PANELS = (0.0, 0.001, 0.003, 0.01, 0.03, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 0.96, 1.0)
_TAIL_PER_PANEL = 6


def _tail_u_nodes() -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(_TAIL_PER_PANEL)
    lo, hi = np.array(_TAIL_PANELS[:-1])[:, None], np.array(_TAIL_PANELS[1:])[:, None]
    return (0.5 * (lo + hi) + 0.5 * (hi - lo) * x).ravel(), (0.5 * (hi - lo) * w).ravel()


_TAIL_U = _tail_u_nodes()


def tail_weights(n_max: int, a) -> np.ndarray:
    """Weights of the tail's quadrature nodes n_k = N / u_k^2: int_N^inf a^n n^-3/2 f(n) dn = sum_k w_k f(n_k)
    (the histories longer than n_max, per unit of their constant C), (K,) or (C, K) for C albedos."""
    N = float(n_max) + 0.5
    with np.errstate(divide="ignore", under="ignore"):
        lam = -np.log(np.clip(np.asarray(a, float), 0.0, 1.0))[..., None]
        return 2.0 / math.sqrt(N) * _TAIL_U[1] * np.exp(-lam * N / _TAIL_U[0] ** 2)


def tail_integral(n_max: int, a, b) -> tuple[np.ndarray, np.ndarray]:
    """(I, J), (C, len(b)) for C albedos a, of the histories longer than n_max per unit of their constant C:

        I(b) = int_N^inf a^n n^-3/2 e^(-b / n) dn,   J(b) = -dI/db = int_N^inf a^n n^-5/2 e^(-b / n) dn,

    N = n_max + 1/2, in closed form.  I(0) is the tail's mass, I(x^2 / kappa) its part beyond radius x of a
    Rayleigh spread of variance kappa n, J(x^2 / kappa) / (pi kappa) its density at x.  With lambda = -ln a,
    A = sqrt(b / N), B = sqrt(lambda N) and G = e^(-lambda N - b / N), the integrals of the inverse Gaussian
    distribution (its CDF: Chhikara & Folks, The Inverse Gaussian Distribution, 1989, ch. 2) give

        I = sqrt(pi / b) / 2 (F1 - F2),
        F1 = e^(-2 sqrt(lambda b)) erfc(B - A),   F2 = e^(2 sqrt(lambda b)) erfc(A + B),
        J = sqrt(pi) / 2 [(F1 - F2) / (2 b^3/2) + sqrt(lambda) (F1 + F2) / b] - A G / b^3/2,
        I(0) = 2 e^(-lambda N) (N^-1/2 - sqrt(pi lambda) erfcx(B)),

    written with erfcx so that nothing overflows (e^(-+2 sqrt(lambda b)) erfc(B -+ A) = G erfcx(B -+ A)).  I is
    accurate to ~1e-10 relative (against adaptive quadrature, tests/test_exact.py); both lose precision to
    cancellation as A -> 0, J as eps / A^2 (use the quadrature there, :func:`tail_weights`).
    """
    from scipy.special import erfcx

    N = float(n_max) + 0.5
    a = np.atleast_1d(np.asarray(a, float))[:, None]
    b = np.asarray(b, float)[None, :]
    with np.errstate(divide="ignore"):
        lam = -np.log(np.clip(a, 1e-300, 1.0))
    s = np.sqrt(lam)
    B = np.sqrt(lam * N)
    bb = np.maximum(b, 1e-300)
    A = np.sqrt(bb / N)
    with np.errstate(under="ignore", over="ignore", invalid="ignore", divide="ignore"):
        G = np.exp(-lam * N - bb / N)
        up = B >= A
        f1 = np.where(up, G * erfcx(np.where(up, B - A, 0.0)),
                      2.0 * np.exp(-2.0 * s * np.sqrt(bb)) - G * erfcx(np.where(up, 0.0, A - B)))  # fmt: skip
        f2 = G * erfcx(A + B)
        i_b = 0.5 * np.sqrt(np.pi / bb) * (f1 - f2)
        i_0 = 2.0 * np.exp(-lam * N) * (1.0 / math.sqrt(N) - np.sqrt(np.pi * lam) * erfcx(B))
        b32 = bb**1.5
        j_b = 0.5 * math.sqrt(np.pi) * ((f1 - f2) / (2.0 * b32) + s * (f1 + f2) / bb) - A * G / b32
    dead = a <= 0.0
    i_b = np.where(dead, 0.0, np.where(b > 0, i_b, i_0))
    j_b = np.where(dead | (b <= 0), 0.0, np.nan_to_num(j_b, nan=0.0, posinf=0.0))
    return i_b, j_b


_x4, _w4 = np.polynomial.legendre.leggauss(4)
_GL4 = (_x4, _w4)


def _count_quadrature(edges: np.ndarray):
    """(n (NB, 4), normalised weights x n^-3/2 (NB, 4), one-n bins (NB,) bool, their n (NB,), 0 elsewhere): the
    4-point rule per bin."""
    e = np.asarray(edges, float)
    lo, hi = e[:-1] - 0.5, e[1:] - 0.5
    x, w = _GL4
    n = 0.5 * (lo + hi)[:, None] + 0.5 * (hi - lo)[:, None] * x[None, :]
    wd = w * n**-1.5
    wd = wd / wd.sum(axis=-1, keepdims=True)
    single = e[1:] - e[:-1] == 1  # bins of one n: exact
    return np.ascontiguousarray(n), np.ascontiguousarray(wd), single, np.where(single, e[:-1], 0.0)


_NO_TAIL = (np.zeros(0), np.zeros(0))


def _weights_of(quad, a) -> np.ndarray:
    """The count weights of :func:`count_weights` from a bin rule of :func:`_count_quadrature`."""
    out = _albedo_weights(np.atleast_1d(np.asarray(a, float)), *quad, *_NO_TAIL)
    return out[0] if np.ndim(a) == 0 else out


@numba.njit(cache=True)
def _albedo_weights(a, n, wd, single, n_single, n_tail, w_tail):
    """Per albedo (C,), the count bins' weights (the mean of a^n over each bin by its 4-point rule, or a^n for a
    bin of one n) then the tail nodes' (:func:`tail_weights`), (C, NB + K): the rows that multiply
    :meth:`HalfspaceTable._node_stack`."""
    C, NB, K = a.size, n.shape[0], n_tail.size
    out = np.zeros((C, NB + K))
    for c in range(C):
        la = math.log(a[c]) if a[c] > 0.0 else -math.inf
        for b in range(NB):
            if single[b]:
                v = math.exp(la * n_single[b])
            else:
                v = 0.0
                for j in range(n.shape[1]):
                    v += wd[b, j] * math.exp(la * n[b, j])
            out[c, b] = 0.0 if math.isnan(v) else v
        for k in range(K):
            v = w_tail[k] * math.exp(la * n_tail[k])
            out[c, NB + k] = 0.0 if math.isnan(v) else v
    return out


def count_weights(edges: np.ndarray, a) -> np.ndarray:
    """Mean of a^n over each count bin with edges ``edges`` (a return density n^-3/2), (NB,) or (C, NB)."""
    return _weights_of(_count_quadrature(edges), a)


def _table_path():
    return resources.files("layerlux.profiles.data").joinpath("halfspace_tables.npz")


@lru_cache(maxsize=1)
def table() -> HalfspaceTable:
    """The shipped tables (loaded once)."""
    with resources.as_file(_table_path()) as p:
        return HalfspaceTable.from_npz(p)


def _ranges() -> tuple[tuple[float, float], tuple[float, float]]:
    t = table()
    return (float(t.etas[0]), float(t.etas[-1])), (float(t.g[0]), float(t.g[-1]))


def in_range(eta: float, g: float) -> bool:
    """Whether (eta, g) lies inside the tables' nodes (no extrapolation)."""
    (e0, e1), (g0, g1) = _ranges()
    return e0 <= eta <= e1 and g0 <= g <= g1


@lru_cache(maxsize=256)
def _angular_vector(mu_v: float | None, M: int, cone_mu: float | None = None, eta: float = 1.0) -> np.ndarray:
    """q (M,) with L(mu_v) = q . moments: the radiance of the basis :func:`radiance_basis` that reproduces the
    first RADIANCE_MOMENTS moments (None: the flux, q = e_0).

    Moments per unit area are M_m = 2 pi int_0^1 L(mu) mu^(m+1) dmu; with
    L = sum_k c_k phi_k that is G c = M, G_mk = 2 pi int phi_k mu^(m+1) dmu,
    and L(mu_v) = phi(mu_v) . G^-1 M.  For eta 1 the basis is the powers of mu
    (G_mk = 2 pi / (m + k + 2)).
    """
    if mu_v is None:
        q = np.zeros(M)
        q[0] = 1.0
        return q
    if cone_mu is None:
        return radiance_rows(np.array([mu_v]), M, eta)[0]
    # the radiance averaged over the exit cone [cone_mu, 1] with the projected-solid-angle weight mu dmu
    x, w = np.polynomial.legendre.leggauss(_BASIS_NODES)
    mu = cone_mu + (1.0 - cone_mu) * 0.5 * (x + 1.0)
    wmu = w * mu
    return wmu @ radiance_rows(mu, M, eta) / wmu.sum()


def radiance_rows(mu_out: np.ndarray, M: int, eta: float = 1.0) -> np.ndarray:
    """Rows q(mu_out) (..., M) with L(mu_out) = q . moments (M tallied, the first RADIANCE_MOMENTS used): the
    radiance of :func:`radiance_basis` for index ``eta`` that reproduces those moments, at an array of exit
    cosines in air."""
    K = min(M, RADIANCE_MOMENTS)
    V = radiance_basis(np.clip(mu_out, 0.0, 1.0), float(eta), K)
    out = np.zeros(np.shape(mu_out) + (M,))
    out[..., :K] = np.linalg.solve(_moment_matrix(float(eta), K).T, V.reshape(-1, K).T).T.reshape(V.shape)
    return out


#: Gauss-Legendre nodes of the basis's moment integrals on [0, 1] (and of a cone's average)
_BASIS_NODES = 96


def radiance_basis(mu_o: np.ndarray, eta: float, K: int) -> np.ndarray:
    """The K functions of the exit cosine in air mu_o that the radiance is rebuilt from, (..., K):
    T(mu_i) mu_i^k, with mu_i the internal cosine that refracts to mu_o and T the Fresnel transmittance out.

    The light inside a half-space just below its surface has a smooth angular
    shape (a low polynomial in mu_i); what leaves is that times T(mu_i), which
    falls to 0 at grazing exit.  Plain powers of mu_o (what the moments were
    fitted with before) must bend to follow T near mu_o = 0 and missed at
    mu_o = 1: at eta 1.4, albedo 0.9-0.98, 0.3-30 transport mean free paths,
    the cubic of mu_o read the radiance on the normal 1.5-2% above this basis's
    (the Monte Carlo's direct counts in a window about the normal agree with
    this basis: benchmarks/reports/exact/layered_camera.md).  For eta 1, T = 1
    and mu_i = mu_o: the powers of mu_o.
    """
    mu_o = np.clip(np.asarray(mu_o, float), 0.0, 1.0)
    k = np.arange(K)
    if eta == 1.0:
        return mu_o[..., None] ** k
    mu_i = np.sqrt(1.0 - (1.0 - mu_o * mu_o) / (eta * eta))
    return _fresnel_t(mu_i, eta)[..., None] * mu_i[..., None] ** k


@lru_cache(maxsize=64)
def _moment_matrix(eta: float, K: int) -> np.ndarray:
    """G (K, K): G_mk = 2 pi int_0^1 phi_k(mu) mu^(m+1) dmu of :func:`radiance_basis`."""
    m = np.arange(K)
    if eta == 1.0:
        return 2.0 * np.pi / (m[:, None] + m[None, :] + 2.0)
    x, w = np.polynomial.legendre.leggauss(_BASIS_NODES)
    mu = 0.5 * (x + 1.0)
    return 2.0 * np.pi * np.einsum("n,nm,nk->mk", 0.5 * w, mu[:, None] ** (m[None, :] + 1.0), radiance_basis(mu, eta, K))


def _bins_to_points(mass: np.ndarray, x_edges: np.ndarray, dln: float) -> tuple[np.ndarray, np.ndarray]:
    """Point densities (per unit reduced area) at the log bins' centres from their masses (last axis).

    Each log bin's mean density over its annulus is divided by the ratio
    mean / centre value of a profile whose log has the local slope and
    curvature (in log x) of the neighbouring bins, which makes the centre
    value exact to second order.  Returns (ln x_centres, ln f), -inf where
    empty.
    """
    area, t = _bin_geometry(x_edges)
    m = np.ascontiguousarray(mass[..., 1:-1], dtype=float)
    return t, _point_values(m.reshape(-1, m.shape[-1]), area, float(dln)).reshape(m.shape)


def _bin_geometry(x_edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(areas (X,), ln x at the centres (X,)) of log bins with edges [0, x_lo, ..., x_hi, inf] (the first and
    last, open, bins left out)."""
    e = x_edges[1:-1]
    return np.pi * (e[1:] ** 2 - e[:-1] ** 2), np.log(np.sqrt(e[:-1] * e[1:]))


def _point_values(m: np.ndarray, area: np.ndarray, dln: float) -> np.ndarray:
    """The rule of :func:`_bins_to_points` for rows of bin masses m (R, X): ln of the mean density less ln of
    the mean-to-centre ratio, the mean of exp((s + 2) tau + k tau^2 / 2) over the bin by the 8-point rule in
    tau = ln(x / x_centre) (s, k: slope and curvature of the log mean density, :func:`_log_slope_curvature`);
    -inf where empty.  The exponentials are numpy's (several times faster than compiled scalar ones)."""
    tau = 0.5 * dln * _GL8[0]
    w = 0.5 * dln * _GL8[1]
    den = float((w * np.exp(2.0 * tau)).sum())
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.log(np.where(m > _EMPTY, m, np.nan) / area)
    ex = _log_slope_curvature(y, dln, tau)
    with np.errstate(over="ignore"):
        np.exp(ex, out=ex)
    with np.errstate(invalid="ignore"):
        out = y - np.log((ex @ w) / den)
    out[~np.isfinite(out)] = -np.inf
    return out


@numba.njit(cache=True)
def _log_slope_curvature(y, dln, tau):
    """The exponents (s + 2) tau_j + k tau_j^2 / 2 (R, X, J) of :func:`_point_values`' rule for log mean
    densities y (R, X) (nan where empty): s the slope of the log in ln x (central differences, one-sided at the
    ends), k its curvature (0 at the ends), each 0 where undefined, k clipped to +-200."""
    R, X = y.shape
    J = tau.size
    ex = np.empty((R, X, J))
    for r in range(R):
        for i in range(X):
            if X < 2:
                v = 0.0
            elif i == 0:
                v = (y[r, 1] - y[r, 0]) / dln
            elif i == X - 1:
                v = (y[r, X - 1] - y[r, X - 2]) / dln
            else:
                v = (y[r, i + 1] - y[r, i - 1]) / (2.0 * dln)
            sl = 0.0 if math.isnan(v) else v
            k = 0.0
            if 0 < i < X - 1:
                k = (y[r, i + 1] - 2 * y[r, i] + y[r, i - 1]) / dln**2
                k = 0.0 if math.isnan(k) else min(max(k, -200.0), 200.0)
            for j in range(J):
                ex[r, i, j] = (sl + 2.0) * tau[j] + 0.5 * k * tau[j] * tau[j]
    return ex


_x8, _w8 = np.polynomial.legendre.leggauss(8)
_GL8 = (_x8, _w8)



def _interp_log(t: np.ndarray, y: np.ndarray, to: np.ndarray, low_slope) -> np.ndarray:
    """ln f at ln x = to from values y on the uniform grid t: cubic Hermite, a power law of slope low_slope below t[0].

    ``y`` (X,) or (C, X) with ``to`` (n,) or (C, n) and ``low_slope`` a
    number or (C,).  Slopes are central differences, one-sided next to an
    empty (-inf) bin; -inf (no light) in an interval that touches an empty
    bin, and above t[-1].  The per-point work is a compiled loop
    (:func:`_hermite_rows`).
    """
    y2 = np.ascontiguousarray(np.atleast_2d(y), dtype=float)
    to2 = np.ascontiguousarray(np.atleast_2d(to), dtype=float)
    slopes = np.ascontiguousarray(np.broadcast_to(np.asarray(low_slope, float), (y2.shape[0],)))
    out = _hermite_rows(float(t[0]), float(t[1] - t[0]), y2, to2, slopes)
    return out.reshape(np.shape(to)) if np.ndim(y) == 1 else out


@numba.njit(cache=True)
def _hermite_rows(t0, h, y, to, low_slope):
    """:func:`_interp_log`'s rows: y (C, X) at to (C, m), with :func:`_row_cubics`' coefficients."""
    C, X = y.shape
    m = to.shape[1]
    out = np.empty((C, m))
    coef = np.empty((max(X - 1, 1), 4))
    d = np.zeros(X)
    inv_h = 1.0 / h
    for c in range(C):
        yc = y[c]
        first = _row_cubics(yc, coef, d)
        low = low_slope[c]
        for p in range(m):
            lx = to[c, p]
            sx = (lx - t0) * inv_h
            if sx < 0.0:
                out[c, p] = -math.inf if first < 0 else yc[first] + low * (lx - (t0 + first * h))
            elif sx > X - 1:
                out[c, p] = -math.inf
            else:
                i = min(int(sx), X - 2)
                u = sx - i
                c0 = coef[i, 0]
                out[c, p] = c0 if c0 == -math.inf else ((coef[i, 3] * u + coef[i, 2]) * u + coef[i, 1]) * u + c0
    return out


@numba.njit(cache=True)
def _low_slopes(t, y):
    """:func:`_low_slope` of every row of y (R, X), (R,)."""
    out = np.zeros(y.shape[0])
    for r in range(y.shape[0]):
        first, last, found = -1, -1, 0
        for k in range(min(_LOW_FIT + 2, y.shape[1])):
            if np.isfinite(y[r, k]) and found < _LOW_FIT:
                if first < 0:
                    first = k
                last = k
                found += 1
        if found >= 2:
            out[r] = (y[r, last] - y[r, first]) / (t[last] - t[first])
    return out


def _low_slope(t: np.ndarray, y: np.ndarray) -> float:
    """Log-log slope of a profile's lowest bins: the first _LOW_FIT finite of its first _LOW_FIT + 2 (0 if < 2)."""
    fin = np.nonzero(np.isfinite(y[: _LOW_FIT + 2]))[0][:_LOW_FIT]
    return float((y[fin[-1]] - y[fin[0]]) / (t[fin[-1]] - t[fin[0]])) if fin.size >= 2 else 0.0


def _reduced_albedo_to_node(ap: float, g: float) -> tuple[float, float]:
    """(a_g, c_g): single-scattering albedo at g with reduced albedo ap, and x / (r sigma_t')."""
    a = ap / (1.0 - g + g * ap)
    return a, (1.0 - g) / (1.0 - a * g)


def multiple(sigma_a, sigma_s_prime, eta: float, g: float, r_mm: np.ndarray, view_deg: float | None,
             cone_deg: float = 0.0) -> np.ndarray:  # fmt: skip
    """Multiple scattering (n >= 2) at radii r_mm, per unit entering power: (n,) for one channel, (C, n) for C.

    ``sigma_a``, ``sigma_s_prime``: numbers (one channel) or arrays of C
    channels sharing ``eta`` and ``g``.  Below 3e-4 transport mean free paths
    the value there is returned.

    ``view_deg`` None: the flux R(r) (mm^-2); an angle from the normal in
    air: pi times the radiance towards it (mm^-2), or with ``cone_deg`` > 0
    (view 0 only) pi times the radiance averaged over the cone [0, cone_deg]
    with the projected-solid-angle weight (what a Monte Carlo angle bin holds).
    """
    tab = table()
    scalar = np.ndim(sigma_a) == 0 and np.ndim(sigma_s_prime) == 0
    sa = np.atleast_1d(np.asarray(sigma_a, float))
    ssp = np.atleast_1d(np.asarray(sigma_s_prime, float))
    st_p = sa + ssp
    ap = ssp / st_p
    if view_deg is None:
        key = None
    elif cone_deg > 0:
        key = ("cone", float(cone_deg))
    else:
        key = ("view", float(view_deg))
    r = np.ascontiguousarray(np.asarray(r_mm, float))
    gidx, gw = _stencil("g", float(g), G_ORDER)
    eidx, ew = _stencil("eta", float(eta), 3)
    eis = tuple(int(e) for e in eidx)
    area, t = tab.bin_geometry()
    # per g node, the profile in reduced units on the bins' centres with the index nodes combined (every
    # channel at once), its low-end slope, and the node's scale ln c_g of the radius and 2 ln(sigma_t' c_g)
    # of the density
    G, C = len(gidx), sa.size
    ys, slopes = np.empty((G, C, t.size)), np.empty((G, C))
    ln_c, ln_scale = np.empty((G, C)), np.empty((G, C))
    ln_st = np.log(st_p)
    for k, gi in enumerate(gidx):
        a_g, c_g = _reduced_albedo_to_node(ap, float(tab.g[gi]))
        masses = tab.bin_masses(gi, eis, a_g, key)  # (E', C, X + 2)
        ys[k], slope = _node_profile(np.ascontiguousarray(masses[..., 1:-1]), area, tab.dln_x, t, ew)
        slopes[k] = np.clip(slope, -1.5, 0.0)
        ln_c[k] = np.log(c_g)
        ln_scale[k] = 2.0 * (ln_st + ln_c[k])
    with np.errstate(divide="ignore"):
        ln_r = np.log(r)
    # below a tenth of the table's lowest radius (3e-4 transport mean free paths) the profile is held: the
    # low-order scattering's r^-1 rise towards the entry point has no finite value at r = 0
    ln_floor = math.log(0.1 * float(tab.x_edges[1]))
    t0, h = float(t[0]), float(t[1] - t[0])
    over = np.empty((0, 0, 0))
    if r.size and float(ln_r.max()) + float((ln_st[None, :] + ln_c).max()) > t[-1] - h:
        over = np.full((G, C, r.size), -np.inf)
        for k in range(G):
            lx = np.maximum(ln_r[None, :] + (ln_st + ln_c[k])[:, None], ln_floor)
            beyond = (lx - t0) * (1.0 / h) > t.size - 1  # the kernel's own test, in the same arithmetic
            if beyond.any():
                _tail_beyond(tab, int(gidx[k]), eidx, ew, ap, key, lx, beyond, over[k])
    logs, dark = _profile_sum(t0, h, ys, slopes, ln_c, ln_st, ln_r, ln_floor, np.asarray(gw, float), ln_scale,
                              over)  # fmt: skip
    out = np.exp(logs, out=logs)
    out[dark] = 0.0
    return out[0] if scalar else out


def _tail_beyond(tab: HalfspaceTable, gi: int, eidx, ew, ap, key, lx: np.ndarray, beyond: np.ndarray, yo: np.ndarray):
    """Beyond the table (``beyond``, (C, n)) only the diffusion asymptote is left: written into yo (C, n) in place.

    Evaluated at every such radius (the closed form of :meth:`HalfspaceTable.tail_density` is vectorised; an
    interpolation grid of 64 radii, used before, was 1-13% off where the asymptote turns from Gaussian to
    exponential in x), the index nodes combined in log as inside the table.
    """
    a_g, _ = _reduced_albedo_to_node(ap, float(tab.g[gi]))
    for c in np.nonzero(beyond.any(axis=1))[0]:
        x = np.exp(lx[c, beyond[c]])
        lt = 0.0
        for ei, we in zip(eidx, ew):
            dens = tab.tail_density(gi, ei, float(a_g[c]), x) * float(tab.tail_ang[gi, ei] @ tab.q(key, ei))
            with np.errstate(divide="ignore", invalid="ignore"):
                lt = lt + we * np.log(np.maximum(dens, 0.0))
        yo[c, beyond[c]] = np.where(np.isfinite(lt), lt, -np.inf)


def _node_profile(m, area, dln, t, ew):
    """One g node's log profile at the bins' centres, (C, X), and its low-end slope (C,), from the bins'
    masses of its index nodes m (E', C, X): each node's point values (:func:`_point_values`) and slope
    (:func:`_low_slopes`) combined with the Lagrange weights ew; -inf where any index node is empty."""
    E, C, X = m.shape
    return _combine_index_nodes(_point_values(m.reshape(E * C, X), area, dln).reshape(E, C, X), t, ew)


@numba.njit(cache=True)
def _combine_index_nodes(yk, t, ew):
    """(y (C, X), slope (C,)): the index nodes' log profiles yk (E', C, X) (non-finite: empty) and low-end
    slopes combined with the weights ew; -inf where any node is empty."""
    E, C, X = yk.shape
    y = np.zeros((C, X))
    slope = np.zeros(C)
    for k in range(E):
        row = np.empty((C, X))
        for c in range(C):
            for i in range(X):
                row[c, i] = yk[k, c, i] if math.isfinite(yk[k, c, i]) else -math.inf
        sk = _low_slopes(t, row)
        for c in range(C):
            slope[c] += ew[k] * sk[c]
            for i in range(X):
                y[c, i] = y[c, i] + ew[k] * row[c, i] if math.isfinite(row[c, i]) else -math.inf
    return y, slope


@numba.njit(cache=True)
def _row_cubics(y, coef, d):
    """Each interval's cubic Hermite coefficients (X - 1, 4) of a log profile y (X,) on a uniform grid, with
    slopes of central differences (one-sided next to an empty bin); an interval touching an empty bin gets -inf.
    Returns the first finite bin (-1 if none).  Evaluated by :func:`_hermite_rows` and :func:`_profile_sum`
    (each inlines the cubic: a compiled call per point cost 3x): below the grid a power law of the given low-end
    slope from the first finite bin."""
    X = y.size
    for j in range(X):
        fk = math.isfinite(y[j])
        left = j > 0 and math.isfinite(y[j - 1])
        right = j < X - 1 and math.isfinite(y[j + 1])
        if fk and left and right:
            d[j] = 0.5 * (y[j + 1] - y[j - 1])
        elif fk and right:
            d[j] = y[j + 1] - y[j]
        elif fk and left:
            d[j] = y[j] - y[j - 1]
        else:
            d[j] = 0.0
    for j in range(X - 1):
        y0, y1 = y[j], y[j + 1]
        if math.isfinite(y0) and math.isfinite(y1):
            coef[j, 0] = y0
            coef[j, 1] = d[j]
            coef[j, 2] = 3.0 * (y1 - y0) - 2.0 * d[j] - d[j + 1]
            coef[j, 3] = 2.0 * (y0 - y1) + d[j] + d[j + 1]
        else:
            coef[j, 0] = -math.inf
            coef[j, 1] = coef[j, 2] = coef[j, 3] = 0.0
    for j in range(X):
        if math.isfinite(y[j]):
            return j
    return -1


@numba.njit(cache=True)
def _profile_sum(t0, h, ys, slopes, ln_c, ln_st, ln_r, ln_floor, gw, ln_scale, over):
    """The g nodes' weighted log densities per unit area at every radius (C, n), and where any node has no light.

    Node k's ln f per unit reduced area (ys (G', C, X) on the uniform grid t0 + j h) is read at ln x =
    max(ln r + ln sigma_t' + ln c_g, ln_floor) by cubic Hermite interpolation (:func:`_row_cubics`); below
    the grid a power law of slope ``slopes``; beyond it the value in ``over`` (G', C, n) (the diffusion
    asymptote, :func:`_tail_beyond`), which may be empty when no radius lies beyond (no light there then).  The sum is
    sum_k gw_k (ln f_k + ln_scale_k).
    """
    G, C, X = ys.shape
    n = ln_r.size
    s = np.zeros((C, n))
    dark = np.zeros((C, n), np.bool_)
    inv_h = 1.0 / h
    coef = np.empty((X - 1, 4))
    d = np.zeros(X)
    sx = np.empty(n)
    for k in range(G):
        for c in range(C):
            y = ys[k, c]
            first = _row_cubics(y, coef, d)
            shift = ln_st[c] + ln_c[k, c]
            low = slopes[k, c]
            base = ln_scale[k, c]
            wk = gw[k]
            for p in range(n):
                sx[p] = (max(ln_r[p] + shift, ln_floor) - t0) * inv_h
            for p in range(n):
                q = sx[p]
                if q < 0.0:
                    v = -math.inf if first < 0 else y[first] + low * (q - first) * h
                elif q > X - 1:
                    v = over[k, c, p] if over.shape[0] > 0 else -math.inf
                else:
                    i = min(int(q), X - 2)
                    u = q - i
                    v = ((coef[i, 3] * u + coef[i, 2]) * u + coef[i, 1]) * u + coef[i, 0]
                if math.isfinite(v):
                    s[c, p] += wk * (v + base)
                else:
                    dark[c, p] = True
    return s, dark


@lru_cache(maxsize=512)
def _stencil(axis: str, x: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_lagrange` on the shipped table's g ("g") or index ("eta") nodes, cached (a fit asks the same
    few values again and again)."""
    tab = table()
    return _lagrange(tab.g if axis == "g" else tab.etas, x, order)


#: a view or cone (degrees) up to the first takes the whole of the collision estimator's correction to the
#: moments' rebuild on the normal, fading linearly to none at the second (HalfspaceTable._projected): within 10
#: degrees the radiance near the beam is flat to 0.5% (direct counts), beyond it bends; the fade between is an
#: interpolation, not measured
NORMAL_DEG = (10.0, 20.0)


def _normal_weight(key) -> float:
    """How much of the normal's correction a view key takes: 1 for a view or cone within NORMAL_DEG[0] degrees,
    0 beyond NORMAL_DEG[1] and for the flux (None), linear between."""
    if key is None:
        return 0.0
    lo, hi = NORMAL_DEG
    return float(min(max((hi - float(key[1])) / (hi - lo), 0.0), 1.0))


@lru_cache(maxsize=256)
def _q_vector(key, M: int, eta: float = 1.0) -> np.ndarray:
    """The angular projection for a view key: None (flux), ("view", deg) or ("cone", deg); pi L for the last two,
    for a table node of index ``eta`` (the basis follows its Fresnel transmittance, :func:`radiance_basis`)."""
    if key is None:
        return _angular_vector(None, M)
    if key[0] == "cone":
        return np.pi * _angular_vector(1.0, M, math.cos(math.radians(key[1])), float(eta))
    return np.pi * _angular_vector(math.cos(math.radians(key[1])), M, None, float(eta))


def _fresnel_t(mu_i: np.ndarray, eta: float) -> np.ndarray:
    """Fresnel transmittance from inside (index eta) into air at internal cosine mu_i."""
    return 1.0 - fresnel_reflectance(mu_i, eta)


def _hg(cos_s, g: float):
    """Henyey-Greenstein phase function per steradian."""
    return (1.0 - g * g) / (4.0 * np.pi * (1.0 + g * g - 2.0 * g * cos_s) ** 1.5)


def single(sigma_a, sigma_s_prime, eta: float, g: float, r_mm: np.ndarray, view_deg: float,
           cone_deg: float = 0.0, depth_mm: float = math.inf) -> np.ndarray:  # fmt: skip
    """Single scattering's Q(r) = pi L / P_incident at r > 0 towards a camera at ``view_deg`` (ring average), (n,).

    Zero at view 0, where all of it leaves at r = 0 (:func:`peak`).  With
    ``cone_deg`` > 0 (view 0): averaged over the exit cone [0, cone_deg] with
    the weight cos(theta) dOmega, by Gauss-Legendre quadrature in sin^2(theta).
    ``depth_mm``: only events above this depth (the top layer of a stack: light
    scattered at depth z leaves at r = z tan(theta_i)).  For a half-space
    ``sigma_a`` and ``sigma_s_prime`` may be arrays of C channels: (C, n).
    """
    r = np.asarray(r_mm, float)
    if math.isfinite(depth_mm):
        return _single_nodes(float(sigma_a), float(sigma_s_prime), eta, g, r, view_deg, cone_deg, depth_mm)
    scalar = np.ndim(sigma_a) == 0 and np.ndim(sigma_s_prime) == 0
    sigma_s = np.atleast_1d(np.asarray(sigma_s_prime, float))[:, None] / (1.0 - g)
    sigma_t = np.atleast_1d(np.asarray(sigma_a, float))[:, None] + sigma_s
    rho = sigma_t * r[None, :]
    f = np.zeros(rho.shape)
    # a half-space: Q_1 = a sigma_t^2 F(sigma_t r)
    if cone_deg > 0:
        # F tabulated once per (eta, g, cone)
        lt, lf, lo, hi = _single_cone_table(float(eta), float(g), float(cone_deg))
        live = (rho > 0) & (rho < hi)
        with np.errstate(divide="ignore"):
            lr = np.log(np.where(live, rho, 1.0))
        # below the table's first radius every node's exponential is 1: F falls as 1 / rho
        f[live] = np.exp(np.where(lr < lt[0], lf[0] - (lr - lt[0]), np.interp(lr, lt, lf))[live])
    elif view_deg > 0:
        amp, rate = _single_view(float(eta), float(g), float(view_deg))
        # beyond rho * rate = 750 the exponential underflows to 0: those radii are not computed
        live = (rho > 0) & (rho * rate < 750.0)
        f[live] = amp * np.exp(-rho[live] * rate) / rho[live]
    out = (sigma_s / sigma_t) * sigma_t**2 * f
    return out[0] if scalar else out


@lru_cache(maxsize=64)
def _single_view(eta: float, g: float, view_deg: float) -> tuple[float, float]:
    """(amp, rate) of a half-space's single scattering towards a camera at view_deg > 0: F(rho) =
    amp e^(-rate rho) / rho (the one-node case of :func:`_single_nodes`, the albedo and sigma_t^2 left out)."""
    sin_i = math.sin(math.radians(view_deg)) / eta
    mu_i = math.sqrt(1.0 - sin_i * sin_i)
    tan_i = sin_i / mu_i
    amp = float(normal_transmittance(eta)) * float(_fresnel_t(np.array([mu_i]), eta)[0]) * float(_hg(-mu_i, g))
    return amp / (2.0 * eta * eta * mu_i * tan_i), (1.0 + 1.0 / mu_i) / tan_i


#: points of the cone-averaged single-scattering table (linear interpolation of ln F in ln rho)
_SINGLE_TABLE_POINTS = 4000


@lru_cache(maxsize=32)
def _single_cone_table(eta: float, g: float, cone_deg: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(ln rho nodes, ln F, rho_lo, rho_hi): F(rho) = Q_1 / (a sigma_t^2) of a half-space under a cone, tabulated.

    Single scattering of a half-space depends on sigma_t only through rho = sigma_t r and on the albedo only as
    a factor, so one table per (eta, g, cone) serves every material of a fit.
    """
    x, w = _GL_MU
    sin_o = np.sqrt(x * math.sin(math.radians(cone_deg)) ** 2)
    mu_i = np.sqrt(1.0 - (sin_o / eta) ** 2)
    rate = (1.0 + 1.0 / mu_i) / ((sin_o / eta) / mu_i)
    hi = 740.0 / float(rate.min())
    # log-spaced nodes (near the beam F ~ 1 / rho) merged with evenly spaced ones (far out ln F bends as -rate rho)
    rho = np.union1d(np.geomspace(1e-7, hi, _SINGLE_TABLE_POINTS), np.linspace(0.0, hi, _SINGLE_TABLE_POINTS)[1:])
    lt = np.log(rho)
    # a = 1, sigma_t = 1: F itself
    f = _single_nodes(0.0, 1.0 - g, eta, g, rho, 0.0, cone_deg, math.inf)
    with np.errstate(divide="ignore"):
        lf = np.log(np.maximum(f, 1e-300))
    return lt, lf, float(rho[0]), hi


def _single_nodes(sigma_a: float, sigma_s_prime: float, eta: float, g: float, r: np.ndarray, view_deg: float,
                  cone_deg: float, depth_mm: float) -> np.ndarray:  # fmt: skip
    """:func:`single` by its quadrature nodes (every view, cone and depth)."""
    if cone_deg > 0:
        x, w = _GL_MU
        sin_o = np.sqrt(x * math.sin(math.radians(cone_deg)) ** 2)  # nodes in sin^2(theta) over the cone
    else:
        sin_o = np.array([math.sin(math.radians(view_deg))])
        w = np.ones(1)
        if sin_o[0] <= 0.0:
            return np.zeros(r.size)
    sin_i = sin_o / eta
    mu_i = np.sqrt(1.0 - sin_i * sin_i)
    tan_i = sin_i / mu_i
    sigma_s = sigma_s_prime / (1.0 - g)
    sigma_t = sigma_a + sigma_s
    a = sigma_s / sigma_t
    amp = w * a * float(normal_transmittance(eta)) * _fresnel_t(mu_i, eta) * _hg(-mu_i, g) / (2.0 * eta * eta * mu_i * tan_i)
    rho = sigma_t * r
    rate = (1.0 + 1.0 / mu_i) / tan_i  # optical decay per unit rho of each node
    # beyond rho * min(rate) = 750 every node's exponential underflows to 0: those radii are not computed
    live = np.nonzero((r > 0) & (rho * float(rate.min()) < 750.0))[0]
    out = np.zeros(r.size)
    if live.size:
        rl = r[live]
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            inside = rl[None, :] <= depth_mm * tan_i[:, None]
            part = (amp[:, None] * np.exp(-rho[live][None, :] * rate[:, None]) * inside).sum(axis=0)
            out[live] = part * sigma_t**2 / rho[live]
    return out


def peak(sigma_a: float, sigma_s_prime: float, eta: float, g: float, view_deg: float,
         depth_mm: float = math.inf) -> float:  # fmt: skip
    """The part of Q concentrated at r = 0: int Q dA of single scattering at view 0 (dimensionless); 0 otherwise.

    At view 0 the once-scattered light that reaches the camera leaves exactly
    at the entry point: pi a T_in T_F(1) p(-1) / (2 eta^2) of the incident
    power, times pi / pi (Q is pi L).  At any other view the same light is
    spread along a line and :func:`single` gives it as a function of r.
    ``depth_mm``: events above this depth only (a top layer): the depth
    integral of e^(-2 tau) then carries the factor 1 - e^(-2 sigma_t depth).
    """
    if math.sin(math.radians(view_deg)) > 0.0:
        return 0.0
    sigma_s = sigma_s_prime / (1.0 - g)
    a = sigma_s / (sigma_a + sigma_s)
    return -math.expm1(-2.0 * (sigma_a + sigma_s) * depth_mm) * math.pi * a * float(normal_transmittance(eta)) * float(_fresnel_t(1.0, eta)) * float(_hg(-1.0, g)) / (2.0 * eta * eta)


_xv, _wv = np.polynomial.legendre.leggauss(96)


def single_flux(sigma_a: float, sigma_s_prime: float, eta: float, g: float, r_mm: np.ndarray,
                depth_mm: float = math.inf) -> np.ndarray:  # fmt: skip
    """Single scattering's exit flux R_1(r) per unit entering power (all directions), mm^-2, (n,).

    R_1(r) = a sigma_t^2 int_0^inf e^(-z) p(-z/d) T_F(z/d) e^(-d) z / d^3 dz (optical depth z,
    d = sqrt(rho^2 + z^2), rho = sigma_t r).  Below the critical cosine mu_c the
    light is reflected back (T_F = 0), so the integral starts at
    z_0 = rho mu_c / sqrt(1 - mu_c^2); above it, Gauss-Legendre in ln(z - z_0)
    from 1e-6 min(rho, 1) to 60 optical depths resolves both the peak at
    z ~ rho of a point near the beam and the exponential tail.  ``depth_mm``:
    events above this depth only (the top layer of a stack): the integral
    ends there.  Within 1e-6 optical radii of the beam, where R_1 ~ 1/r, the
    value is the average over that disc.  For a half-space (no ``depth_mm``)
    R_1 = a sigma_t^2 F(sigma_t r), and F is tabulated once per (eta, g) by
    that quadrature (:func:`_single_flux_table`; within 3e-5 of it where R_1
    is above 1e-12 of its peak, 3e-4 far below, tested).
    """
    if math.isfinite(depth_mm):
        return _single_flux_quadrature(sigma_a, sigma_s_prime, eta, g, np.asarray(r_mm, float), depth_mm)
    r = np.asarray(r_mm, float)
    sigma_s = sigma_s_prime / (1.0 - g)
    st = sigma_a + sigma_s
    lt, lf, hi = _single_flux_table(float(eta), float(g))
    rho = st * r
    out = np.zeros(r.size)
    live = rho < hi
    with np.errstate(divide="ignore"):
        lr = np.log(np.maximum(rho[live], _RHO_CORE))
    out[live] = (sigma_s / st) * st**2 * np.exp(np.interp(lr, lt, lf))
    out[live & (rho < _RHO_CORE)] *= 2.0  # the disc average inside the core (see _single_flux_quadrature)
    return out


@lru_cache(maxsize=32)
def _single_flux_table(eta: float, g: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(ln rho nodes, ln F, rho_hi): F(rho) = R_1 / (a sigma_t^2) of a half-space, by the quadrature of
    :func:`_single_flux_quadrature` (a = 1, sigma_t = 1), on log-spaced nodes from the core's radius (near the
    beam F ~ 1 / rho) merged with evenly spaced ones (far out ln F bends as -rho); zero beyond rho_hi."""
    hi = 740.0
    rho = np.union1d(np.geomspace(_RHO_CORE, hi, _SINGLE_TABLE_POINTS), np.linspace(0.0, hi, _SINGLE_TABLE_POINTS)[1:])
    f = _single_flux_quadrature(0.0, 1.0 - g, eta, g, rho, math.inf)
    with np.errstate(divide="ignore"):
        return np.log(rho), np.log(np.maximum(f, 1e-300)), hi


def _single_flux_quadrature(sigma_a: float, sigma_s_prime: float, eta: float, g: float, r: np.ndarray,
                            depth_mm: float) -> np.ndarray:  # fmt: skip
    """:func:`single_flux` by its quadrature in depth at every radius."""
    sigma_s = sigma_s_prime / (1.0 - g)
    st = sigma_a + sigma_s
    a = sigma_s / st
    # R_1 ~ C / rho near the beam: integrable, but with no value at rho = 0. Inside rho < _RHO_CORE the
    # profile is the average over that disc, 2 C / _RHO_CORE, which keeps its integral (a clamp at 1e-12
    # gave 1e17 mm^-2 at r = 0)
    core = st * r < _RHO_CORE
    rho = np.maximum(st * r, _RHO_CORE)[:, None]
    mu_c = math.sqrt(1.0 - 1.0 / eta**2) if eta > 1.0 else 0.0
    z0 = rho * mu_c / math.sqrt(1.0 - mu_c * mu_c)
    span = np.clip(st * depth_mm - z0, 0.0, 60.0) if math.isfinite(depth_mm) else np.full(z0.shape, 60.0)
    lo = np.log(1e-6 * np.minimum(np.maximum(rho, 1e-12), np.minimum(np.maximum(span, 1e-300), 1.0)))
    hi = np.log(np.maximum(span, 1e-300))
    v = 0.5 * (hi + lo) + 0.5 * (hi - lo) * _xv[None, :]
    ds = np.exp(v)
    z = z0 + ds
    d = np.sqrt(rho**2 + z**2)
    mu = z / d
    f = _hg(-mu, g) * _fresnel_t(mu, eta) * np.exp(-z - d) * z / d**3
    out = a * st**2 * np.sum(f * ds * 0.5 * (hi - lo) * _wv[None, :], axis=1)
    out = np.where(core, 2.0 * out, out)
    return np.where(span[:, 0] > 0, out, 0.0)


#: optical radius below which single scattering's 1/rho profile is given as its disc average
_RHO_CORE = 1e-6


def single_total(sigma_a, sigma_s_prime, eta: float, g: float, depth_mm: float = math.inf):
    """Total single-scattering reflectance per unit entering power, of the events above ``depth_mm``.

    a int 2 pi mu / (1 + mu) p(-mu) T_F(mu) (1 - e^(-tau_d (1 + 1/mu))) dmu over mu_c..1, tau_d = sigma_t
    depth (the factor is 1 for a half-space); T_F rises like sqrt(mu - mu_c), so mu = mu_c + (1 - mu_c) t^2
    makes the integrand smooth.  Numbers give a float; arrays of C channels (sharing eta and g) give (C,).
    """
    scalar = np.ndim(sigma_a) == 0 and np.ndim(sigma_s_prime) == 0
    sa = np.atleast_1d(np.asarray(sigma_a, float))
    sigma_s = np.atleast_1d(np.asarray(sigma_s_prime, float)) / (1.0 - g)
    st = sa + sigma_s
    a = sigma_s / st
    mu_c = math.sqrt(1.0 - 1.0 / eta**2) if eta > 1.0 else 0.0
    t, w = _GL_MU
    mu = mu_c + (1.0 - mu_c) * t * t
    jac = 2.0 * (1.0 - mu_c) * t
    base = w * jac * _hg(-mu, g) * _fresnel_t(mu, eta) * 2.0 * np.pi * mu / (1.0 + mu)  # (nodes,)
    if math.isfinite(depth_mm):
        depth = -np.expm1(-st[:, None] * depth_mm * (1.0 + 1.0 / np.maximum(mu, 1e-300))[None, :])
        out = a * (depth @ base)
    else:
        out = a * float(np.sum(base))
    return float(out[0]) if scalar else out


def totals(sigma_a, sigma_s_prime, eta: float, g: float):
    """(multiple, single): total diffuse reflectance per unit entering power of the two parts.

    Numbers give two floats; arrays of C channels sharing ``eta`` and ``g`` give two (C,) arrays (one pass
    over the tables for all of them).
    """
    scalar = np.ndim(sigma_a) == 0 and np.ndim(sigma_s_prime) == 0
    sa = np.atleast_1d(np.asarray(sigma_a, float))
    ssp = np.atleast_1d(np.asarray(sigma_s_prime, float))
    tab = table()
    ap = ssp / (sa + ssp)
    q = _angular_vector(None, tab.n_moments)
    gidx, gw = _stencil("g", float(g), G_ORDER)
    eidx, ew = _stencil("eta", float(eta), 3)
    tot = np.zeros(ap.shape)
    for gi, wg in zip(gidx, gw):
        a_g, _ = _reduced_albedo_to_node(ap, float(tab.g[gi]))
        acc = np.zeros(ap.shape)
        for ei, we in zip(eidx, ew):
            mass = np.atleast_2d(tab.bin_mass(gi, ei, a_g, q, None)).sum(axis=1)
            acc += we * np.log(np.maximum(mass, 1e-300))
        tot += wg * acc
    multiple_part = np.exp(tot)
    single_part = single_total(sa, ssp, eta, g)
    if scalar:
        return float(multiple_part[0]), float(single_part[0])
    return multiple_part, single_part


_xm, _wm = np.polynomial.legendre.leggauss(64)
_GL_MU = (0.5 * (_xm + 1.0), 0.5 * _wm)
