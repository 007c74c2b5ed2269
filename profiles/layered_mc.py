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
number of scattering events n_i, its path length L_i and its lateral
displacement rho_i (x, y) inside layer i.

Perturbation reweighting (Hayakawa et al. 2001).  The probability density of
a history is proportional to prod_i sigma_s_i^n_i exp(-sigma_t_i L_i), the
rest (Fresnel choices, directions) not depending on the coefficients.  So the
same histories, simulated at (sigma_s0, sigma_t0), give any other
(sigma_s, sigma_t) of the same geometry (indices and g fixed) with the
weight ratio

    w / w0 = prod_i (sigma_s_i / sigma_s0_i)^n_i exp(-(sigma_t_i - sigma_t0_i) L_i),

exact and unbiased (Russian roulette thins the histories independently of
the coefficients, so it keeps the estimator unbiased).  The variance grows
with the change; the effective sample size (sum w)^2 / sum w^2, relative to
the baseline's own, is watched and the stack simulated afresh at the new
coefficients when it falls below :data:`MIN_ESS` (a fit then pays one
simulation per stride, not per evaluation).

Thickness by similarity.  A finite layer of thickness lambda d0 and
coefficients sigma0 / lambda has, in optical units, exactly the histories of
the simulated layer (d0, sigma0): the same optical free paths, directions and
Fresnel choices, with every length inside that layer lambda times as long.  So
the histories serve another thickness d = lambda d0 with the layer's path
length lambda L_i, its lateral displacement lambda rho_i (the exit radius
|sum_i lambda_i rho_i|) and the reweighting from sigma0 / lambda to the
wanted coefficients:

    w / w0 = prod_i (lambda_i sigma_s_i / sigma_s0_i)^n_i exp(-(lambda_i sigma_t_i - sigma_t0_i) L_i).

Only a change of index, of g, or between finite and semi-infinite simulates
afresh (or a step whose effective sample size falls below :data:`MIN_ESS`).
The moved exits are spread over the two nearest log-r bins
(:meth:`Histories.placement`) so that the profile is continuous in the
thickness, which a fit's steps and derivatives need.

What is tallied and what is closed form:

* single scattering in the top layer that leaves straight through the top face
  (the part singular at the beam: all of it leaves at r = 0 towards a camera
  on the normal) is the closed form of :mod:`layerlux.profiles.exact`
  restricted to depths inside the top layer; those histories are left out of
  the tallies;
* single scattering in a deeper layer that goes straight down and straight
  out (a line in r per exit direction) is the closed form of
  :mod:`layerlux.profiles.layered_single` for a camera on the normal (at
  r = 0) and an oblique one; their windows leave it out (:func:`camera_window`),
  while the flux and a cone's average keep it tallied;
* every other scattered exit is binned in log r (:data:`PER_DECADE` bins a
  decade) with the moments mu_o^0 .. mu_o^3 of its exit cosine in air; the
  profile follows from the bins as for the tables (each bin's annulus mean
  corrected to its centre, a cubic in log r); the radiance towards an oblique
  camera (or over a cone the histories hold no records for, below) is the
  mass of the exits inside the camera's window of directions
  (:func:`camera_window`) over the flux, smoothed along r;
* the radiance towards a camera on the normal is a collision estimator (a
  "next-event" estimate): every event after the first may leave a record of
  the radiance it sends straight up, w p_HG(up) exp(-tau_up) T / eta^2 (the
  HG phase function towards the normal, the optical depth straight up to the
  top face, the faces' normal Fresnel transmittances and the n^2 law of
  radiance), drawn with a probability proportional to that value so that
  records carry equal radiance (:func:`_record`).  A record keeps the
  history's events, path lengths (with the vertical path added) and
  displacements, so it is reweighted and rescaled exactly like an exit.
  It scores the radiance exactly on the normal at every event that can send
  light there, where a window of exits counted the few that happened to leave
  within 20 degrees of it;
* a camera's cone [0, theta_c] (its aperture, ``cone_deg``) asked of a fresh
  simulation gets records of the same kind (:attr:`Histories.cone`): per
  event a direction drawn from the cone with the weight cos dOmega, the
  radiance along the slanted, refracted path to the top face, recorded where
  that path leaves (up to :data:`CONE_RECORDS_MAX_DEG`; a 15-degree cone's
  profile on a split half-space: median 2.5-2.7% -> 1.0-1.35%, 95th
  percentile 6.9-8.7% -> 4.2-5.4% against the tables, 3 seeds of 3e5);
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

import concurrent.futures
import contextlib
import functools
import math
import os
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable

import numba
import numpy as np

from .layer import LayerStack, as_stack
from .montecarlo import _face_distance, _fresnel, _meet_face, _refract, default_r_max, hg_scatter

__all__ = ["Histories", "FewEffective", "simulate_histories", "profiles", "totals", "events_estimate", "CACHE", "DEFAULT_PACKETS",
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
#: angular moments tallied per bin (mu_o^0 .. mu_o^3: what the radiance is rebuilt from, exact.radiance_basis)
N_MOMENTS = 4
#: histories kept per geometry cache
_CACHE_GEOMETRIES = 8
_BATCH = 16384
#: threads a simulation's batches run on (its kernel releases the GIL)
SIMULATION_THREADS = max(1, min(4, os.cpu_count() or 1))
#: a reweighting (what each evaluation of a fit costs) runs over this many spans of the exits, on up to
#: SIMULATION_THREADS threads; the spans are fixed, so the result is the same on any number of threads.  Runs
#: of fewer exits than REWEIGH_MIN_EXITS are one span on the caller's thread (a pool's hand-off would cost more)
REWEIGH_SPANS, REWEIGH_MIN_EXITS = 4, 20_000
#: the collision estimator towards the normal (:func:`_record`): records are drawn with probability
#: min(1, UP_RATE 4 pi p_HG exp(-tau_up)), so that each carries about w / (4 pi UP_RATE) of radiance (about one
#: record per packet on a bright half-space); UP_ROOM records per packet are allocated first (a batch that needs
#: more runs again with twice the room); events more than UP_TAU_MAX optical depths below the top face send
#: nothing worth a record (exp(-40) = 4e-18)
UP_RATE, UP_ROOM, UP_TAU_MAX = 0.25, 2.0, 40.0
#: the widest camera cone (degrees) served by the collision estimator's cone records; a wider one is counted from
#: the exits (it holds enough of them, and the records' slanted paths grow long)
CONE_RECORDS_MAX_DEG = 30.0


@functools.lru_cache(maxsize=None)
def _reweigh_pool() -> concurrent.futures.ThreadPoolExecutor:
    """The threads reweightings run their spans on (made at first use; its tasks only run the compiled kernel, which
    submits nothing, so callers on several threads share it without deadlock)."""
    return concurrent.futures.ThreadPoolExecutor(SIMULATION_THREADS, thread_name_prefix="layerlux-reweigh")


@numba.njit(cache=True, nogil=True)
def _record(rng, n_photons, z_top, z_bot, mu_a, mu_t, g, n_index, w_launch, w_threshold, survival,
            side, r_out, mu_out, w_out, n_out, len_out, rho_out, simple, start,
            rng_up, up_rate, tau_above, up_factor, up_r, up_w, up_n, up_len, up_rho, up_start,
            rng_cone, cone_cos2, c_r, c_w, c_n, c_len, c_rho, c_start):  # fmt: skip
    """Follow packets of one channel and record every scattered exit from index ``start``, and the collision
    estimator's records towards the normal from index ``up_start`` and into a cone from ``c_start``; returns
    (exit end, normal record end, cone record end, overflowed).

    Same rules as :func:`layerlux.profiles.montecarlo._transport_batch`.  Per
    exit: side (0 top, 1 bottom), radius, exit cosine in air, weight, events,
    path length and lateral displacement (x, y) per layer, and whether it is a
    simple single (one event, in the top layer, no interface met before leaving
    through the top).  Unscattered exits are not recorded.

    The records towards the normal (:attr:`Histories.normal`): at every event after the first, with
    probability p = min(1, up_rate 4 pi p_HG(up) exp(-tau_up)) (drawn from
    ``rng_up``, so that the histories themselves do not depend on it), a record
    of the radiance that event sends straight up and out, w p_HG exp(-tau_up)
    up_factor[layer] / p, with the history's events, path lengths (the vertical
    path to the top face added) and displacements so far.  A batch whose records
    would pass the arrays' end records no more and reports it (the caller runs
    it again with room: the same seeds give the same histories).

    The records into the cone [0, theta_c] about the normal in air (cos^2 theta_c = ``cone_cos2``; 2 for none):
    at every event but the top layer's simple single (the closed form's), a direction in air drawn from the
    cone with the weight cos dOmega (mu^2 uniform, from ``rng_cone``), refracted into each layer above by
    Snell's law, and the radiance the event sends along it, w p_HG exp(-tau) prod T / (eta_k^2 mu_k) (the
    optical depth and the faces' Fresnel transmittances along the slanted path, eta_k and mu_k the index and
    cosine in the event's layer), kept with probability min(1, up_rate 4 pi value / w) like the normal's; the
    record sits where that path meets the top face, with the slant paths and shifts added per layer.  Their
    mean over the cone is the cone's cos-weighted average of L.
    """
    n_layers = z_top.shape[0]
    k = start
    k_up = up_start
    cap_up = up_r.shape[0]
    k_c = c_start
    cap_c = c_r.shape[0]
    overflow = False
    shift = np.zeros(n_layers)
    slant = np.zeros(n_layers)
    n_ev = np.zeros(n_layers, np.int64)
    path = np.zeros(n_layers)
    dxy = np.zeros((n_layers, 2))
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
            dxy[i, 0] = 0.0
            dxy[i, 1] = 0.0
        while True:
            if tau <= 0.0:
                tau = -math.log(1.0 - rng.random())
            mt = mu_t[layer]
            s = tau / mt
            db = _face_distance(z, uz, z_top[layer], z_bot[layer])
            if s >= db:
                x += ux * db
                y += uy * db
                dxy[layer, 0] += ux * db
                dxy[layer, 1] += uy * db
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
                            rho_out[k, i, 0] = dxy[i, 0]
                            rho_out[k, i, 1] = dxy[i, 1]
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
            dxy[layer, 0] += ux * s
            dxy[layer, 1] += uy * s
            path[layer] += s
            tau = 0.0
            w -= w * mu_a[layer] / mt
            n_ev[layer] += 1
            total += 1
            if up_rate > 0.0 and total >= 2:
                # the optical depth straight up to the top face: UP_TAU_MAX leaves out records worth < 1e-17
                t_up = mt * (z - z_top[layer]) + tau_above[layer]
                if t_up < UP_TAU_MAX:
                    gl = g[layer]
                    den = 1.0 + gl * gl + 2.0 * gl * uz  # cos(incoming, up) = -uz
                    p_hg = (1.0 - gl * gl) / (4.0 * math.pi * den * math.sqrt(den))
                    att = math.exp(-t_up)
                    keep = up_rate * 4.0 * math.pi * p_hg * att
                    if keep >= 1.0 or rng_up.random() < keep:
                        if k_up >= cap_up:
                            overflow = True
                        else:
                            up_r[k_up] = math.sqrt(x * x + y * y)
                            up_w[k_up] = w * p_hg * att * up_factor[layer] / min(keep, 1.0)
                            for i in range(n_layers):
                                up_n[k_up, i] = n_ev[i]
                                up_rho[k_up, i, 0] = dxy[i, 0]
                                up_rho[k_up, i, 1] = dxy[i, 1]
                                if i < layer:
                                    up_len[k_up, i] = path[i] + (z_bot[i] - z_top[i])
                                elif i == layer:
                                    up_len[k_up, i] = path[i] + (z - z_top[i])
                                else:
                                    up_len[k_up, i] = path[i]
                            k_up += 1
            if cone_cos2 < 1.0 and (total >= 2 or layer > 0 or met):
                # a first roulette on a bound of the record's keep probability (the vertical optical depth, the
                # phase function's peak, no Fresnel loss, the cone's steepest cosine) spares the direction and the
                # path of the deep events that could never be kept; the second keeps with probability keep / p1,
                # so that a record is kept with probability keep, as without the first
                gl = g[layer]
                bound = (up_rate * (1.0 + gl) / ((1.0 - gl) * (1.0 - gl)) * math.exp(-(mt * (z - z_top[layer]) + tau_above[layer]))
                         / (n_index[layer + 1] ** 2 * math.sqrt(cone_cos2)))  # fmt: skip
                p1 = min(bound, 1.0)
                go = p1 >= 1.0 or rng_cone.random() < p1
            else:
                go = False
            if go:
                m2 = 1.0 - rng_cone.random() * (1.0 - cone_cos2)
                s_air = math.sqrt(max(0.0, 1.0 - m2))
                phi = 2.0 * math.pi * rng_cone.random()
                cph = math.cos(phi)
                sph = math.sin(phi)
                t_c = 0.0
                trans = 1.0
                for j in range(layer, -1, -1):
                    sj = s_air / n_index[j + 1]
                    mj = math.sqrt(1.0 - sj * sj)
                    dz = (z - z_top[j]) if j == layer else (z_bot[j] - z_top[j])
                    slant[j] = dz / mj
                    shift[j] = dz * sj / mj
                    t_c += mu_t[j] * slant[j]
                    if n_index[j + 1] != n_index[j]:
                        trans *= 1.0 - _fresnel(n_index[j + 1], n_index[j], mj)[0]
                if t_c < UP_TAU_MAX and w > 0.0:
                    sk = s_air / n_index[layer + 1]
                    mk = math.sqrt(1.0 - sk * sk)
                    den = 1.0 + gl * gl - 2.0 * gl * (ux * sk * cph + uy * sk * sph - uz * mk)
                    p_hg = (1.0 - gl * gl) / (4.0 * math.pi * den * math.sqrt(den))
                    val = w * p_hg * math.exp(-t_c) * trans / (n_index[layer + 1] ** 2 * mk)
                    keep = up_rate * 4.0 * math.pi * val / w
                    if keep >= p1 or rng_cone.random() * p1 < keep:
                        if k_c >= cap_c:
                            overflow = True
                        else:
                            xe = x
                            ye = y
                            for i in range(n_layers):
                                c_n[k_c, i] = n_ev[i]
                                if i <= layer:
                                    c_len[k_c, i] = path[i] + slant[i]
                                    c_rho[k_c, i, 0] = dxy[i, 0] + shift[i] * cph
                                    c_rho[k_c, i, 1] = dxy[i, 1] + shift[i] * sph
                                    xe += shift[i] * cph
                                    ye += shift[i] * sph
                                else:
                                    c_len[k_c, i] = path[i]
                                    c_rho[k_c, i, 0] = dxy[i, 0]
                                    c_rho[k_c, i, 1] = dxy[i, 1]
                            c_r[k_c] = math.sqrt(xe * xe + ye * ye)
                            c_w[k_c] = val / min(keep, 1.0)
                            k_c += 1
            xi = rng.random()
            psi = 2.0 * math.pi * rng.random()
            ux, uy, uz = hg_scatter(ux, uy, uz, g[layer], xi, psi)
            if w < w_threshold:
                if rng.random() < survival:
                    w /= survival
                else:
                    break
    return k, k_up, k_c, overflow


#: effective exits (at the run's own coefficients) below which a bin counts as empty: a bin whose few exits carry
#: next to no weight would otherwise be a point at ln(almost nothing) in the log profile, which jumps as soon as a
#: rescaled thickness moves a sliver of a neighbour's weight into it (measured: Q at 0.01 mm x12 for a 1e-6 change)
MIN_BIN_COUNT = 3.0


def _effective(idx: np.ndarray, w: np.ndarray, B: int) -> np.ndarray:
    """(sum w)^2 / sum w^2 per bin, (B,)."""
    s1 = np.bincount(idx, w, minlength=B)
    s2 = np.bincount(idx, w * w, minlength=B)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s2 > 0, s1 * s1 / s2, 0.0)


@numba.njit(cache=True, nogil=True)
def _reweigh_kernel(e_lo, e_hi, side, simple, direct, bin_index, r_mm, rho, n, length, w0, mu, sigma_s0, sigma_t0,
                    sigma_s, sigma_t, lam, dln, n_bins, n_photons, win_lo, win_hi, win_nmin, top, s2_top, bot,
                    s2_bot):  # fmt: skip
    """One pass over the exits e_lo <= e < e_hi: the weight ratio at (sigma_s, sigma_t, lam), where each exit
    lands, the tallies (added to the arrays given; it holds no GIL, so spans run on threads).

    Fills ``top`` (B, M + K) with the mass per moment of mu (M = N_MOMENTS) and,
    in its last K columns, the mass leaving with an exit cosine in each window
    [win_lo[k], win_hi[k]] (a camera's directions) after at least win_nmin[k]
    scatterings in all (win_nmin[k] = NO_DIRECT: all but the ``direct`` singles), ``s2_top`` with the sum
    of squared weights per bin, ``bot`` / ``s2_bot`` the same at the bottom face
    (all per incident photon); returns (sum w, sum w^2, sum w0, sum w0^2) over the
    tallied exits (the effective sample size's).  The same arithmetic as
    :meth:`Histories.ratio`, :meth:`Histories.placement` and :meth:`Histories.tallies`.
    """
    L = n.shape[1]
    K = win_lo.shape[0]
    M = top.shape[1] - K
    logls = np.zeros(L)
    dt = np.zeros(L)
    for i in range(L):
        dt[i] = lam[i] * sigma_t[i] - sigma_t0[i]
        logls[i] = math.log(lam[i] * sigma_s[i] / sigma_s0[i]) if sigma_s0[i] > 0 else 0.0
    sw = 0.0
    sw2 = 0.0
    s0 = 0.0
    s02 = 0.0
    for e in range(e_lo, e_hi):
        if simple[e]:
            continue
        lr = 0.0
        for i in range(L):
            lr += n[e, i] * logls[i] - dt[i] * length[e, i]
        w = w0[e] * math.exp(lr)
        sw += w
        sw2 += w * w
        s0 += w0[e]
        s02 += w0[e] * w0[e]
        j = bin_index[e]
        f = 0.0
        # the radius from the per-layer displacements even when no layer is scaled (then it is r_mm to rounding),
        # so that the profile is continuous at lambda = 1 as well
        if r_mm[e] > 0.0:
            x = 0.0
            y = 0.0
            for i in range(L):
                x += lam[i] * rho[e, i, 0]
                y += lam[i] * rho[e, i, 1]
            rr = math.sqrt(x * x + y * y)
            if rr > 0.0:
                sh = math.log(rr / r_mm[e]) / dln
                lo = math.floor(sh)
                j = j + int(lo)
                f = sh - lo
                if j < 0:
                    j = 0
                    f = 0.0
                elif j >= n_bins - 1:
                    j = n_bins - 1
                    f = 0.0
        v = w / n_photons
        a = v * (1.0 - f)
        b = v * f
        if side[e] == 0:
            m = 1.0
            for k in range(M):
                top[j, k] += a * m
                if b != 0.0:
                    top[j + 1, k] += b * m
                m *= mu[e]
            events = 0
            for i in range(L):
                events += n[e, i]
            for k in range(K):
                if win_lo[k] <= mu[e] <= win_hi[k] and events >= win_nmin[k] and not (win_nmin[k] == 0 and direct[e]):
                    top[j, M + k] += a
                    if b != 0.0:
                        top[j + 1, M + k] += b
            s2_top[j] += a * a
            if b != 0.0:
                s2_top[j + 1] += b * b
        else:
            bot[j] += a
            s2_bot[j] += a * a
            if b != 0.0:
                bot[j + 1] += b
                s2_bot[j + 1] += b * b
    return sw, sw2, s0, s02


def _structure(stack: LayerStack) -> tuple:
    """What the histories cannot be mapped across: per layer its index, g and whether it is finite."""
    return tuple((float(layer.eta), float(layer.g), math.isfinite(layer.thickness)) for layer in stack.layers)


def _thicknesses(stack: LayerStack) -> np.ndarray:
    return np.array([float(layer.thickness) for layer in stack.layers])


@dataclass(frozen=True, eq=False)
class Histories:
    """The recorded exits of one channel's simulation (see the module notes).

    ``sigma_s0``, ``sigma_t0`` (L,): the coefficients simulated;
    ``thickness0`` (L,): the thicknesses simulated (inf for a half-space);
    arrays over the E exits: ``side`` (0 top, 1 bottom), ``r_mm``, ``mu``
    (exit cosine in air), ``w0`` (weight per incident photon), ``n`` (E, L)
    events, ``length_mm`` (E, L) path lengths, ``rho_mm`` (E, L, 2) lateral
    displacement (x, y) in each layer, ``simple`` (the closed-form singles,
    not tallied).
    """

    structure: tuple
    sigma_s0: np.ndarray
    sigma_t0: np.ndarray
    thickness0: np.ndarray
    n_photons: int
    w_launch: float
    side: np.ndarray
    r_mm: np.ndarray
    mu: np.ndarray
    w0: np.ndarray
    n: np.ndarray
    length_mm: np.ndarray
    rho_mm: np.ndarray
    simple: np.ndarray
    r_edges_mm: np.ndarray  # (B + 1,): [0, r_lo, ..., r_hi, inf]
    bin_index: np.ndarray  # (E,)
    moments: np.ndarray  # (E, N_MOMENTS): mu^m
    elapsed_s: float
    seed: int
    #: effective exits per radial bin at the simulated coefficients, top and bottom (B,): what the smoothing of the
    #: profiles decides by, fixed per run so that the profile is a continuous function of the coefficients and
    #: thicknesses it is reweighted to (a decision by the reweighted counts would jump where one crosses a threshold)
    count_top0: np.ndarray | None = None
    count_bot0: np.ndarray | None = None
    #: per camera window (mu_lo, mu_hi, n_min): which bins hold exits inside it at the simulated coefficients
    window_bins0: dict = field(default_factory=dict)
    #: (E,) the direct singles: one event, in any layer, then straight out of the top face with no reflection on
    #: the way in or out (:func:`_direct_singles`); an oblique camera's window leaves them to the closed form of
    #: :mod:`layerlux.profiles.layered_single`
    direct: np.ndarray | None = None
    #: the collision estimator's records towards the normal (:func:`_record`) as histories of their own: each
    #: "exit" a record of the radiance one event sends straight up and out (weight in radiance units, mu 1), with
    #: the events, path lengths and displacements that reweight and rescale it like an exit
    normal: "Histories | None" = None
    #: (cone_deg, records) of the collision estimator into the exit cone [0, cone_deg] (:func:`_record`), made
    #: when the simulation was asked for that cone; None otherwise (a cone is then counted from the exits)
    cone: tuple | None = None

    def cone_records(self, window) -> "Histories | None":
        """The cone records that serve ``window`` (mu_lo, 1, 1) (a cone about the normal, as camera_window gives
        it), or None where these histories have none for that cone."""
        deg = _cone_deg(window)
        if self.cone is None or deg is None:
            return None
        return self.cone[1] if abs(math.cos(math.radians(self.cone[0])) - float(window[0])) < 1e-12 else None

    def window_presence(self, window) -> np.ndarray:
        """(B,) bool: the bins in which the run itself has at least :data:`MIN_BIN_COUNT` effective exits inside
        ``window`` (:func:`camera_window`; computed once per window)."""
        key = (float(window[0]), float(window[1]), int(window[2]) if len(window) > 2 else 1)
        if key[2] == NORMAL_RECORDS:
            return self.normal_records().count_top0 >= MIN_BIN_COUNT
        cone = self.cone_records(key)
        if cone is not None:
            return cone.count_top0 >= MIN_BIN_COUNT
        if key not in self.window_bins0:
            sel = (self.side == 0) & ~self.simple & (self.mu >= key[0]) & (self.mu <= key[1])
            if key[2] > 1:
                sel &= self.n.sum(axis=1) >= key[2]
            if key[2] == NO_DIRECT:
                sel &= ~self.direct_flags()
            self.window_bins0[key] = _effective(self.bin_index[sel], self.w0[sel], self.r_edges_mm.size - 1) >= MIN_BIN_COUNT
        return self.window_bins0[key]

    def normal_records(self) -> "Histories":
        """:attr:`normal`, or ValueError for histories made without it (not by :func:`simulate_histories`)."""
        if self.normal is None:
            raise ValueError("these histories carry no records towards the normal: make them with simulate_histories")
        return self.normal

    def direct_flags(self, needed: bool = True) -> np.ndarray:
        """(E,) bool: :attr:`direct`; histories made without it (not by :func:`simulate_histories`) have none to
        leave out, which is an error where a window needs them (``needed``) and all False otherwise."""
        if self.direct is None:
            if needed:
                raise ValueError("these histories carry no direct-single flags: make them with simulate_histories")
            return np.zeros(self.side.size, np.bool_)
        return self.direct

    def scale_of(self, thickness: np.ndarray) -> np.ndarray:
        """Per layer, the factor lambda = d / d0 that maps these histories onto thicknesses d (1 for a half-space)."""
        d = np.asarray(thickness, float)
        return np.where(np.isfinite(self.thickness0), d / np.where(np.isfinite(self.thickness0), self.thickness0, 1.0),
                        1.0)  # fmt: skip

    def ratio(self, sigma_s: np.ndarray, sigma_t: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
        """w / w0 of every exit at coefficients (sigma_s, sigma_t) per layer, (E,), and thicknesses scaled by ``scale``.

        A layer scaled by lambda is the simulated one with every length in it
        times lambda and its coefficients divided by lambda (the same optical
        history), reweighted from there to (sigma_s, sigma_t): the ratio is
        prod (lambda sigma_s / sigma_s0)^n exp(-(lambda sigma_t - sigma_t0) L).
        """
        s0, t0 = self.sigma_s0, self.sigma_t0
        lam = np.ones_like(s0) if scale is None else np.asarray(scale, float)
        logr = -(self.length_mm @ (lam * sigma_t - t0))
        with np.errstate(divide="ignore"):
            ls = np.where(s0 > 0, np.log(np.where(s0 > 0, lam * sigma_s, 1.0) / np.where(s0 > 0, s0, 1.0)), 0.0)
        logr = logr + self.n @ ls
        return np.exp(logr)

    def placement(self, scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """Where each exit lands with the layers' lateral displacements scaled by ``scale``: (bin j, fraction f), or
        None (the simulated bins) for ``scale`` None.

        An exit whose radius moves from r0 to r (by d ln r = ln(r / r0)) is
        moved by that much in ln r as a top hat one bin wide that starts at its
        own bin: it gives 1 - f of its weight to bin j and f to bin j + 1, with
        j + f = (its bin) + d ln r / (bin width).  Binning the new radii
        outright would be a step function of the thickness (an exit jumps
        whole from bin to bin), which a fit's steps and derivatives cannot
        follow; spread this way the tallies are continuous and piecewise
        linear in the thickness, and a bin's exits, evenly spread inside it,
        pass on the same mass on average.
        """
        if scale is None:
            return None
        xy = np.einsum("eld,l->ed", self.rho_mm, np.asarray(scale, float))
        r = np.hypot(xy[:, 0], xy[:, 1])
        dln = math.log(self.r_edges_mm[2] / self.r_edges_mm[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            shift = np.where((r > 0) & (self.r_mm > 0), np.log(r / self.r_mm), 0.0) / dln
        shift = np.nan_to_num(shift, nan=0.0, posinf=0.0, neginf=0.0)
        lo = np.floor(shift)
        B = self.r_edges_mm.size - 1
        j = np.clip(self.bin_index + lo.astype(np.int64), 0, B - 1)
        f = np.where(j < B - 1, shift - lo, 0.0)
        return j, f

    def reweighed(self, sigma_s: np.ndarray, sigma_t: np.ndarray, scale: np.ndarray | None = None, windows=()):
        """(top, bottom, their effective counts, relative ESS) at coefficients (sigma_s, sigma_t) and thicknesses
        scaled by ``scale``: :meth:`ratio`, :meth:`placement`, :meth:`tallies` and :meth:`relative_ess` in one
        compiled pass (what a fit evaluation costs).  ``windows``: (mu_lo, mu_hi) ranges of the exit cosine in air
        whose masses are tallied as extra columns of ``top`` after the N_MOMENTS moments, or (mu_lo, mu_hi, n_min):
        only exits after at least n_min scatterings in all, every scattered exit but the direct singles for n_min
        :data:`NO_DIRECT` (:func:`camera_window`); a window with n_min :data:`NORMAL_RECORDS` is the column of
        the records towards the normal (:attr:`normal`: their radiance in air, summed per bin)."""
        windows = [tuple(w) + (1,) * (3 - len(w)) for w in windows]

        def records_of(w):
            return self.normal_records() if w[2] == NORMAL_RECORDS else self.cone_records(w)

        if any(records_of(w) is not None for w in windows):
            own = [w for w in windows if records_of(w) is None]
            top, bot, n_top, n_bot, ess = self.reweighed(sigma_s, sigma_t, scale, own)
            cols, k = [top[:, :N_MOMENTS]], N_MOMENTS
            for w in windows:
                rec = records_of(w)
                if rec is not None:
                    cols.append(rec.reweighed(sigma_s, sigma_t, scale)[0][:, :1])
                else:
                    cols.append(top[:, k:k + 1])
                    k += 1
            return np.concatenate(cols, axis=1), bot, n_top, n_bot, ess
        B = self.r_edges_mm.size - 1
        win = np.array(windows, float).reshape(-1, 3)
        lam = np.ones(self.sigma_s0.size) if scale is None else np.asarray(scale, float)
        dln = math.log(self.r_edges_mm[2] / self.r_edges_mm[1])
        top = np.zeros((B, N_MOMENTS + win.shape[0]))
        s2t = np.zeros(B)
        bot = np.zeros(B)
        s2b = np.zeros(B)
        direct = self.direct_flags(needed=bool((win[:, 2] == NO_DIRECT).any()))
        ss, st = np.asarray(sigma_s, float), np.asarray(sigma_t, float)
        lo_w, hi_w, nmin_w = np.ascontiguousarray(win[:, 0]), np.ascontiguousarray(win[:, 1]), win[:, 2].astype(np.int64)
        E = self.side.size
        k_spans = REWEIGH_SPANS if E >= REWEIGH_MIN_EXITS else 1
        edges = [E * k // k_spans for k in range(k_spans + 1)]

        def span(k):
            # each span tallies into arrays of its own; they are added in span order below, so the sums do not
            # depend on how many threads ran the spans
            out = (np.zeros_like(top), np.zeros(B), np.zeros(B), np.zeros(B))
            sums = _reweigh_kernel(edges[k], edges[k + 1], self.side, self.simple, direct, self.bin_index, self.r_mm,
                                   self.rho_mm, self.n, self.length_mm, self.w0, self.mu, self.sigma_s0,
                                   self.sigma_t0, ss, st, lam, dln, B, float(self.n_photons), lo_w, hi_w, nmin_w,
                                   *out)  # fmt: skip
            return out, sums

        parts = list(_reweigh_pool().map(span, range(k_spans))) if k_spans > 1 else [span(0)]
        sw = sw2 = s0 = s02 = 0.0
        for (t, a, b_, c_), (p1, p2, p3, p4) in parts:
            top += t
            s2t += a
            bot += b_
            s2b += c_
            sw, sw2, s0, s02 = sw + p1, sw2 + p2, s0 + p3, s02 + p4
        ess = (sw * sw / sw2) / (s0 * s0 / s02) if sw2 > 0 and s02 > 0 else 0.0
        with np.errstate(invalid="ignore", divide="ignore"):
            n_top = np.where(s2t > 0, top[:, 0] ** 2 / s2t, 0.0)
            n_bot = np.where(s2b > 0, bot**2 / s2b, 0.0)
        return top, bot, n_top, n_bot, ess

    def relative_ess(self, w: np.ndarray) -> float:
        """Effective sample size of weights w over that of the baseline weights (1 at the baseline)."""
        keep = ~self.simple
        def ess(v):
            s2 = float(np.dot(v, v))
            return float(v.sum()) ** 2 / s2 if s2 > 0 else 0.0
        e0 = ess(self.w0[keep])
        return ess(w[keep]) / e0 if e0 > 0 else 0.0

    def tallies(self, w: np.ndarray, placement=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(top (B, N_MOMENTS), bottom (B,), their effective counts (B,), (B,)) per radial bin.

        Exit mass per incident photon, per moment of mu_o at the top; the
        effective count of a bin is (sum w)^2 / sum w^2 of its exits.
        ``placement``: where the exits land (:meth:`placement`), default their simulated bins.
        """
        B = self.r_edges_mm.size - 1
        top = (self.side == 0) & ~self.simple
        bot = self.side == 1
        if placement is None:
            parts = [(self.bin_index, w)]
        else:
            j, f = placement
            parts = [(j, w * (1.0 - f)), (np.minimum(j + 1, B - 1), w * f)]

        def tally(sel, moments):
            mass = np.zeros((B, len(moments)))
            s2 = np.zeros(B)
            for idx, ww in parts:
                v = ww[sel] / self.n_photons
                i = idx[sel]
                for k, mom in enumerate(moments):
                    mass[:, k] += np.bincount(i, v if mom is None else v * mom, minlength=B)
                s2 += np.bincount(i, v * v, minlength=B)
            with np.errstate(invalid="ignore", divide="ignore"):
                count = np.where(s2 > 0, mass[:, 0] ** 2 / s2, 0.0)
            return mass, count

        m, n_top = tally(top, [None] + [self.moments[top, k] for k in range(1, N_MOMENTS)])
        b, n_bot = tally(bot, [None])
        return m, b[:, 0], n_top, n_bot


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
            np.zeros(E), np.zeros((E, 1), np.int32), np.zeros((E, 1)), np.zeros((E, 1, 2)), np.zeros(E, np.bool_),
            0, np.random.default_rng(1), UP_RATE, np.zeros(1), np.ones(1), np.zeros(E), np.zeros(E),
            np.zeros((E, 1), np.int32), np.zeros((E, 1)), np.zeros((E, 1, 2)), 0,
            np.random.default_rng(2), 0.9, np.zeros(E), np.zeros(E), np.zeros((E, 1), np.int32), np.zeros((E, 1)),
            np.zeros((E, 1, 2)), 0)  # fmt: skip
    o = np.ones(1)
    _reweigh_kernel(0, E, np.zeros(E, np.int8), np.zeros(E, np.bool_), np.zeros(E, np.bool_), np.zeros(E, np.int64), np.ones(E),
                    np.zeros((E, 1, 2)), np.zeros((E, 1), np.int32), np.zeros((E, 1)), np.zeros(E),
                    np.ones(E), o, o, o, o, o, 0.1, 3, 1.0, np.zeros(1), o, np.ones(1, np.int64),
                    np.zeros((3, N_MOMENTS + 1)),
                    np.zeros(3), np.zeros(3), np.zeros(3))  # fmt: skip
    _COMPILED = True


def simulate_histories(stack: LayerStack, channel: int, n_photons: int = DEFAULT_PACKETS, *, seed: int = 0,
                       progress: Callable[[float], Any] | None = None, cone_deg: float = 0.0) -> Histories:  # fmt: skip
    """Simulate one channel of ``stack`` and keep every scattered exit (see the module notes).

    ``cone_deg`` > 0: also the collision estimator's records into the exit cone [0, cone_deg] in air
    (:attr:`Histories.cone`), what a camera's aperture averages over.

    Raises ValueError for a semi-infinite bottom layer without absorption in
    this channel (its packets would never finish).
    """
    stack = as_stack(stack)
    if isinstance(n_photons, bool) or not isinstance(n_photons, (int, np.integer)) or n_photons < 1000:
        raise ValueError(f"n_photons must be an integer >= 1000, got {n_photons!r}")
    if not (0.0 <= cone_deg < 90.0):
        raise ValueError(f"cone_deg must be in [0, 90) degrees, got {cone_deg!r}")
    cone_cos2 = math.cos(math.radians(cone_deg)) ** 2 if cone_deg > 0 else 2.0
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
    rho = np.zeros((N, L, 2))
    simple = np.zeros(N, np.bool_)
    # the collision estimator towards the normal: per layer the optical depth of the layers above, and what carries
    # a radiance inside the layer out into air along the normal: the normal Fresnel transmittances of the faces
    # above, and 1 / eta^2 (the radiance's n^2 law)
    thick = np.array([layer.thickness for layer in layers])
    tau_above = np.concatenate([[0.0], np.cumsum((st * thick)[:-1])]) if L > 1 else np.zeros(1)
    t_face = 1.0 - ((n_index[:-2] - n_index[1:-1]) / (n_index[:-2] + n_index[1:-1])) ** 2  # face above layer i
    up_factor = np.cumprod(t_face) / n_index[1:-1] ** 2
    t0 = time.perf_counter()
    starts = list(range(0, N, _BATCH))

    def batch(b: int):
        # each batch writes its exits from its first packet's slot (a packet leaves at most once): batches are
        # independent, so they run on threads (the kernel holds no GIL) and the result does not depend on how many.
        # Its records towards the normal go to arrays of its own, run again with more room if they fill
        nb = min(_BATCH, N - starts[b])
        cap = max(1024, int(UP_ROOM * nb))

        def room(m):
            return (np.zeros(m), np.zeros(m), np.zeros((m, L), np.int32), np.zeros((m, L)), np.zeros((m, L, 2)))

        while True:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(channel, b)))
            rng_up = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(channel, b, 1)))
            rng_cone = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(channel, b, 2)))
            up, cone = room(cap), room(cap if cone_deg > 0 else 1)
            end, end_up, end_c, full = _record(rng, nb, z_top, z_bot, sa, st, g, n_index, w_launch, 1e-4, 0.1,
                                               side, r, mu, w, n, ln, rho, simple, starts[b],
                                               rng_up, UP_RATE, tau_above, up_factor, *up, 0,
                                               rng_cone, cone_cos2, *cone, 0)  # fmt: skip
            if not full:
                return end, tuple(a[:end_up] for a in up), tuple(a[:end_c] for a in cone)
            cap *= 2

    ends = [0] * len(starts)
    ups: list = [None] * len(starts)
    cones: list = [None] * len(starts)
    workers = max(1, min(SIMULATION_THREADS, len(starts)))
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        futures = {pool.submit(batch, b): b for b in range(len(starts))}
        done = 0
        for fut in concurrent.futures.as_completed(futures):
            b = futures[fut]
            ends[b], ups[b], cones[b] = fut.result()
            done += min(_BATCH, N - starts[b])
            if progress is not None:
                progress(done / N)
    keep = np.concatenate([np.arange(a, e) for a, e in zip(starts, ends)])
    edges = _radial_edges(stack)
    elapsed = time.perf_counter() - t0
    h = _histories(stack, ss, st, N, w_launch, edges, side[keep], r[keep], mu[keep], w[keep], n[keep], ln[keep],
                   rho[keep], simple[keep], elapsed, seed)  # fmt: skip
    object.__setattr__(h, "direct", _direct_singles(stack, h))
    def records(parts) -> Histories:
        u_r, u_w, u_n, u_len, u_rho = (np.concatenate([u[j] for u in parts]) for j in range(5))
        E = u_r.size
        return _histories(stack, ss, st, N, w_launch, edges, np.zeros(E, np.int8), u_r, np.ones(E), u_w, u_n, u_len,
                          u_rho, np.zeros(E, np.bool_), elapsed, seed)  # fmt: skip

    object.__setattr__(h, "normal", records(ups))
    if cone_deg > 0:
        object.__setattr__(h, "cone", (float(cone_deg), records(cones)))
    return h


def _histories(stack, ss, st, N, w_launch, edges, side, r, mu, w, n, ln, rho, simple, elapsed, seed) -> Histories:
    """A :class:`Histories` of the exits (or records) given, binned on ``edges``, with its effective counts."""
    idx = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, edges.size - 2)
    mom = np.stack([mu**j for j in range(N_MOMENTS)], axis=1)
    h = Histories(_structure(stack), ss, st, _thicknesses(stack), N, w_launch, side, r, mu, w, n, ln, rho, simple,
                  edges, idx, mom, elapsed, int(seed))  # fmt: skip
    object.__setattr__(h, "direct", np.zeros(side.size, np.bool_))
    _, _, n_top0, n_bot0, _ = h.reweighed(ss, st)
    object.__setattr__(h, "count_top0", n_top0)
    object.__setattr__(h, "count_bot0", n_bot0)
    return h


def _direct_singles(stack: LayerStack, h: "Histories") -> np.ndarray:
    """(E,) the exits scattered once, in any layer j, that went straight down and straight out through the top:
    their path in every layer k above j is d_k (1 + 1/mu_k) (mu_k the exit direction's cosine there, by Snell's
    law from the cosine in air) and none below it; a reflection on the way adds path.  The recorder's own flag
    covers the top layer's (``simple``)."""
    d = _thicknesses(stack)
    etas = np.array([layer.eta for layer in stack.layers], float)
    one = (h.side == 0) & (h.n.sum(axis=1) == 1)
    j = np.argmax(h.n, axis=1)  # the layer of the one event
    out = one.copy()
    sin2 = 1.0 - h.mu**2
    for k in range(len(stack.layers)):
        above = one & (j > k)
        mu_k = np.sqrt(np.clip(1.0 - sin2 / etas[k] ** 2, 0.0, 1.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            want = d[k] * (1.0 + 1.0 / mu_k) if math.isfinite(d[k]) else np.inf
            ok = np.abs(h.length_mm[:, k] - want) <= 1e-9 * want
        out &= np.where(above, ok, True)
        out &= np.where(one & (j < k), h.length_mm[:, k] == 0.0, True)
    return out | h.simple


class FewEffective(RuntimeError):
    """Raised inside :meth:`_Cache.pinned` with ``refuse=True`` where no run held reaches the pinned effective
    sample size: the caller treats the point as outside its trust region instead of paying a fresh simulation."""


class _Cache:
    """Histories per (structure, channel), most recent first; a lookup reweights (and rescales) or simulates afresh.

    The structure is what the histories cannot be mapped across (each layer's
    index, g, and whether it is finite); coefficients and the thicknesses of
    finite layers are reached from any run of the same structure by
    :meth:`Histories.ratio` and :meth:`Histories.placement`, as long as the
    relative effective sample size stays at or above :data:`MIN_ESS`.
    """

    def __init__(self) -> None:
        self._store: OrderedDict = OrderedDict()
        self.simulations = 0
        #: while pinned (see :meth:`pinned`), the smallest relative ESS at which a run is still reweighted
        self._min_ess: float | None = None
        #: while pinned with refuse=True: below that ESS raise FewEffective instead of simulating
        self._refuse = False

    def clear(self) -> None:
        self._store.clear()

    def held(self) -> dict:
        """The runs held now (a shallow copy: runs are not copied), for :meth:`hold` to put back."""
        return {key: list(runs) for key, runs in self._store.items()}

    def reach(self, stack: LayerStack) -> float:
        """The relative effective sample size at which the runs held reach ``stack`` (its coefficients and
        thicknesses): over the channels and the seeds held for its structure, the smallest of each one's best run
        (1 at a centre, 0 when none is held)."""
        struct, d = _structure(stack), _thicknesses(stack)
        worst, found = 1.0, False
        for key, runs in self._store.items():
            if key[0] != struct or not runs:
                continue
            found = True
            for c in range(3):
                ss, st = _coefficients(stack, c)
                worst = min(worst, max(h.relative_ess(h.w0 * h.ratio(ss, st, h.scale_of(d))) for h in runs))
        return worst if found else 0.0

    def hold(self, runs: dict) -> None:
        """Hold exactly ``runs`` (from :meth:`held`), dropping the rest: a fit goes back to histories it simulated
        before without simulating them again."""
        self._store = OrderedDict((key, list(r)) for key, r in runs.items())

    @contextlib.contextmanager
    def pinned(self, min_ess: float = 0.05, refuse: bool = False):
        """Within the block, reweight the runs held down to a relative ESS of ``min_ess`` before simulating afresh
        (``refuse``: raise :class:`FewEffective` there instead).

        An optimiser needs a smooth objective: every fresh simulation is a new
        noise realisation, a jump in the cost that can stop a trust-region
        method short of the optimum.  A fit therefore centres the histories at
        its current point (clears the cache and evaluates there), optimises with
        them pinned, and centres them again at the result until it stops moving.
        With ``refuse`` the points where the reweighting holds too few effective
        histories are outside the optimiser's reach: far from its centre a
        reweighted estimate is dominated by a few heavy weights, and an
        optimiser finds its errors (a fit that reweighted down to ESS 0.05
        reported a reduced chi^2 of 0.58 where fresh histories gave 4.9).
        """
        old = self._min_ess, self._refuse
        self._min_ess, self._refuse = float(min_ess), bool(refuse)
        try:
            yield self
        finally:
            self._min_ess, self._refuse = old

    def tallies(self, stack: LayerStack, c: int, n_photons: int, seed: int, progress=None, windows=()):
        """(histories, top, bottom, their effective counts, relative ESS) at the stack's channel-c coefficients and
        thicknesses (:meth:`Histories.reweighed`), from the run of the same structure with the largest effective
        sample size, or from a fresh simulation when none reaches :data:`MIN_ESS`."""
        key = (_structure(stack), int(n_photons), int(seed))
        ss, st = _coefficients(stack, c)
        d = _thicknesses(stack)
        runs = self._store.get(key)
        if runs is None:
            runs = []
            self._store[key] = runs
            while len(self._store) > _CACHE_GEOMETRIES:
                self._store.popitem(last=False)
        self._store.move_to_end(key)
        best = None
        for h in runs:
            out = h.reweighed(ss, st, h.scale_of(d), windows)
            if best is None or out[-1] > best[-1]:
                best = (h, *out)
            if out[-1] >= 0.999:
                break
        if best is not None and best[-1] >= (MIN_ESS if self._min_ess is None else self._min_ess):
            return best
        if self._refuse and self._min_ess is not None and runs:
            raise FewEffective(f"the histories held reach an effective sample size of {best[-1]:.3g} here, below "
                               f"the pinned {self._min_ess:g}")  # fmt: skip
        cones = [d for d in map(_cone_deg, windows) if d is not None]
        h = simulate_histories(stack, c, n_photons, seed=seed, progress=progress,
                               cone_deg=cones[0] if cones and cones[0] <= CONE_RECORDS_MAX_DEG else 0.0)  # fmt: skip
        self.simulations += 1
        runs.insert(0, h)
        del runs[4:]
        return (h, *h.reweighed(ss, st, None, windows))


CACHE = _Cache()


def _channel_tallies(stack: LayerStack, n_photons: int, seed: int, progress=None, windows=()):
    """Per channel: (histories, top tallies (B, M + K), bottom tallies (B,), their effective counts, relative ESS);
    grey channels computed once.  ``windows``: K exit-cosine ranges tallied after the moments."""
    out = []
    seen: dict = {}
    for c in range(3):
        ss, st = _coefficients(stack, c)
        key = (tuple(ss), tuple(st))
        if key in seen:
            out.append(out[seen[key]])
            continue
        seen[key] = c
        out.append(CACHE.tallies(stack, c, n_photons, seed, progress, windows))
    return out


#: effective exits the angular factor of a bin is measured over (its window widened until it holds them)
FACTOR_COUNT = 20000.0
#: degree of the polynomial in log r fitted to the factors over the window (a quadratic: the factor bends near the beam)
FACTOR_ORDER = 2


def _smoothed_factor(top: np.ndarray, q: np.ndarray | None, count: np.ndarray, projected: np.ndarray | None = None,
                     need: float | None = None) -> np.ndarray:  # fmt: skip
    """Projected mass per bin: the flux tally times an angular factor smoothed along the radius.

    ``projected``: each bin's projected mass (the camera window's tally, see
    :func:`camera_window`), or None for the moments' projection ``top @ q``.
    Either is noisier than the flux (a window holds a few % of the exits, and
    the polynomial radiance's value at one cosine amplifies the moments' noise,
    most at mu = 1, where a 1% error of the moments is ~10% of L), so each
    bin's factor (projected / flux) is smoothed: the value at the bin of a
    polynomial of degree FACTOR_ORDER in log r fitted, with the effective counts as weights, to the
    bins' own factors over the narrowest symmetric window that holds
    FACTOR_COUNT effective exits.  A polynomial, not a mean: near the beam the factor
    towards the normal climbs steeply as r falls (the low orders leave close to
    the normal there), and a window mean would flatten that climb (by 20-50% at
    0.03 mfp with 2e4 exits, measured on a half-space); the flux is left as
    tallied.
    """
    proj = top[:, :N_MOMENTS] @ q if projected is None else projected
    with np.errstate(invalid="ignore", divide="ignore"):
        raw = np.where(top[:, 0] > 0, proj / top[:, 0], 0.0)
    w = np.where(top[:, 0] > 0, count, 0.0)
    return top[:, 0] * np.maximum(_factor_windows(raw, w, FACTOR_COUNT if need is None else need, FACTOR_ORDER), 0.0)


@numba.njit(cache=True)
def _wls_value(x, y, wt, order):
    """The value at x = 0 of the polynomial of degree ``order`` (<= 2) fitted to (x, y) by least squares with
    weights ``wt`` (minimising sum wt (y - p(x))^2), by its normal equations."""
    m = order + 1
    a = np.zeros((m, m + 1))
    for k in range(x.size):
        p = np.ones(2 * m - 1)
        for j in range(1, 2 * m - 1):
            p[j] = p[j - 1] * x[k]
        for r in range(m):
            for c in range(m):
                a[r, c] += wt[k] * p[r + c]
            a[r, m] += wt[k] * p[r] * y[k]
    for c in range(m):  # Gauss-Jordan with partial pivoting
        piv = c
        for r in range(c + 1, m):
            if abs(a[r, c]) > abs(a[piv, c]):
                piv = r
        if a[piv, c] == 0.0:
            return np.nan
        if piv != c:
            for j in range(m + 1):
                a[c, j], a[piv, j] = a[piv, j], a[c, j]
        for r in range(m):
            if r != c:
                fac = a[r, c] / a[c, c]
                for j in range(c, m + 1):
                    a[r, j] -= fac * a[c, j]
    return a[0, m] / a[0, 0]


@numba.njit(cache=True)
def _factor_windows(raw, w, need, max_order):
    """Each bin's factor from its window's weighted polynomial in the bin index (see :func:`_smoothed_factor`)."""
    B = raw.size
    cw = np.zeros(B + 1)
    for i in range(B):
        cw[i + 1] = cw[i] + w[i]
    f = raw.copy()
    for i in range(B):
        if w[i] <= 0 or w[i] >= need:
            continue
        lo, hi = i, i + 1
        while cw[hi] - cw[lo] < need and (lo > 0 or hi < B):
            lo, hi = max(lo - 1, 0), min(hi + 1, B)
        nz = 0
        for j in range(lo, hi):
            if w[j] > 0:
                nz += 1
        if nz < 3:
            continue
        xs = np.empty(nz)
        ys = np.empty(nz)
        ws = np.empty(nz)
        k = 0
        for j in range(lo, hi):
            if w[j] > 0:
                xs[k] = j - i
                ys[k] = raw[j]
                ws[k] = w[j]
                k += 1
        v = _wls_value(xs, ys, ws, min(max_order, nz - 2))
        if np.isfinite(v):
            f[i] = v
    return f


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

    Each run of consecutive smoothed bins is then scaled to hold the mass the
    run tallied: the fit of a log does not conserve mass (on thin slabs, where
    every bin is thin, it moved 2 pi int r R dr by -1.9 to +1.9% of the
    histories' total); the run's tally does.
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
    sm = _smooth_windows(m, n, t, y, ok, area, SMOOTH_COUNT, SMOOTH_HALF_WIDTH)
    out[1:-1] = _conserve_runs(m, sm, ok & (n < SMOOTH_COUNT))
    return out


def _conserve_runs(raw: np.ndarray, smoothed: np.ndarray, thin: np.ndarray) -> np.ndarray:
    """``smoothed`` with each run of consecutive ``thin`` bins scaled to the run's ``raw`` total."""
    out = smoothed.copy()
    step = np.diff(np.concatenate([[0], thin.astype(np.int8), [0]]))
    for a, b in zip(np.nonzero(step == 1)[0], np.nonzero(step == -1)[0]):
        got = float(out[a:b].sum())
        if got > 0.0:
            out[a:b] *= float(raw[a:b].sum()) / got
    return out


@numba.njit(cache=True)
def _smooth_windows(m, n, t, y, ok, area, need, half_width):
    """The masses with each thin bin replaced by its window's weighted quadratic in log r (see :func:`_smooth`)."""
    B = m.size
    out = m.copy()
    cum = np.zeros(B + 1)
    for i in range(B):
        cum[i + 1] = cum[i] + (n[i] if ok[i] else 0.0)
    for i in range(B):
        if not ok[i] or n[i] >= need:
            continue
        lo, hi = i, i + 1
        for h in range(1, half_width + 1):
            lo, hi = max(i - h, 0), min(i + h + 1, B)
            if cum[hi] - cum[lo] >= need:
                break
        k = 0
        for j in range(lo, hi):
            if ok[j]:
                k += 1
        if k < 4:
            continue
        xs = np.empty(k)
        ys = np.empty(k)
        ws = np.empty(k)
        k = 0
        for j in range(lo, hi):
            if ok[j]:
                xs[k] = t[j] - t[i]
                ys[k] = y[j]
                ws[k] = n[j]
                k += 1
        v = _wls_value(xs, ys, ws, 2)
        if np.isfinite(v):
            out[i] = math.exp(v) * area[i]
    return out


def _bins_to_values(mass: np.ndarray, edges: np.ndarray, r: np.ndarray, count: np.ndarray | None = None,
                    fill_gaps: bool = False) -> np.ndarray:  # fmt: skip
    """Density per unit area (mm^-2) at radii r from the masses of the radial bins (B,), smoothed by their counts.

    ``fill_gaps``: interpolate across empty bins inside the profile instead of through ln 0."""
    from .exact import _bins_to_points, _interp_log, _low_slope

    dln = math.log(edges[2] / edges[1])
    if count is not None:
        mass = _smooth(mass, count, edges)
    t, y = _bins_to_points(mass[None, :], edges, dln)
    y = y[0]
    # interpolate across an empty bin inside the profile (near the beam, where a bin can hold no exit) rather than
    # through ln 0; below the first and beyond the last held bin the profile is extended as before
    held = np.nonzero(np.isfinite(y))[0]
    if fill_gaps and held.size >= 2:
        inner = np.zeros(y.size, bool)
        inner[held[0]:held[-1] + 1] = True
        gap = inner & ~np.isfinite(y)
        if np.any(gap):
            y = y.copy()
            y[gap] = np.interp(t[gap], t[held], y[held])
    low = float(np.clip(_low_slope(t, y), -1.5, 0.0))
    if count is not None and count[0] >= CORE_COUNT and mass[0] > 0 and np.isfinite(y[0]):
        low = _core_slope(float(mass[0]), float(y[0]), float(t[0]), float(edges[1]))
    lr = np.log(np.maximum(r, 1e-3 * edges[1]))
    out = np.exp(_interp_log(t, y, lr, low))
    return np.where(np.isfinite(out), out, 0.0)


#: effective exits inside the first radial edge from which the profile's power law below the first log bin is
#: the one that holds their mass (:func:`_core_slope`; 10 exits: a 30% error on a core that holds ~1e-4 of the
#: light on most stacks, 1-2% on thin slabs, where continuing the first bins' slope was 60% off); fewer, and it
#: continues that slope
CORE_COUNT = 10.0


def _core_slope(m0: float, y0: float, t0: float, r_lo: float) -> float:
    """The slope s of the power law exp(y0) (r / r0)^s (r0 = exp(t0), the first log bin's centre) that carries
    the mass m0 tallied inside r_lo: 2 pi exp(y0) r0^2 u^(s+2) / (s+2) = m0 with u = r_lo / r0, s in [-1.9, 4].

    Continuing the first bins' slope instead put 2-3x the tallied mass there on a thin slab, where that core
    holds 2% of the light (the slope of the r^-1 rise towards the entry point flattens inside r_lo).
    """
    ln_u = math.log(r_lo) - t0
    target = math.log(m0 / (2.0 * math.pi)) - y0 - 2.0 * t0  # ln(u^p / p), decreasing in p = s + 2 (u < 1)
    lo, hi = 0.1, 6.0
    if lo * ln_u - math.log(lo) <= target:
        return lo - 2.0
    if hi * ln_u - math.log(hi) >= target:
        return hi - 2.0
    # u^p / p = e^target with L = -ln u: p L e^(p L) = L e^(-target), so p = W(L e^(-target)) / L
    from scipy.special import lambertw

    return float(lambertw(-ln_u * math.exp(-target)).real) / -ln_u - 2.0


def profiles(stack: LayerStack, r_mm: np.ndarray, *, what: str, view_deg: float = 0.0, cone_deg: float = 0.0,
             n_photons: int = DEFAULT_PACKETS, seed: int = 0, progress=None) -> np.ndarray:  # fmt: skip
    """The Monte Carlo part of a stack's profile at radii r_mm, (3, n).

    ``what``: "R" (flux per unit entering power), "T" (the bottom face's, same
    units) or "Q" (pi L / P_incident towards a camera at ``view_deg``, or
    averaged over the cone [0, cone_deg]).  Single scattering of the top layer
    straight out of the top face is *not* included (:mod:`layerlux.profiles.model` adds the closed forms
    of :mod:`layerlux.profiles.exact` with ``depth_mm`` the top layer's thickness).
    """
    stack = as_stack(stack)
    r = np.asarray(r_mm, float)
    out = np.zeros((3, r.size))
    windows = [camera_window(view_deg, cone_deg)] if what == "Q" else []
    for c, (h, top, bot, _, _, _) in enumerate(_channel_tallies(stack, n_photons, seed, progress, windows)):
        n_top, n_bot = h.count_top0, h.count_bot0
        if what == "Q":
            # a bin the run left (nearly) empty stays empty: exits moved by a rescaled thickness pass a share of
            # their weight into it that grows from zero, and a log profile that gained a point at ln(that share)
            # would jump (what a fit's derivatives see; the flux profiles R and T keep every bin, as the renderer's
            # stored references were made)
            top = np.where(n_top[:, None] >= MIN_BIN_COUNT, top, 0.0)
        if what == "T":
            out[c] = _bins_to_values(bot, h.r_edges_mm, r, n_bot) / h.w_launch
        elif what == "R":
            out[c] = _bins_to_values(top[:, 0], h.r_edges_mm, r, n_top) / h.w_launch
        else:
            lo, hi, n_min = windows[0]
            if n_min == NORMAL_RECORDS or h.cone_records(windows[0]) is not None:
                # the records carry L in air (a cone's: L at a direction drawn from it with the weight cos
                # dOmega, so their mean is its average); their sum per bin over its area, times pi, is Q
                projected = np.where(h.window_presence(windows[0]), top[:, N_MOMENTS], 0.0) * math.pi
            else:
                # pi L averaged over the window with the weight cos(theta) dOmega: mass / (area pi (sin^2 hi -
                # sin^2 lo)) x pi
                projected = np.where(h.window_presence(windows[0]), top[:, N_MOMENTS], 0.0) / (hi * hi - lo * lo)
            out[c] = _bins_to_values(_smoothed_factor(top, None, n_top, projected), h.r_edges_mm, r, n_top,
                                     fill_gaps=True)  # fmt: skip
    return out


#: half-width (degrees, in air) of the exit directions tallied for a camera at one view angle
VIEW_WINDOW_DEG = 12.0
#: camera_window's n_min for "every scattered exit but the direct singles"
NO_DIRECT = 0
#: camera_window's n_min for the camera on the normal: not a window of exits but the collision estimator's records
#: (:attr:`Histories.normal`)
NORMAL_RECORDS = -1


def _cone_deg(window) -> float | None:
    """The half-angle (degrees) of a window that is a camera's cone about the normal, (mu_lo, 1, 1) as
    :func:`camera_window` gives it; None for any other window."""
    if len(window) < 3 or window[1] != 1.0 or int(window[2]) != 1:
        return None
    return math.degrees(math.acos(float(window[0])))


def camera_window(view_deg: float, cone_deg: float = 0.0) -> tuple[float, float, int]:
    """The exit cosines (in air) tallied for a camera: the cone [0, cone_deg] or view_deg +- VIEW_WINDOW_DEG, and
    which scattered exits it holds: 1 (all) for a cone, :data:`NO_DIRECT` (all but the direct singles of every
    layer, :mod:`layerlux.profiles.layered_single`) for an oblique camera; for the camera on the normal
    :data:`NORMAL_RECORDS`: no window, the collision estimator's records (:attr:`Histories.normal`).

    On the normal a window of exits was the noisiest estimate (the cone [0, 20] degrees holds 12% of the exits,
    and it had to be that wide: on five half-spaces split into a coat over themselves, 3 seeds of 3e5 packets,
    median 2.1%, 95th percentile 8.0% against the tables).  The collision estimator scores the radiance every
    event after the first sends straight up and out, exactly on the normal (the events on the beam's axis, its
    first, leave towards the normal only from r = 0 and are the closed forms' part).

    The radiance towards the camera is the exits' mass in that window (no
    angular model): rebuilding it from the four moments (measured with their
    least-squares cubic in mu_o) is biased where the angular shape is peaked, near the beam (on a
    0.3 mm coat over a base, against direct counts of 3e6 histories in the
    15-degree cone: -10% at 0.1 mean free paths, +4 to +6% at 0.4-0.8, from the
    same histories, so not noise).  The window's own bias, a radiance that
    bends within +- 12 degrees, is second order.
    """
    if cone_deg > 0:
        return math.cos(math.radians(cone_deg)), 1.0, 1
    if view_deg == 0:
        return 1.0, 1.0, NORMAL_RECORDS
    lo = math.radians(min(view_deg + VIEW_WINDOW_DEG, 89.9))
    hi = math.radians(max(view_deg - VIEW_WINDOW_DEG, 0.0))
    # the direct singles of every layer are a line in r per exit direction, which a window +- 12 degrees wide
    # smears over (view 30, a half-space split into a 1 mm coat over itself: up to 20% off where the base's
    # singles begin); they are closed form (layered_single), the window keeps the rest
    return math.cos(lo), math.cos(hi), NO_DIRECT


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
