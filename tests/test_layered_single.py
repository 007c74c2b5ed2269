"""The deeper layers' single scattering in closed form: an analytic identity, the Monte Carlo's own direct singles."""

import math

import numpy as np
import pytest

from layerlux.profiles import Layer, LayerStack, exact, layered_mc, layered_single
from layerlux.profiles.model import radiance, radiance_peak


def _split(layer: Layer, *depths: float) -> LayerStack:
    return LayerStack([layer.replace(thickness=d) for d in depths] + [layer])


@pytest.mark.parametrize("view", [20.0, 45.0, 70.0])
def test_a_split_half_space_sums_to_its_closed_form(view):
    # the top layer's closed form (events above its bottom face) plus every deeper layer's is the half-space's
    # single scattering (an identity: the attenuation and the exit line are continuous across index-matched faces)
    layer = Layer([0.02, 0.1, 0.5], [1.0, 1.5, 0.7], 1.4, math.inf, g=0.5)
    r = np.geomspace(1e-3, 20.0, 400)
    whole = exact.single(layer.sigma_a, layer.sigma_s_prime, 1.4, 0.5, r, view)
    for depths in ((0.05,), (0.3, 0.7), (1.0, 0.2, 0.4)):
        stack = _split(layer, *depths)
        top = np.stack([exact.single(float(a), float(b), 1.4, 0.5, r, view, 0.0, depths[0])
                        for a, b in zip(layer.sigma_a, layer.sigma_s_prime)])  # fmt: skip
        np.testing.assert_allclose(top + layered_single.radiance(stack, r, view), whole, rtol=1e-12)
    # on the normal all of it is the peak at r = 0
    stack = _split(layer, 0.3, 0.5)
    pairs = [(float(a), float(b)) for a, b in zip(layer.sigma_a, layer.sigma_s_prime)]
    top = np.array([exact.peak(a, b, 1.4, 0.5, 0.0, 0.3) for a, b in pairs])
    want = np.array([exact.peak(a, b, 1.4, 0.5, 0.0) for a, b in pairs])
    np.testing.assert_allclose(top + layered_single.peak(stack), want, rtol=1e-13)
    assert not layered_single.radiance(LayerStack((layer,)), r, view).any()
    assert not layered_single.radiance(stack, r, 0.0).any()


def test_the_monte_carlos_direct_singles_follow_the_closed_form():
    # a coat of index 1.3 over a base of 1.55 (the faces refract and reflect): the histories' once-scattered
    # base exits that went straight down and out (the direct flag) in a 25-35 degree window, against the closed
    # form averaged over the same window: their mass and their mass-weighted mean radius within 6% (2e6 packets,
    # ~3000 such exits: 2% noise, 3 sigma; 6e6 packets measured 0.6% on the mass, every radial bin within its
    # noise); and the flag marks the once-scattered exits with no extra path, nothing else
    coat = Layer(0.1, 1.0, 1.3, 0.15, g=0.6)
    base = Layer(0.05, 1.0, 1.55, math.inf, g=0.3)
    stack = LayerStack((coat, base))
    h = layered_mc.simulate_histories(stack, 0, n_photons=2_000_000, seed=5)
    lo, hi = math.cos(math.radians(35.0)), math.cos(math.radians(25.0))
    sel = h.direct & (h.n[:, 1] == 1) & (h.side == 0) & (h.mu >= lo) & (h.mu <= hi)
    assert sel.sum() > 2000
    x, w = np.polynomial.legendre.leggauss(8)
    s0, s1 = math.sin(math.radians(25.0)) ** 2, math.sin(math.radians(35.0)) ** 2
    r = np.concatenate([np.geomspace(1e-4, 0.2, 2000), np.linspace(0.2, 20.0, 8000)[1:]])
    mass = moment = 0.0
    for xi, wi in zip(x, w):
        view = math.degrees(math.asin(math.sqrt(s0 + 0.5 * (xi + 1.0) * (s1 - s0))))
        q = layered_single.radiance(stack, r, view)[0] * 0.5 * wi * (s1 - s0) * 2.0 * np.pi * r
        mass += np.trapezoid(q, r)
        moment += np.trapezoid(q * r, r)
    mc_mass = h.w0[sel].sum() / h.n_photons
    assert mc_mass == pytest.approx(mass, rel=0.06)
    mc_mean = float((h.w0[sel] * h.r_mm[sel]).sum() / h.w0[sel].sum())
    assert mc_mean == pytest.approx(moment / mass, rel=0.06)
    one = (h.side == 0) & (h.n.sum(axis=1) == 1)
    assert h.direct[one].mean() > 0.99 and not h.direct[~one].any()


def test_an_oblique_camera_on_a_split_half_space_matches_the_tables_where_the_base_begins():
    # the window of +-12 degrees smeared the base's direct singles over r: at view 30 a half-space split into a
    # 1 mm coat over itself read up to 20% off the tables where they begin (r = d tan theta_i = 0.4 mm); now
    # closed form. 8%: 3e5 packets' noise in a band mean (about 3%) and the tables' 2%
    base = Layer(0.3, 1.0, 1.5, math.inf)
    split = LayerStack((base.replace(thickness=1.0), base))
    r = np.geomspace(0.3, 0.6, 10)
    layered_mc.CACHE.clear()
    q_split = radiance(split, r, view_deg=30.0, model="exact", seed=4)[0]
    ratio = q_split / radiance(LayerStack((base,)), r, view_deg=30.0, model="exact")[0]
    assert np.abs(ratio - 1.0).max() < 0.08, ratio
    # and on the normal the base's singles are in the peak
    peak = radiance_peak(split, model="exact")
    np.testing.assert_allclose(peak, radiance_peak(LayerStack((base,)), model="exact"), rtol=1e-12)
