"""The measured error of the fast (diffusion) model against the exact one: what ``model="auto"`` chooses by.

``model="auto"`` takes the cheapest model whose measured error is within
``tolerance`` (:data:`layerlux.profiles.model.DEFAULT_TOLERANCE`, 2%).  For a
half-space the measurement is a map, shipped as package data
(``diffusion_error_map.json``, made by ``scripts/make_diffusion_error_map.py``):
for each (eta, reduced albedo a', g) on its grid, diffusion's radiance (the
Kienle-Patterson exitance, :mod:`layerlux.profiles.diffusion_radiance`)
against the exact tables' (:mod:`layerlux.profiles.exact`), Q at view 0 on
radii 0.05-30 transport mean free paths where the exact Q is within 10^4 of
its value at 0.05 mfp (where a measurement sees light), as the median
|Q_diffusion / Q_exact - 1| of each band 0.05-0.5 / 0.5-2 / 2-10 / 10-30 mfp,
and of those the largest: the error a user fitting or rendering the whole
profile would meet.  The exact tables are themselves within about 2% of
radiative transfer (benchmarks/reports/exact), so entries below a few percent
would not be resolved; none is: the map's smallest entry is about 40% (high
albedo), its largest 3000% (a' = 0.05).

Between its nodes the map is interpolated linearly in eta, g and
log(1 - a'), and held at its ends (a' beyond 0.9999 or below 0.05, where its
values are flat or largest).  Stacks of several layers have no map: the layered
benchmark (benchmarks/reports/exact/layered.md) measures diffusion 12-78% off
in Q medians, so "auto" keeps the Monte Carlo for them at any tolerance below
that; see :func:`layerlux.profiles.model.models_used`.
"""

from __future__ import annotations

import json
import math
import time
from functools import lru_cache
from importlib import resources

import numpy as np

__all__ = ["ETAS", "ALBEDOS", "GS", "measure", "make_map", "half_space_error", "smallest_error"]

#: the map's nodes: index, reduced albedo a' = sigma_s' / (sigma_a + sigma_s'), anisotropy
ETAS = (1.0, 1.2, 1.4, 1.6, 1.8, 2.0)
ALBEDOS = (0.05, 0.2, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999, 0.9999)
GS = (0.0, 0.5, 0.9)
#: radius bands (transport mean free paths) whose medians are compared; the radii sampled
BANDS = ((0.05, 0.5), (0.5, 2.0), (2.0, 10.0), (10.0, 30.0))
_U = np.geomspace(0.05, 30.0, 40)
FORMAT = "layerlux.diffusion-error-map/1"


def measure(eta: float, albedo_prime: float, g: float) -> float:
    """Diffusion's error against the exact model for one half-space: the largest band median (see above)."""
    from .layer import Layer, LayerStack
    from .model import radiance

    ssp = 1.0
    stack = LayerStack((Layer(ssp * (1.0 - albedo_prime) / albedo_prime, ssp, eta, math.inf, g=g),))
    qe = radiance(stack, _U, model="exact")[0]
    qd = radiance(stack, _U, model="diffusion")[0]
    seen = qe >= 1e-4 * qe[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.abs(qd / qe - 1.0)
    medians = [float(np.median(err[m])) for lo, hi in BANDS if (m := seen & (_U >= lo) & (_U < hi)).any()]
    return max(medians)


def make_map(progress=None) -> dict:
    """The whole map (a few seconds): what ``scripts/make_diffusion_error_map.py`` writes."""
    err = np.zeros((len(ETAS), len(ALBEDOS), len(GS)))
    for i, eta in enumerate(ETAS):
        for j, ap in enumerate(ALBEDOS):
            for k, g in enumerate(GS):
                err[i, j, k] = measure(eta, ap, g)
        if progress:
            progress((i + 1) / len(ETAS))
    from . import exact

    return {"format": FORMAT, "etas": list(ETAS), "albedos_prime": list(ALBEDOS), "g": list(GS),
            "bands_mfp": [list(b) for b in BANDS], "error": np.round(err, 6).tolist(),
            "quantity": "largest band median of |Q_diffusion / Q_exact - 1|, Q at view 0, radii 0.05-30 transport mfp "
                        "where the exact Q is within 1e4 of its value at 0.05 mfp",
            "made_by": "scripts/make_diffusion_error_map.py (layerlux.profiles.diffusion_error.make_map)",
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "exact_tables": exact.table().provenance.get("date")}  # fmt: skip


@lru_cache(maxsize=1)
def _map():
    with resources.files("layerlux.profiles.data").joinpath("diffusion_error_map.json").open() as f:
        d = json.load(f)
    if d.get("format") != FORMAT:
        raise ValueError(f"diffusion_error_map.json is not a {FORMAT} file")
    return (np.array(d["etas"]), np.log10(1.0 - np.array(d["albedos_prime"])), np.array(d["g"]),
            np.array(d["error"]))  # fmt: skip


def smallest_error() -> float:
    """The map's smallest entry: below it no tolerance lets diffusion serve a half-space."""
    return float(_map()[3].min())


def _axis(nodes: np.ndarray, x: float) -> tuple[int, float]:
    """(lower node, weight of the upper) of a linear interpolation held at the ends; nodes ascending."""
    if x <= nodes[0]:
        return 0, 0.0
    if x >= nodes[-1]:
        return nodes.size - 2, 1.0
    i = int(np.searchsorted(nodes, x)) - 1
    return i, float((x - nodes[i]) / (nodes[i + 1] - nodes[i]))


def half_space_error(eta: float, albedo_prime, g: float) -> np.ndarray:
    """Diffusion's measured error (the map, interpolated) for a half-space, per reduced albedo: like ``albedo_prime``."""
    etas, lx, gs, err = _map()
    ie, we = _axis(etas, float(eta))
    ig, wg = _axis(gs, float(g))
    ap = np.atleast_1d(np.asarray(albedo_prime, float))
    out = np.empty(ap.shape)
    order = np.argsort(lx)  # log10(1 - a') falls with a': interpolate on ascending nodes
    for n, a in enumerate(ap):
        ia, wa = _axis(lx[order], math.log10(max(1.0 - a, 1e-300)))
        acc = 0.0
        for de, fe in ((0, 1.0 - we), (1, we)):
            for da, fa in ((0, 1.0 - wa), (1, wa)):
                for dg, fg in ((0, 1.0 - wg), (1, wg)):
                    acc += fe * fa * fg * err[ie + de, order[ia + da], ig + dg]
        out[n] = acc
    return out
