"""Exact radiative transfer of a layered or finite stack: Monte Carlo histories, reweighted.

Units: r in mm, coefficients in mm^-1; flux profiles R(r), T(r) in mm^-2 per
unit power *entering* the top face; the camera's Q(r) = pi L(r) / P in mm^-2
per unit power *incident* on the sample.  Outputs are (3, n), channel first.

The model
---------
A half-space has one length scale and is tabulated once
(:mod:`layerlux.profiles.exact`); a stack has several, so its transport is
simulated for the stack at hand, by the Monte Carlo rules of
:mod:`layerlux.profiles.montecarlo` (MCML's: all-or-none Fresnel at every
interface, absorption by weight, Russian roulette), and every packet that
leaves is *kept*: its exit radius, exit cosine in air, and per layer i its
number of scattering events n_i and its path length L_i.

Perturbation reweighting (Hayakawa et al. 2001).  The probability density of
a history is proportional to prod_i sigma_s_i^n_i exp(-sigma_t_i L_i), the
rest (Fresnel choices, directions) not depending on the coefficients.  So the
same histories, simulated at (sigma_s0, sigma_t0), give any other
(sigma_s, sigma_t) of the same geometry (thicknesses, indices and g fixed)
with the weight ratio

    w / w0 = prod_i (sigma_s_i / sigma_s0_i)^n_i exp(-(sigma_t_i - sigma_t0_i) L_i),

exact and unbiased (Russian roulette thins the histories independently of
the coefficients, so it keeps the estimator unbiased).  The variance grows
with the change; the effective sample size (sum w)^2 / sum w^2, relative to
the baseline's own, is watched and the stack simulated afresh at the new
coefficients when it falls below :data:`MIN_ESS` (a fit then pays one
simulation per stride, not per evaluation).  A change of geometry always
simulates afresh.

What is tallied and what is closed form:

* single scattering in the top layer that leaves straight through the top face
  (the part singular at the beam: all of it leaves at r = 0 towards a camera
  on the normal) is the closed form of :mod:`layerlux.profiles.exact`
  restricted to depths inside the top layer; those histories are left out of
  the tallies;
* every other scattered exit is binned in log r (:data:`PER_DECADE` bins a
  decade) with the moments mu_o^0 .. mu_o^3 of its exit cosine in air; the
  profile and the radiance follow from the bins as for the tables (each bin's
  annulus mean corrected to its centre, a cubic in log r, the radiance as the
  least-squares cubic in mu_o with its angular factor smoothed along r);
* light that leaves without scattering (a Fresnel echo of an internal
  interface, the ballistic transmission) is specular, a delta in position and
  direction, and is not in the profiles (as the top face's own specular
  reflection is not).

References
----------
H. Hayakawa et al., "Perturbation Monte Carlo methods to solve inverse photon
migration problems in heterogeneous tissues", Opt. Lett. 26, 1335 (2001).
L. Wang, S. L. Jacques, L. Zheng, Comput. Methods Programs Biomed. 47, 131
(1995) (MCML, the transport rules).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import numba
import numpy as np

from .layer import LayerStack, as_stack
from .montecarlo import _face_distance, _meet_face, _refract, default_r_max, hg_scatter

__all__ = ["Histories", "simulate_histories", "profiles", "totals", "events_estimate", "CACHE", "DEFAULT_PACKETS",
           "MIN_ESS", "PER_DECADE"]

#: packets per channel and simulation (the noise of a profile bin falls as 1/sqrt of it)
DEFAULT_PACKETS = 300_000
#: relative effective sample size below which the stack is simulated afresh
MIN_ESS = 0.3
#: log radial bins per decade
PER_DECADE = 12
#: the radial bins span R_LO_MFP transport mean free paths (of the most scattering layer) to R_HI_SCALE x the
#: Monte Carlo's default r_max
R_LO_MFP, R_HI_SCALE = 3e-3, 2.0
#: angular moments tallied per bin (mu_o^0 .. mu_o^3: the cubic the radiance is rebuilt from)
N_MOMENTS = 4
#: histories kept per geometry cache
_CACHE_GEOMETRIES = 8
_BATCH = 16384


@numba.njit(cache=True)
def _record(rng, n_photons, z_top, z_bot, mu_a, mu_t, g, n_index, w_launch, w_threshold, survival,
            side, r_out, mu_out, w_out, n_out, len_out, simple, start):  # fmt: skip
    """Follow packets of one channel and record every scattered exit from index ``start``; returns the new end.

    Same rules as :func:`layerlux.profiles.montecarlo._transport_batch`.  Per
    exit: side (0 top, 1 bottom), radius, exit cosine in air, weight, events
    and path length per layer, and whether it is a simple single (one event,
    in the top layer, no interface met before leaving through the top).
    Unscattered exits are not recorded.
    """
    n_layers = z_top.shape[0]
    k = start
    n_ev = np.zeros(n_layers, np.int64)
    path = np.zeros(n_layers)
    for _ in range(n_photons):
        x = 0.0
        y = 0.0
        z = 0.0
        ux = 0.0
        uy = 0.0
        uz = 1.0
        w = w_launch
        layer = 0
        tau = 0.0
        total = 0
        met = False  # any interface event before the exit
        for i in range(n_layers):
            n_ev[i] = 0
            path[i] = 0.0
        while True:
            if tau <= 0.0:
                tau = -math.log(1.0 - rng.random())
            mt = mu_t[layer]
            s = tau / mt
            db = _face_distance(z, uz, z_top[layer], z_bot[layer])
            if s >= db:
                x += ux * db
                y += uy * db
                path[layer] += db
                tau = max(tau - db * mt, 0.0)
                z, nxt, reflected, cos_t, n_i, n_t = _meet_face(rng, layer, uz, z_top, z_bot, n_index)
                if reflected:
                    uz = -uz
                    met = True
                    continue
                if nxt < 0 or nxt >= n_layers:
                    if total > 0:
                        side[k] = 0 if nxt < 0 else 1
                        r_out[k] = math.sqrt(x * x + y * y)
                        mu_out[k] = cos_t
                        w_out[k] = w
                        for i in range(n_layers):
                            n_out[k, i] = n_ev[i]
                            len_out[k, i] = path[i]
                        simple[k] = total == 1 and nxt < 0 and not met and n_ev[0] == 1
                        k += 1
                    break
                met = True
                ux, uy, uz = _refract(ux, uy, uz, n_i, n_t, cos_t)
                layer = nxt
                continue
            x += ux * s
            y += uy * s
            z += uz * s
            path[layer] += s
            tau = 0.0
            w -= w * mu_a[layer] / mt
            n_ev[layer] += 1
            total += 1
            xi = rng.random()
            psi = 2.0 * math.pi * rng.random()
            ux, uy, uz = hg_scatter(ux, uy, uz, g[layer], xi, psi)
            if w < w_threshold:
                if rng.random() < survival:
                    w /= survival
                else:
                    break
    return k


def _geometry(stack: LayerStack) -> tuple:
    return tuple((float(layer.eta), float(layer.g), float(layer.thickness)) for layer in stack.layers)


@dataclass(frozen=True, eq=False)
class Histories:
    """The recorded exits of one channel's simulation (see the module notes).

    ``sigma_s0``, ``sigma_t0`` (L,): the coefficients simulated; arrays over the
    E exits: ``side`` (0 top, 1 bottom), ``r_mm``, ``mu`` (exit cosine in
    air), ``w0`` (weight per incident photon), ``n`` (E, L) events,
    ``length_mm`` (E, L) path lengths, ``simple`` (the closed-form singles,
    not tallied).
    """

    geometry: tuple
    sigma_s0: np.ndarray
    sigma_t0: np.ndarray
    n_photons: int
    w_launch: float
    side: np.ndarray
    r_mm: np.ndarray
    mu: np.ndarray
    w0: np.ndarray
    n: np.ndarray
    length_mm: np.ndarray
    simple: np.ndarray
    r_edges_mm: np.ndarray  # (B + 1,): [0, r_lo, ..., r_hi, inf]
    bin_index: np.ndarray  # (E,)
    moments: np.ndarray  # (E, N_MOMENTS): mu^m
    elapsed_s: float
    seed: int

    def ratio(self, sigma_s: np.ndarray, sigma_t: np.ndarray) -> np.ndarray:
        """w / w0 of every exit at coefficients (sigma_s, sigma_t) per layer, (E,)."""
        s0, t0 = self.sigma_s0, self.sigma_t0
        logr = -(self.length_mm @ (sigma_t - t0))
        with np.errstate(divide="ignore"):
            ls = np.where(s0 > 0, np.log(np.where(s0 > 0, sigma_s, 1.0) / np.where(s0 > 0, s0, 1.0)), 0.0)
        logr = logr + self.n @ ls
        return np.exp(logr)

    def relative_ess(self, w: np.ndarray) -> float:
        """Effective sample size of weights w over that of the baseline weights (1 at the baseline)."""
        keep = ~self.simple
        def ess(v):
            s2 = float(np.dot(v, v))
            return float(v.sum()) ** 2 / s2 if s2 > 0 else 0.0
        e0 = ess(self.w0[keep])
        return ess(w[keep]) / e0 if e0 > 0 else 0.0

    def tallies(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(top (B, N_MOMENTS), bottom (B,), their effective counts (B,), (B,)) per radial bin.

        Exit mass per incident photon, per moment of mu_o at the top; the
        effective count of a bin is (sum w)^2 / sum w^2 of its exits.
        """
        B = self.r_edges_mm.size - 1
        top = (self.side == 0) & ~self.simple
        bot = self.side == 1
        wt = w[top] / self.n_photons
        idx = self.bin_index[top]
        m = np.stack([np.bincount(idx, wt * self.moments[top, j], minlength=B) for j in range(N_MOMENTS)], axis=1)
        wb = w[bot] / self.n_photons
        b = np.bincount(self.bin_index[bot], wb, minlength=B)

        def count(i, v, s):
            s2 = np.bincount(i, v * v, minlength=B)
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(s2 > 0, s * s / s2, 0.0)

        return m, b, count(idx, wt, m[:, 0]), count(self.bin_index[bot], wb, b)


def _coefficients(stack: LayerStack, c: int) -> tuple[np.ndarray, np.ndarray]:
    sa = np.array([float(layer.sigma_a[c]) for layer in stack.layers])
    ss = np.array([float(layer.sigma_s_prime[c]) / (1.0 - layer.g) for layer in stack.layers])
    return ss, sa + ss


def _radial_edges(stack: LayerStack) -> np.ndarray:
    st_p = max(float(np.max(layer.sigma_t_prime)) for layer in stack.layers)
    r_lo = R_LO_MFP / st_p
    r_hi = R_HI_SCALE * default_r_max(stack)
    n_log = max(int(math.ceil(PER_DECADE * math.log10(r_hi / r_lo))), 2)
    dln = math.log(10.0) / PER_DECADE
    return np.concatenate([[0.0], r_lo * np.exp(dln * np.arange(n_log + 1)), [np.inf]])


_COMPILED = False


def _compile() -> None:
    global _COMPILED
    if _COMPILED:
        return
    E = 4
    _record(np.random.default_rng(0), 1, np.zeros(1), np.ones(1), np.ones(1), np.full(1, 2.0), np.zeros(1),
            np.array([1.0, 1.4, 1.0]), 0.97, 1e-4, 0.1, np.zeros(E, np.int8), np.zeros(E), np.zeros(E),
            np.zeros(E), np.zeros((E, 1), np.int32), np.zeros((E, 1)), np.zeros(E, np.bool_), 0)  # fmt: skip
    _COMPILED = True


def simulate_histories(stack: LayerStack, channel: int, n_photons: int = DEFAULT_PACKETS, *, seed: int = 0,
                       progress: Callable[[float], Any] | None = None) -> Histories:  # fmt: skip
    """Simulate one channel of ``stack`` and keep every scattered exit (see the module notes).

    Raises ValueError for a semi-infinite bottom layer without absorption in
    this channel (its packets would never finish).
    """
    stack = as_stack(stack)
    if isinstance(n_photons, bool) or not isinstance(n_photons, (int, np.integer)) or n_photons < 1000:
        raise ValueError(f"n_photons must be an integer >= 1000, got {n_photons!r}")
    bottom = stack.layers[-1]
    if bottom.semi_infinite and float(bottom.sigma_a[channel]) <= 0:
        raise ValueError(f"layers[{len(stack.layers) - 1}].sigma_a must be > 0 mm^-1 for a semi-infinite bottom "
                         f"layer in the exact layered model, got {bottom.sigma_a.tolist()}")  # fmt: skip
    _compile()
    layers = stack.layers
    L = len(layers)
    z_top = np.empty(L)
    z_bot = np.empty(L)
    depth = 0.0
    for i, layer in enumerate(layers):
        z_top[i] = depth
        depth += layer.thickness
        z_bot[i] = depth
    g = np.array([layer.g for layer in layers], dtype=float)
    n_index = np.array([1.0] + [layer.eta for layer in layers] + [1.0])
    w_launch = 1.0 - ((1.0 - layers[0].eta) / (1.0 + layers[0].eta)) ** 2
    ss, st = _coefficients(stack, channel)
    sa = st - ss
    N = int(n_photons)
    side = np.zeros(N, np.int8)
    r = np.zeros(N)
    mu = np.zeros(N)
    w = np.zeros(N)
    n = np.zeros((N, L), np.int32)
    ln = np.zeros((N, L))
    simple = np.zeros(N, np.bool_)
    t0 = time.perf_counter()
    k = 0
    done = 0
    b = 0
    while done < N:
        nb = min(_BATCH, N - done)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(channel, b)))
        k = _record(rng, nb, z_top, z_bot, sa, st, g, n_index, w_launch, 1e-4, 0.1,
                    side, r, mu, w, n, ln, simple, k)  # fmt: skip
        done += nb
        b += 1
        if progress is not None:
            progress(done / N)
    edges = _radial_edges(stack)
    r = r[:k]
    idx = np.searchsorted(edges, r, side="right") - 1
    idx = np.clip(idx, 0, edges.size - 2)
    mom = np.stack([mu[:k] ** j for j in range(N_MOMENTS)], axis=1)
    return Histories(_geometry(stack), ss, st, N, w_launch, side[:k].copy(), r, mu[:k].copy(), w[:k].copy(),
                     n[:k].copy(), ln[:k].copy(), simple[:k].copy(), edges, idx, mom, time.perf_counter() - t0,
                     int(seed))  # fmt: skip


class _Cache:
    """Histories per (geometry, channel), most recent first; a lookup reweights or simulates afresh."""

    def __init__(self) -> None:
        self._store: OrderedDict = OrderedDict()
        self.simulations = 0

    def clear(self) -> None:
        self._store.clear()

    def weights(self, stack: LayerStack, c: int, n_photons: int, seed: int, progress=None) -> tuple[Histories, np.ndarray, float]:
        """(histories, weights at the stack's channel-c coefficients, relative ESS)."""
        key = (_geometry(stack), int(n_photons), int(seed))
        ss, st = _coefficients(stack, c)
        runs = self._store.get(key)
        if runs is None:
            runs = []
            self._store[key] = runs
            while len(self._store) > _CACHE_GEOMETRIES:
                self._store.popitem(last=False)
        self._store.move_to_end(key)
        best = None
        for h in runs:
            if np.array_equal(h.sigma_s0, ss) and np.array_equal(h.sigma_t0, st):
                return h, h.w0, 1.0
            w = h.w0 * h.ratio(ss, st)
            e = h.relative_ess(w)
            if best is None or e > best[2]:
                best = (h, w, e)
        if best is not None and best[2] >= MIN_ESS:
            return best
        h = simulate_histories(stack, c, n_photons, seed=seed, progress=progress)
        self.simulations += 1
        runs.insert(0, h)
        del runs[4:]
        return h, h.w0, 1.0


CACHE = _Cache()


def _channel_tallies(stack: LayerStack, n_photons: int, seed: int, progress=None):
    """Per channel: (histories, top tallies (B, M), bottom tallies (B,), relative ESS); grey channels computed once."""
    out = []
    seen: dict = {}
    for c in range(3):
        ss, st = _coefficients(stack, c)
        key = (tuple(ss), tuple(st))
        if key in seen:
            out.append(out[seen[key]])
            continue
        seen[key] = c
        h, w, e = CACHE.weights(stack, c, n_photons, seed, progress)
        out.append((h, *h.tallies(w), e))
    return out


#: effective exits the angular factor of a bin is measured over (its window widened until it holds them)
FACTOR_COUNT = 20000.0
#: degree of the polynomial in log r fitted to the factors over the window (a quadratic: the factor bends near the beam)
FACTOR_ORDER = 2


def _smoothed_factor(top: np.ndarray, q: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Projected mass per bin: the flux tally times an angular factor smoothed along the radius.

    The polynomial radiance's value at one cosine amplifies the moments' noise
    (most at mu = 1, where a 1% error of the moments is ~10% of L), so each
    bin's factor (projected / flux) is smoothed: the value at the bin of a
    polynomial of degree FACTOR_ORDER in log r fitted, with the effective counts as weights, to the
    bins' own factors over the narrowest symmetric window that holds
    FACTOR_COUNT effective exits.  A polynomial, not a mean: near the beam the factor
    towards the normal climbs steeply as r falls (the low orders leave close to
    the normal there), and a window mean would flatten that climb (by 20-50% at
    0.03 mfp with 2e4 exits, measured on a half-space); the flux is left as
    tallied.
    """
    B = top.shape[0]
    qv = q[: top.shape[1]]
    with np.errstate(invalid="ignore", divide="ignore"):
        raw = np.where(top[:, 0] > 0, (top @ qv) / top[:, 0], 0.0)
    w = np.where(top[:, 0] > 0, count, 0.0)
    cw = np.concatenate([[0.0], np.cumsum(w)])
    x = np.arange(B, dtype=float)
    f = raw.copy()
    for i in range(B):
        if w[i] <= 0 or w[i] >= FACTOR_COUNT:
            continue
        lo, hi = i, i + 1
        while cw[hi] - cw[lo] < FACTOR_COUNT and (lo > 0 or hi < B):
            lo, hi = max(lo - 1, 0), min(hi + 1, B)
        sel = slice(lo, hi)
        ww = w[sel]
        if np.count_nonzero(ww) < 3:
            continue
        dx = x[sel] - i
        nz = ww > 0
        order = min(FACTOR_ORDER, int(np.count_nonzero(nz)) - 2)
        f[i] = np.polyfit(dx[nz], raw[sel][nz], order, w=np.sqrt(ww[nz]))[-1] if order >= 0 else raw[i]
    return top[:, 0] * np.maximum(f, 0.0)


#: effective exits a smoothing window gathers (a 1.6% standard error), and its widest half-width in bins
SMOOTH_COUNT, SMOOTH_HALF_WIDTH = 4000.0, 8


def _smooth(mass: np.ndarray, count: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The log bins' masses with their noise smoothed where they hold few exits.

    A bin whose neighbourhood holds fewer than SMOOTH_COUNT effective exits
    (near the beam, where the annuli are small, and in the far tail) takes the
    value at its centre of a quadratic in log r fitted to ln(mass / area) of
    the narrowest window (up to SMOOTH_HALF_WIDTH bins each side) that holds
    them, weighted by the counts; a bin with enough exits keeps its tally.  A
    profile's log is smooth in log r on these scales (a power law near the
    beam, a slowly bending exponential far out), so the quadratic adds a bias
    well below the noise it removes.
    """
    out = mass.copy()
    e = edges[1:-1]
    area = np.pi * (e[1:] ** 2 - e[:-1] ** 2)
    m = mass[1:-1]
    n = count[1:-1]
    t = np.log(np.sqrt(e[:-1] * e[1:]))
    ok = (m > 0) & (n > 0)
    with np.errstate(divide="ignore"):
        y = np.where(ok, np.log(np.where(ok, m, 1.0) / area), 0.0)
    B = m.size
    cum = np.concatenate([[0.0], np.cumsum(np.where(ok, n, 0.0))])
    for i in np.nonzero(ok)[0]:
        if n[i] >= SMOOTH_COUNT:
            continue
        for h in range(1, SMOOTH_HALF_WIDTH + 1):
            lo, hi = max(i - h, 0), min(i + h + 1, B)
            if cum[hi] - cum[lo] >= SMOOTH_COUNT:
                break
        sel = np.arange(lo, hi)
        sel = sel[ok[sel]]
        if sel.size < 4:
            continue
        x = t[sel] - t[i]
        coef = np.polyfit(x, y[sel], 2, w=np.sqrt(n[sel]))
        out[i + 1] = math.exp(coef[-1]) * area[i]
    return out


def _bins_to_values(mass: np.ndarray, edges: np.ndarray, r: np.ndarray, count: np.ndarray | None = None) -> np.ndarray:
    """Density per unit area (mm^-2) at radii r from the masses of the radial bins (B,), smoothed by their counts."""
    from .exact import _bins_to_points, _interp_log, _low_slope

    dln = math.log(edges[2] / edges[1])
    if count is not None:
        mass = _smooth(mass, count, edges)
    t, y = _bins_to_points(mass[None, :], edges, dln)
    y = y[0]
    slope = _low_slope(t, y)
    lr = np.log(np.maximum(r, 1e-3 * edges[1]))
    out = np.exp(_interp_log(t, y, lr, float(np.clip(slope, -1.5, 0.0))))
    return np.where(np.isfinite(out), out, 0.0)


def profiles(stack: LayerStack, r_mm: np.ndarray, *, what: str, view_deg: float = 0.0, cone_deg: float = 0.0,
             n_photons: int = DEFAULT_PACKETS, seed: int = 0, progress=None) -> np.ndarray:  # fmt: skip
    """The Monte Carlo part of a stack's profile at radii r_mm, (3, n).

    ``what``: "R" (flux per unit entering power), "T" (the bottom face's, same
    units) or "Q" (pi L / P_incident towards a camera at ``view_deg``, or
    averaged over the cone [0, cone_deg]).  Single scattering of the top layer
    straight out of the top face is *not* included (:mod:`layerlux.profiles.model` adds the closed forms
    of :mod:`layerlux.profiles.exact` with ``depth_mm`` the top layer's thickness).
    """
    from .exact import _q_vector

    stack = as_stack(stack)
    r = np.asarray(r_mm, float)
    out = np.zeros((3, r.size))
    for c, (h, top, bot, n_top, n_bot, _) in enumerate(_channel_tallies(stack, n_photons, seed, progress)):
        if what == "T":
            out[c] = _bins_to_values(bot, h.r_edges_mm, r, n_bot) / h.w_launch
        elif what == "R":
            out[c] = _bins_to_values(top[:, 0], h.r_edges_mm, r, n_top) / h.w_launch
        else:
            key = ("cone", float(cone_deg)) if cone_deg > 0 else ("view", float(view_deg))
            q = _q_vector(key, N_MOMENTS)
            out[c] = _bins_to_values(_smoothed_factor(top, q, n_top), h.r_edges_mm, r, n_top)
    return out


def totals(stack: LayerStack, *, n_photons: int = DEFAULT_PACKETS, seed: int = 0, progress=None):
    """(R, T, relative ESS): tallied diffuse totals per unit entering power (simple singles excluded), each (3,)."""
    R = np.zeros(3)
    T = np.zeros(3)
    E = np.zeros(3)
    for c, (h, top, bot, _, _, e) in enumerate(_channel_tallies(as_stack(stack), n_photons, seed, progress)):
        R[c] = top[:, 0].sum() / h.w_launch
        T[c] = bot.sum() / h.w_launch
        E[c] = e
    return R, T, E


def exit_moments(stack: LayerStack, *, n_photons: int = DEFAULT_PACKETS, seed: int = 0, progress=None) -> np.ndarray:
    """Angular moments mu_o^m (in air) of the top face's exits, summed over the surface, per unit entering power, (3, M).

    Simple singles (the top layer's single scattering straight out) are not in
    it, as in :func:`profiles`; m = 0 is the total of :func:`totals`.
    """
    out = []
    for h, top, _, _, _, _ in _channel_tallies(as_stack(stack), n_photons, seed, progress):
        out.append(top.sum(axis=0) / h.w_launch)
    return np.array(out)


#: estimated scattering events per channel above which "auto" does not run the Monte Carlo (about 13 s on one
#: core at the measured 7.5e6 events/s), and above which even "exact" does not (about 4 minutes)
AUTO_EVENTS, EXACT_EVENTS = 1e8, 2e9
#: scattering events per second of the recorder on one core of the development machine (for time estimates)
EVENTS_PER_SECOND = 7.5e6


def events_estimate(stack: LayerStack, n_photons: int = DEFAULT_PACKETS) -> float:
    """Rough scattering events per channel of a simulation: the largest over channels.

    Per layer and channel, in full (not reduced) events, 1 / (1 - g) times the
    smaller of the diffusive walk in a slab, tau' (tau' + 2) / (1 + tau' / 4.5)
    with tau' = sigma_t' d (the walk across a thin slab, ~4.5 tau' returns
    from a thick one), and the walk that absorption and the roulette end,
    8 sqrt(sigma_t' / sigma_a) (a half-space's returns have P(n) ~ n^-3/2 up to
    the roulette's cut ~ 9 / (1 - a'), whose mean is of that order; the factor
    8 matches the events counted on a coat over bases of sigma_a / sigma_s' 0.05
    to 0.001 within 30%).  An estimate within a factor of two, used only to refuse runs that would take
    minutes.
    """
    total = np.zeros(3)
    for layer in as_stack(stack).layers:
        stp = layer.sigma_t_prime
        with np.errstate(divide="ignore"):
            walk = np.where(layer.sigma_a > 0, 8.0 * np.sqrt(stp / np.where(layer.sigma_a > 0, layer.sigma_a, 1.0)),
                            np.inf)  # fmt: skip
        tau = stp * layer.thickness
        # a walk through the slab takes ~tau'^2 steps, but in a thick slab most packets return near the
        # top: the mean grows as ~4.5 tau' (counted on non-absorbing slabs of tau' 1-1000 within 25%)
        across = tau * (tau + 2.0) / (1.0 + tau / 4.5) if math.isfinite(layer.thickness) else np.full(3, np.inf)
        total += (1.0 + np.minimum(walk, across)) / (1.0 - layer.g)
    return float(np.max(total)) * n_photons
