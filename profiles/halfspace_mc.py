"""Monte Carlo tables of a half-space without absorption, for every albedo at once.

Units: optical.  The simulation has extinction sigma_t = 1 (lengths in mean
free paths 1 / sigma_t); the table's radial coordinate is the reduced radius
x = rho (1 - g), rho = r sigma_t, so that x is in transport mean free paths of
the conservative medium.  Arrays are float64 while tallying.

What is simulated (per Henyey-Greenstein g)
-------------------------------------------
A pencil beam enters a half-space at normal incidence at the origin (the
Fresnel loss of the entry is a factor applied later, so the table is per
*entering* packet).  Free paths are exponential, scattering is HG, and
nothing is absorbed.  Absorption is put back afterwards: a history with n
scattering events carries weight a^n for single-scattering albedo a, so a
table binned in n gives every albedo by a sum (the scaling and reweighting
used for tissue optics by Kienle & Patterson 1996 and by Martinelli et al.
2007).

All refractive indices of a node list are followed by *one* set of walks:
the boundary always reflects the packet, and index k carries its own weight
W_k, the probability that the packet is still inside for that index.  At a
boundary hit with internal cosine mu_i each index scores W_k (1 - F_k(mu_i))
at the hit's (x, n, exit direction in air) and keeps W_k F_k(mu_i) -- the
expected value of MCML's all-or-none rule, so every index gets an unbiased
estimate from the same walks, with no Fresnel coin flips.

Tallies
-------
``H[k, i, j, m]``: for index k, radial bin i, scattering-count bin j, the
sum of exit weights times mu_o^m (mu_o the exit cosine in air, m = 0 .. M-1):
raw angular moments from which the exit radiance is rebuilt as a
polynomial in mu_o (:mod:`layerlux.profiles.exact`).  Exits after exactly one
scattering are not binned: single scattering is computed in closed form
(it is kept as a total in ``single`` for a check).

Radial bins: bin 0 is [0, x_lo), then log bins of ``dln_x`` up to x_hi, and
the last bin everything beyond.  Count bins: one per n for n = 2 .. 16, then
bins growing by 2^(1/6).

Walks end at n_max = ``n_max_transport / (1 - g)`` events; what each index
still holds then is ``truncated[k]``, the mass of the histories longer than
n_max.  For n >> 1 a history's return is a diffusion first passage: its
count density falls as n^(-3/2), its lateral spread is Gaussian with a
variance proportional to n and its exit direction no longer depends on n.
``rho2`` (sum of w rho^2 per count bin) measures the spread; the evaluator
closes the table beyond n_max with that asymptotic form (see
:mod:`layerlux.profiles.exact`).

References
----------
A. Kienle, M. S. Patterson, "Determination of the optical properties of
turbid media from a single Monte Carlo simulation", Phys. Med. Biol. 41,
2221 (1996).
M. Martinelli et al., on the scaling of Monte Carlo simulations (2007).
L. Wang, S. L. Jacques, L. Zheng, MCML, Comput. Methods Programs Biomed. 47,
131 (1995) (the propagation rules).
"""

from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np

from .montecarlo import _fresnel, hg_scatter

__all__ = ["TableGrid", "HalfspaceRun", "simulate_halfspace", "count_bins", "write_table", "load_run", "combine_runs"]

#: one count bin per n up to this, then geometric bins
_N_EXACT = 16
#: geometric count bins per octave above _N_EXACT
_N_PER_OCTAVE = 6
#: photons per batch (fixed, so a seed and a photon count give the same streams)
_BATCH = 8192
#: events deeper than this (mean free paths) send nothing worth scoring towards the normal (exp(-40) = 4e-18)
UP_TAU_MAX = 40.0


def count_bins(n_max: int) -> np.ndarray:
    """Edges of the scattering-count bins: bin j holds lo[j] <= n < lo[j + 1]; (nb + 1,) int.

    n = 2 .. 16 one bin each, then edges growing by 2^(1/6), the last edge n_max + 1.
    """
    edges = list(range(2, _N_EXACT + 1))
    e = float(_N_EXACT)
    while True:
        e *= 2.0 ** (1.0 / _N_PER_OCTAVE)
        v = int(round(e))
        if v > n_max:
            break
        if v > edges[-1]:
            edges.append(v)
    edges.append(n_max + 1)
    return np.array(edges, dtype=np.int64)


@dataclass(frozen=True)
class TableGrid:
    """The bins of a table.

    x_lo, x_hi : reduced radius (transport mean free paths) of the log bins' span
    per_decade : log bins per decade of x
    n_moments : angular moments mu_o^0 .. mu_o^(M-1)
    n_max_transport : histories are cut at n_max_transport / (1 - g) events
    """

    x_lo: float = 3e-3
    x_hi: float = 300.0
    per_decade: int = 24
    n_moments: int = 6
    n_max_transport: int = 2048

    @property
    def dln_x(self) -> float:
        return math.log(10.0) / self.per_decade

    @property
    def n_log(self) -> int:
        return int(round(math.log(self.x_hi / self.x_lo) / self.dln_x))

    @property
    def x_edges(self) -> np.ndarray:
        """(n_x + 1,) edges: 0, x_lo, ..., x_hi, inf."""
        logs = self.x_lo * np.exp(self.dln_x * np.arange(self.n_log + 1))
        return np.concatenate([[0.0], logs, [np.inf]])

    @property
    def n_x(self) -> int:
        return self.n_log + 2

    def n_max(self, g: float) -> int:
        return int(round(self.n_max_transport / (1.0 - g)))


@numba.njit(cache=True)
def _x_bin(xr, ln_x_lo, dln_x, nx):
    """The radial bin of reduced radius xr: 0 for [0, x_lo), then the log bins, the last for everything beyond."""
    if xr <= 0.0:
        return 0
    ix = int(math.floor((math.log(xr) - ln_x_lo) / dln_x)) + 1
    return min(max(ix, 0), nx - 1)


@numba.njit(cache=True)
def _walks(rng, n_packets, g, etas, n_max, nbin_of, ln_x_lo, dln_x, n_log, one_minus_g, n_mom,
           H, rho2, single, truncated, counters, mu_in, U, up_t):  # fmt: skip
    """Follow n_packets conservative walks and add to the tallies (see the module notes).

    ``mu_in``: the cosine of the entering (refracted) direction from the inward normal.  ``U`` (n_eta, n_x,
    n_bins): the collision estimator of the radiance leaving along the normal, scored at every event after the
    first, W_k p_HG(up) exp(-z) up_t[k] (up_t: the normal Fresnel transmittance over eta^2); an empty ``U``
    (first axis 0) scores nothing.
    """
    up = U.shape[0] > 0
    ne = etas.shape[0]
    W = np.empty(ne)
    nx = n_log + 2
    for _ in range(n_packets):
        x = 0.0
        y = 0.0
        z = 0.0
        ux = math.sqrt(max(1.0 - mu_in * mu_in, 0.0))
        uy = 0.0
        uz = mu_in
        for k in range(ne):
            W[k] = 1.0
        n = 0
        tau = -math.log(1.0 - rng.random())
        while True:
            if uz < 0.0 and tau >= -z / uz:
                # the flight reaches the surface: every index scores its transmitted share
                d = -z / uz
                x += ux * d
                y += uy * d
                z = 0.0
                tau -= d
                mu_i = -uz
                rho = math.sqrt(x * x + y * y)
                ix = _x_bin(rho * one_minus_g, ln_x_lo, dln_x, nx)
                wmax = 0.0
                counters[1] += 1
                for k in range(ne):
                    wk = W[k]
                    if wk <= 0.0:
                        continue
                    if etas[k] == 1.0:
                        refl = 0.0
                        mu_o = mu_i
                    else:
                        refl, mu_o = _fresnel(etas[k], 1.0, mu_i)  # out into air
                    t = wk * (1.0 - refl)
                    if t > 0.0:
                        if n == 1:
                            single[k] += t
                        else:
                            j = nbin_of[n]
                            m = t
                            for q in range(n_mom):
                                H[k, ix, j, q] += m
                                m *= mu_o
                            rho2[k, j] += t * rho * rho
                    wk *= refl
                    W[k] = wk
                    if wk > wmax:
                        wmax = wk
                uz = -uz
                if wmax < 1e-4:
                    # roulette on the common walk: the weights of every index scale together
                    if wmax <= 0.0 or rng.random() >= 0.1:
                        break
                    for k in range(ne):
                        W[k] *= 10.0
                continue
            x += ux * tau
            y += uy * tau
            z += uz * tau
            n += 1
            counters[0] += 1
            if n > n_max:
                for k in range(ne):
                    truncated[k] += W[k]
                break
            if up and n >= 2 and z < UP_TAU_MAX:
                den = 1.0 + g * g + 2.0 * g * uz  # cos(incoming, up) = -uz
                v = (1.0 - g * g) / (4.0 * math.pi * den * math.sqrt(den)) * math.exp(-z)
                iu = _x_bin(math.sqrt(x * x + y * y) * one_minus_g, ln_x_lo, dln_x, nx)
                ju = nbin_of[n]
                for k in range(ne):
                    U[k, iu, ju] += W[k] * v * up_t[k]
            xi = rng.random()
            ux, uy, uz = hg_scatter(ux, uy, uz, g, xi, 2.0 * math.pi * rng.random())
            tau = -math.log(1.0 - rng.random())


@dataclass(frozen=True)
class HalfspaceRun:
    """Tallies of :func:`simulate_halfspace` for one g, normalised per entering packet.

    H : (n_eta, n_x, n_bins, M) exit weight x mu_o^m per packet (not per area)
    U : (n_eta, n_x, n_bins) the collision estimator's radiance in air along the normal, summed over each bin
        (L x area per packet), or None for runs made without it
    H_groups_m0 : (G, n_eta, n_x, n_bins) the m = 0 tally of G independent groups (noise)
    rho2 : (n_eta, n_bins) sum of w rho^2 per packet (rho in mean free paths 1/sigma_t)
    single : (n_eta,) exits after exactly one scattering, per packet
    truncated : (n_eta,) weight still inside at n_max, per packet
    """

    g: float
    etas: np.ndarray
    grid: TableGrid
    n_edges: np.ndarray
    H: np.ndarray
    H_groups_m0: np.ndarray
    rho2: np.ndarray
    single: np.ndarray
    truncated: np.ndarray
    n_packets: int
    seed: int
    events: int
    elapsed_s: float
    U: np.ndarray | None = None


def simulate_halfspace(g: float, etas, n_packets: int, *, grid: TableGrid = TableGrid(), seed: int = 0,
                       groups: int = 8, progress: Callable[[float], object] | None = None,
                       mu_in: float = 1.0, normal: bool = True) -> HalfspaceRun:  # fmt: skip
    """Run the conservative half-space walks for one g and every index in ``etas``.

    ``mu_in`` (0, 1]: the entering beam's cosine inside the medium (1: normal
    incidence, the table of :mod:`layerlux.profiles.exact`; less: the oblique
    beams of :mod:`layerlux.profiles.incidence`, whose radial tallies are then
    not radially symmetric and are only ever summed).

    ``groups`` independent groups of batches are kept apart for the m = 0
    tally, so that the noise of anything derived from it can be estimated
    from their spread.  ``normal``: also score the collision estimator of the
    radiance along the normal (``U``; at normal incidence only, about 1.5x the
    time).  Batch b draws from
    ``default_rng(SeedSequence(seed, spawn_key=(round(1000 g), b)))``.
    """
    etas = np.asarray(etas, dtype=float)
    if etas.ndim != 1 or etas.size < 1 or np.any(etas < 1.0):
        raise ValueError(f"etas must be a 1-D list of indices >= 1, got {etas!r}")
    if not (0.0 <= g < 1.0):
        raise ValueError(f"g must be in [0, 1), got {g!r}")
    if not (0.0 < mu_in <= 1.0):
        raise ValueError(f"mu_in must be a cosine in (0, 1], got {mu_in!r}")
    n_max = grid.n_max(g)
    edges = count_bins(n_max)
    nbin_of = np.zeros(n_max + 1, dtype=np.int64)
    for j in range(edges.size - 1):
        nbin_of[edges[j] : edges[j + 1]] = j
    nb = edges.size - 1
    ne = etas.size
    shape = (ne, grid.n_x, nb, grid.n_moments)
    H = np.zeros(shape)
    Hg = np.zeros((groups, ne, grid.n_x, nb))
    rho2 = np.zeros((ne, nb))
    single = np.zeros(ne)
    trunc = np.zeros(ne)
    counters = np.zeros(2, dtype=np.int64)
    score_up = normal and mu_in == 1.0
    U = np.zeros((ne, grid.n_x, nb) if score_up else (0, 1, 1))
    up_t = (1.0 - ((etas - 1.0) / (etas + 1.0)) ** 2) / etas**2
    n_batches = -(-n_packets // _BATCH)
    t0 = time.perf_counter()
    Hb = np.zeros(shape)
    for b in range(n_batches):
        n_b = min(_BATCH, n_packets - b * _BATCH)
        key = (int(round(1000 * g)), b) if mu_in == 1.0 else (int(round(1000 * g)), b, int(round(1e6 * mu_in)))
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
        Hb[...] = 0.0
        _walks(rng, n_b, float(g), etas, n_max, nbin_of, math.log(grid.x_lo), grid.dln_x, grid.n_log,
               1.0 - g, grid.n_moments, Hb, rho2, single, trunc, counters, float(mu_in), U, up_t)  # fmt: skip
        H += Hb
        Hg[b % groups] += Hb[..., 0]
        if progress is not None:
            progress((b + 1) / n_batches)
    elapsed = time.perf_counter() - t0
    n = float(n_packets)
    per_group = np.array([sum(min(_BATCH, n_packets - b * _BATCH) for b in range(i, n_batches, groups))
                          for i in range(groups)], dtype=float)  # fmt: skip
    Hg = Hg / np.maximum(per_group, 1.0)[:, None, None, None]
    return HalfspaceRun(g=float(g), etas=etas, grid=grid, n_edges=edges, H=H / n, H_groups_m0=Hg, rho2=rho2 / n,
                        single=single / n, truncated=trunc / n, n_packets=int(n_packets), seed=int(seed),
                        events=int(counters[0]), elapsed_s=elapsed, U=U / n if score_up else None)  # fmt: skip


def combine_runs(runs: list[HalfspaceRun]) -> HalfspaceRun:
    """Pool independent runs of one g (the same indices and grid): tallies averaged with their packet counts."""
    r0 = runs[0]
    for r in runs[1:]:
        if r.g != r0.g or not np.array_equal(r.etas, r0.etas) or r.grid != r0.grid:
            raise ValueError("runs to combine must share g, the index nodes and the grid")
        if r.seed == r0.seed:
            raise ValueError(f"runs to combine must have different seeds (both {r.seed}): their packets would repeat")
    n = np.array([r.n_packets for r in runs], float)
    w = n / n.sum()

    def avg(name):
        return sum(wi * getattr(r, name) for wi, r in zip(w, runs))

    return HalfspaceRun(g=r0.g, etas=r0.etas, grid=r0.grid, n_edges=r0.n_edges, H=avg("H"),
                        H_groups_m0=np.concatenate([r.H_groups_m0 for r in runs]), rho2=avg("rho2"),
                        single=avg("single"), truncated=avg("truncated"), n_packets=int(n.sum()),
                        seed=r0.seed, events=sum(r.events for r in runs),
                        elapsed_s=sum(r.elapsed_s for r in runs),
                        U=avg("U") if all(r.U is not None for r in runs) else None)  # fmt: skip


def _quantise(a: np.ndarray, bits: int = 12) -> np.ndarray:
    """float32 with the lowest ``bits`` mantissa bits cleared (relative precision 2^-(23 - bits)), so zlib packs it."""
    f = np.ascontiguousarray(a, dtype=np.float32)
    i = f.view(np.uint32) & np.uint32(0xFFFFFFFF ^ ((1 << bits) - 1))
    return i.view(np.float32)


def write_table(runs: list[HalfspaceRun], path, *, made_by: str = "layerlux.profiles.halfspace_mc.write_table",
                seeds: dict | None = None, normal_runs: dict | None = None) -> None:  # fmt: skip
    """Pack runs (one per g, the same index nodes and grid) into a ``layerlux.halfspace-table/1`` .npz.

    Arrays only (no pickles): H (and U, where every run has it) quantised to
    float32 with 11 mantissa bits (relative precision 5e-4, far below the
    tables' noise), the count-bin edges padded with -1, and a JSON provenance
    record.  ``normal_runs``: per g, the provenance row of the runs that U
    came from where they are not the runs of H (packets, seeds, events,
    elapsed_s).
    """
    runs = sorted(runs, key=lambda r: r.g)
    seeds = seeds or {}
    gs = np.array([r.g for r in runs])
    nb_max = max(r.n_edges.size for r in runs)
    ne, nx, _, nm = runs[0].H.shape
    H = np.zeros((gs.size, ne, nx, nb_max - 1, nm), np.float32)
    edges = np.full((gs.size, nb_max), -1, np.int64)
    rho2 = np.zeros((gs.size, ne, nb_max - 1))
    with_u = all(r.U is not None for r in runs)
    U = np.zeros((gs.size, ne, nx, nb_max - 1), np.float32)
    for i, r in enumerate(runs):
        nb = r.n_edges.size - 1
        H[i, :, :, :nb] = _quantise(r.H)
        if with_u:
            U[i, :, :, :nb] = _quantise(r.U)
        edges[i, : nb + 1] = r.n_edges
        rho2[i, :, :nb] = r.rho2
    grid = runs[0].grid
    prov = {
        "made_by": made_by,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "per_g": [{"g": r.g, "packets": r.n_packets, "seeds": list(seeds.get(r.g, [r.seed])), "events": r.events,
                   "elapsed_s": round(r.elapsed_s, 1)}
                  | ({"normal": (normal_runs or {})[r.g]} if r.g in (normal_runs or {}) else {})
                  for r in runs],  # fmt: skip
        "units": "H: exit weight x mu_o^m per entering packet, summed over each (x, n) bin (not per area); "
        "U: the collision estimator's radiance in air along the normal (L x area) per entering packet, summed "
        "over each (x, n) bin; x = r sigma_t (1 - g), transport mean free paths of the conservative medium",
    }
    arrays = dict(format="layerlux.halfspace-table/1", g=gs, etas=runs[0].etas, n_edges=edges, H=H, rho2=rho2,
                  single=np.stack([r.single for r in runs]), truncated=np.stack([r.truncated for r in runs]),
                  x_lo=grid.x_lo, x_hi=grid.x_hi, per_decade=grid.per_decade, n_max_transport=grid.n_max_transport,
                  provenance=json.dumps(prov))  # fmt: skip
    if with_u:
        arrays["U"] = U
    np.savez_compressed(path, **arrays)


def runs_of_table(path) -> tuple[list[HalfspaceRun], dict]:
    """The g nodes of a table file written by :func:`write_table`, as runs again (so that a table can gain
    nodes without re-simulating the ones it has), and the file's provenance.

    H comes back as stored (quantised float32 values, which :func:`write_table`
    quantises to the same again); the groups' m = 0 tallies are not in a
    table, so ``H_groups_m0`` is empty.
    """
    from .exact import TABLE_FORMAT, unpack_g_node

    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if str(d.get("format")) != TABLE_FORMAT:
        raise ValueError(f"{path} is not a {TABLE_FORMAT} file")
    prov = json.loads(str(d["provenance"]))
    per_g = {float(row["g"]): row for row in prov.get("per_g", [])}
    grid = TableGrid(float(d["x_lo"]), float(d["x_hi"]), int(d["per_decade"]), int(d["H"].shape[-1]),
                     int(d["n_max_transport"]))  # fmt: skip
    runs = []
    for i, g in enumerate(d["g"].astype(float)):
        e, nb, H, _, _ = unpack_g_node(d, i)
        U = d["U"][i, ..., :nb].astype(np.float64) if "U" in d else None
        row = per_g.get(float(g), {})
        runs.append(HalfspaceRun(g=float(g), etas=d["etas"], grid=grid, n_edges=e, H=H,
                                 H_groups_m0=np.zeros((0,) + d["H"].shape[1:3] + (nb,), np.float32),
                                 rho2=d["rho2"][i, :, :nb], single=d["single"][i], truncated=d["truncated"][i],
                                 n_packets=int(row.get("packets", 0)), seed=int(row.get("seeds", [0])[0]),
                                 events=int(row.get("events", 0)), elapsed_s=float(row.get("elapsed_s", 0.0)),
                                 U=U))  # fmt: skip
    return runs, prov


def load_run(path) -> HalfspaceRun:
    """A run saved by ``scripts/make_halfspace_tables.py run`` (arrays only)."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    grid = TableGrid(float(d["x_lo"]), float(d["x_hi"]), int(d["per_decade"]), int(d["n_moments"]),
                     int(d["n_max_transport"]))  # fmt: skip
    return HalfspaceRun(g=float(d["g"]), etas=d["etas"], grid=grid, n_edges=d["n_edges"], H=d["H"],
                        H_groups_m0=d["H_groups_m0"], rho2=d["rho2"], single=d["single"], truncated=d["truncated"],
                        n_packets=int(d["n_packets"]), seed=int(d["seed"]), events=int(d["events"]),
                        elapsed_s=float(d["elapsed_s"]), U=d["U"] if "U" in d else None)  # fmt: skip
