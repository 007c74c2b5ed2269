"""Stack-level profiles: adding against the slow reference, totals, shortcuts."""

import math
import warnings
from functools import partial

import numpy as np
import pytest

from layerlux.profiles import (
    Layer,
    LayerStack,
    dipole,
    effective_layers,
    energy_radius,
    multipole,
    preset_layer,
    reflectance,
    total_reflectance,
    total_transmittance,
    transmittance,
)
from layerlux.profiles import reference
from layerlux.profiles.fresnel import interface_etas

# these tests cover the diffusion path of the profiles core (the exact models have tests/test_exact.py and
# tests/test_layered_exact.py): a call that does not name a model asks for diffusion
reflectance = partial(reflectance, model="diffusion")
transmittance = partial(transmittance, model="diffusion")
total_reflectance = partial(total_reflectance, model="diffusion")
total_transmittance = partial(total_transmittance, model="diffusion")


def _r99(r, R):
    """Radius holding 99% of 2 pi int r R dr (per channel) on a linear grid."""
    E = np.cumsum(R * r, axis=1)
    return np.array([r[np.searchsorted(E[c], 0.99 * E[c, -1])] for c in range(R.shape[0])])


def _check_against_reference(stack, r, r_max, k_max, T_too=False):
    Rs, Ts = reference.stack_profiles(stack, r, r_max=r_max, k_max=k_max)
    for method in ("qfht",):
        R = reflectance(stack, r, method=method, layer_model="diffusion")
        r99 = _r99(r, Rs)
        for c in range(3):
            sel = r <= r99[c]
            err = np.max(np.abs(R[c, sel] / Rs[c, sel] - 1))
            # the bound: 0.5% over the radii that carry 99% of the energy
            assert err < 5e-3, (method, c, err)
        if T_too:
            T = transmittance(stack, r, method=method, layer_model="diffusion")
            t99 = _r99(r, Ts)
            for c in range(3):
                sel = r <= t99[c]
                assert np.max(np.abs(T[c, sel] / Ts[c, sel] - 1)) < 5e-3


def test_two_layers_match_direct_quadrature_reference():
    # 0.5 mm of marble over skin1 (the benchmark stack).  Reference: spatial
    # profiles, direct-quadrature transforms both ways (profiles/reference.py).
    stack = LayerStack((preset_layer("marble", 0.5), preset_layer("skin1")))
    _check_against_reference(stack, np.linspace(0, 15, 151), r_max=60, k_max=60)


def test_three_finite_layers_with_transmittance_match_reference():
    # The paper's Fig. 8 materials as a finite stack in air: R and T.
    stack = LayerStack((preset_layer("marble", 1.0), preset_layer("potato", 2.0), preset_layer("ketchup", 3.0)))
    _check_against_reference(stack, np.linspace(0, 12, 121), r_max=50, k_max=60, T_too=True)


@pytest.mark.parametrize(
    "stack",
    [
        LayerStack((preset_layer("marble", 0.5), preset_layer("skin1"))),
        LayerStack((preset_layer("skin1", 0.1), preset_layer("skimmilk", 2.0), preset_layer("marble"))),
        LayerStack((Layer(0.0, 3.0, 1.4, 0.2), Layer(0.05, 1.0, 1.3, 1.0))),
    ],
)
def test_totals_are_scalar_adding_of_layer_totals(stack):
    # Independent of the stack code path: each layer's closed-form totals
    # (Jensen's Rd for a half-space, the multipole at k = 0), added as numbers
    # with R = R_u + T_u R_b T_u' / (1 - R_u' R_b).
    etas = interface_etas(stack)
    R_b = T_b = None
    for layer, (eta_top, eta_bottom) in reversed(list(zip(stack.layers, etas))):
        if layer.semi_infinite:
            R_b, T_b = dipole.total_reflectance(layer, eta=eta_top), np.zeros(3)
            continue
        R_d, T_d = multipole.totals(layer, eta_top=eta_top, eta_bottom=eta_bottom)
        R_u, T_u = multipole.totals(layer, eta_top=eta_bottom, eta_bottom=eta_top)
        if R_b is None:
            R_b, T_b = R_d, T_d
            continue
        loop = 1 / (1 - R_u * R_b)
        R_b, T_b = R_d + T_d * R_b * T_u * loop, T_d * T_b * loop
    np.testing.assert_allclose(total_reflectance(stack, layer_model="diffusion"), R_b, rtol=1e-12)
    np.testing.assert_allclose(total_transmittance(stack, layer_model="diffusion"), T_b, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("name", ["marble", "skin1", "potato"])
def test_profile_integrates_to_total(name):
    # 2 pi int r R dr of the returned profile (trapezoid on a fine grid out to
    # the 99.99% radius) against the k = 0 total: checks the inverse transform
    # and the resampling.  rtol 2e-3: the trapezoid on 20000 points and the
    # 1e-4 of energy beyond the grid.
    stack = LayerStack((preset_layer("marble", 0.4), preset_layer(name)))
    r = np.linspace(0, float(energy_radius(stack, 0.9999).max()), 20000)
    R = reflectance(stack, r)
    np.testing.assert_allclose(2 * np.pi * np.trapezoid(r * R, r, axis=1), total_reflectance(stack), rtol=2e-3)


def _grid_energy(stack, layer_model="auto"):
    from layerlux.profiles.model import grid_profiles

    r, R, _ = grid_profiles(stack, layer_model=layer_model)
    return np.trapezoid(2 * np.pi * r**2 * R, np.log(r), axis=1)


@pytest.mark.parametrize("layer_model", ["auto", "thin"])
def test_far_tail_carries_no_transform_floor(layer_model):
    # a 0.5 mm coat that hardly absorbs (sigma_a 2e-5 mm^-1) over skin: the grid reaches 40 diffusion lengths
    # of the coat (5000 mm), where the inverse transform returns only its ~1e-10 floor; weighted by r^2 that
    # plateau gave the profile 5.5 / 9 / 12% more energy than the total.  0.5%: the bound.
    stack = LayerStack((Layer([2e-5] * 3, [1.0] * 3, 1.4, 0.5), preset_layer("skin1")))
    total = total_reflectance(stack, layer_model=layer_model)
    np.testing.assert_allclose(_grid_energy(stack, layer_model), total, rtol=5e-3)


@pytest.mark.parametrize("layer_model", ["auto", "thin"])
def test_thin_coat_spike_does_not_hide_the_base(layer_model):
    # a 0.012 mm coat puts ~1e4 R_d / mm^2 at the beam; the base (sigma_a / sigma_s' 1.7e-7) spreads its light
    # over metres, 1e9 below that spike, at the transform's floor: its tenth of the energy was lost until the
    # coat's own Gaussian was inverted in closed form.  0.5%: the bound.
    stack = LayerStack((Layer([1.46e-5] * 3, [7.24] * 3, 1.99, 0.0122), Layer([1.92e-8] * 3, [0.112] * 3, 1.35, math.inf)))
    total = total_reflectance(stack, layer_model=layer_model)
    np.testing.assert_allclose(_grid_energy(stack, layer_model), total, rtol=5e-3)


def test_thin_coats_spike_does_not_hide_the_base():
    # two thin coats: the second coat's reflection seen through the first is as sharp a spike as the first's own
    # (the sweep's worst stack before the leading thin layers' Gaussian sums were inverted in closed form: -10%)
    stack = LayerStack((Layer([2.83e-5] * 3, [0.389] * 3, 1.99, 0.0145), Layer([6.95e-4] * 3, [3.15] * 3, 1.82, 0.0131),
                        Layer([2.13e-8] * 3, [0.143] * 3, 1.68, math.inf)))  # fmt: skip
    np.testing.assert_allclose(_grid_energy(stack), total_reflectance(stack), rtol=5e-3)


def test_single_half_space_is_the_dipole():
    layer = preset_layer("skimmilk")
    r = np.linspace(0, 30, 301)
    np.testing.assert_allclose(reflectance(LayerStack((layer,)), r, model="diffusion"), dipole.reflectance(r, layer), rtol=1e-3)
    assert np.all(transmittance(LayerStack((layer,)), r) == 0)


def test_single_finite_layer_is_the_multipole():
    layer = Layer([0.01, 0.05, 0.2], [1.0, 1.5, 2.0], 1.4, 0.8)
    r = np.linspace(0, 10, 201)
    R, T, _ = multipole.profiles(r, layer, tol=1e-9)
    stack = LayerStack((layer,))
    sel = r < 6
    np.testing.assert_allclose(reflectance(stack, r, layer_model="diffusion")[:, sel], R[:, sel], rtol=2e-4)
    np.testing.assert_allclose(transmittance(stack, r, layer_model="diffusion")[:, sel], T[:, sel], rtol=2e-4)


def test_optically_thick_layer_hides_what_is_below():
    top = Layer(0.5, 2.0, 1.4, 30.0)  # sigma_tr = 1.94/mm: sigma_tr d = 58 >= 20
    stack = LayerStack((top, preset_layer("ketchup")))
    eff = effective_layers(stack)
    assert len(eff) == 1 and math.isinf(eff[0][0].thickness)
    r = np.linspace(0, 5, 51)
    np.testing.assert_allclose(reflectance(stack, r, model="diffusion"), dipole.reflectance(r, top.replace(thickness=np.inf)),
                               rtol=1e-3)
    assert np.all(transmittance(stack, r) == 0)
    # a thinner layer is not short-cut
    assert len(effective_layers(LayerStack((top.replace(thickness=5.0), preset_layer("ketchup"))))) == 2


def test_any_output_grid_and_bad_radii():
    stack = LayerStack((preset_layer("marble", 0.5), preset_layer("skin1")))
    r = np.array([3.0, 0.0, 1.0, 250.0, 1e5])  # unsorted, zero, far beyond the profile
    R = reflectance(stack, r)
    assert R.shape == (3, 5) and np.all(np.isfinite(R))
    assert np.all(R[:, 1] > R[:, 2]) and np.all(R[:, 2] > R[:, 0]) and np.all(R[:, 4] == 0)
    for bad in ([-1.0], [np.nan], [[1.0, 2.0]]):
        with pytest.raises(ValueError, match="r_mm"):
            reflectance(stack, bad)
    with pytest.raises(ValueError, match="stack"):
        reflectance("marble", [1.0])


def test_energy_radius_orders_channels():
    # skin1 absorbs far more in blue than red, so blue light stays closer
    r = energy_radius(LayerStack.preset("skin1"), 0.99)
    assert r[0] > r[1] > r[2] > 0


def test_negative_multipole_lobe_is_clipped_and_reported():
    # 0.4 mm of marble (0.9 transport mean free paths) over ketchup: the top
    # face's extrapolation distance is 2.2x the bottom's, and Donner & Jensen's
    # Fick-law flux goes negative 1.3-4 mm from the source.  The slow reference
    # (no clipping) shows the same lobe, so it is the model, not the transform.
    from layerlux.profiles.model import ProfileValidityWarning

    stack = LayerStack((preset_layer("marble", 0.4), preset_layer("ketchup")))
    r = np.array([0.0, 0.5, 2.0, 3.0, 9.0])
    Rs, _ = reference.stack_profiles(stack, r, r_max=100, k_max=40)
    assert Rs[0, 2] < 0  # the model's own lobe
    with pytest.warns(ProfileValidityWarning, match="negative"):
        R = reflectance(stack, r, layer_model="diffusion")
    assert np.all(R >= 0)
    # The reference stops at k = 40/mm, where the transform of the 0.2 mm deep
    # source is still e^-8 of its peak: that costs it 0.3% at r = 0 and ~1e-5
    # of the peak in the tail, hence these tolerances.
    assert R[0, 0] == pytest.approx(Rs[0, 0], rel=5e-3)
    np.testing.assert_allclose(R[0, 1:], np.maximum(Rs[0, 1:], 0), rtol=1e-3, atol=1e-5 * R[0, 0])

    # the automatic choice models this 0.9-mfp layer with the two-flux model,
    # which has no such lobe: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.all(reflectance(stack, r) >= 0)


def test_material_edits_reuse_the_transform_kernel():
    # profile_grid's step is fixed (0.004 in ln r), not span / (n - 1): the QFHT
    # kernel depends on the step and the point count only, so a run of new
    # materials (a slider, a fit's trials) must not compute it again (~20 ms each)
    from layerlux.profiles.hankel import _qfht_kernel
    from layerlux.profiles.model import profile_grid

    base = LayerStack((preset_layer("marble", 0.5), preset_layer("skin1")))
    r = np.linspace(0.0, 10.0, 200)
    reflectance(base, r)
    misses = _qfht_kernel.cache_info().misses
    grids = []
    for f in np.linspace(0.6, 1.4, 7):
        coat = base.layers[0]
        stack = LayerStack((coat.replace(sigma_s_prime=coat.sigma_s_prime * f), base.layers[1]))
        g = profile_grid(stack)
        grids.append(g)
        assert np.allclose(np.diff(np.log(g)), 0.004, rtol=1e-9, atol=0)
        reflectance(stack, r)
    assert {g.size for g in grids} == {grids[0].size}
    assert len({round(float(g[-1]), 9) for g in grids}) > 1  # the materials do move the grid
    assert _qfht_kernel.cache_info().misses == misses
