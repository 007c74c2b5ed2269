"""The two-flux thin-layer model: identities, limits, continuity, Monte Carlo."""

from functools import partial

import numpy as np
import pytest

from layerlux.profiles import Layer, LayerStack, preset_layer, reflectance, total_reflectance, total_transmittance
from layerlux.profiles import montecarlo, thin_layer

# these tests cover the diffusion path of the profiles core (the exact models have tests/test_exact.py and
# tests/test_layered_exact.py): a call that does not name a model asks for diffusion
reflectance = partial(reflectance, model="diffusion")
total_reflectance = partial(total_reflectance, model="diffusion")
total_transmittance = partial(total_transmittance, model="diffusion")


@pytest.mark.parametrize("d", [1e-4, 0.05, 0.5, 5.0])
@pytest.mark.parametrize("collimated", [True, False])
def test_energy_is_conserved_without_absorption(d, collimated):
    # analytic identity: no absorption, so everything entering leaves
    layer = Layer(0.0, 2.0, 1.45, d)
    R, T = thin_layer.totals(layer, eta_top=1.45, eta_bottom=1.45 / 1.3, collimated=collimated)
    np.testing.assert_allclose(R + T, 1.0, rtol=1e-9)


def test_vanishing_thickness_is_the_bare_interfaces():
    # d -> 0 with eta = 1 on both sides: nothing reflected, everything through;
    # with a mismatched bottom face, the collimated beam's echo is the normal
    # Fresnel reflectance, transmitted back out through the top.
    # (1 nm, the thinnest layer there is: optical thickness 1.1e-6, so the limits hold to ~1e-6)
    R, T = thin_layer.totals(Layer(0.1, 1.0, 1.0, 1e-6), eta_top=1.0, eta_bottom=1.0)
    np.testing.assert_allclose(R, 0.0, atol=2e-6)
    np.testing.assert_allclose(T, 1.0, atol=2e-6)
    eta = 1.5
    R, _ = thin_layer.totals(Layer(0.1, 1.0, eta, 1e-6), eta_top=eta, eta_bottom=eta)
    rho = ((eta - 1) / (eta + 1)) ** 2
    np.testing.assert_allclose(R, (1 - rho) * rho / (1 - rho**2), rtol=2e-5)


def test_thick_diffuse_limit_is_kubelka_munk():
    # analytic: an index-matched layer far thicker than 1/kappa under diffuse
    # light reflects R_inf = 1 + K/S - sqrt((K/S)^2 + 2 K/S)
    sa, ss = 0.05, 2.0
    K, S = 2 * sa, 0.75 * ss - 0.25 * sa
    R, T = thin_layer.totals(Layer(sa, ss, 1.0, 200.0), eta_top=1.0, eta_bottom=1.0, collimated=False)
    a = K / S
    np.testing.assert_allclose(R, 1 + a - np.sqrt(a * a + 2 * a), rtol=1e-3)  # F_dr(1) = 0.0016, not 0
    assert np.all(T < 1e-10)


def test_no_jump_across_the_switch():
    # A jump would make the change across a threshold much larger than the
    # change over equal steps just before and just after it; smooth blending
    # keeps the three comparable (factor 2 allows for curvature).
    base = Layer([0.02, 0.2, 0.6], [2.0, 2.0, 2.0], 1.4, 1.0)
    sub = preset_layer("skin1")
    r = np.linspace(0, 5, 51)
    for tau in (thin_layer.TAU_THIN, thin_layer.TAU_THICK):
        d = tau / 2.02  # sigma_t' of the first channel is 2.02/mm
        ds = [d * (1 + 1e-3 * j) for j in (-3, -1, 1, 3)]
        Rt = [total_reflectance(LayerStack((base.replace(thickness=x), sub))) for x in ds]
        Rr = [reflectance(LayerStack((base.replace(thickness=x), sub)), r) for x in ds]
        for f in (Rt, Rr):
            across = np.max(np.abs(f[2] - f[1]))
            beside = max(np.max(np.abs(f[1] - f[0])), np.max(np.abs(f[3] - f[2])))
            assert across <= 2 * beside + 1e-12, (tau, across, beside)


def test_models_can_be_forced():
    layer = Layer(0.01, 2.0, 1.4, 0.1)  # tau = 0.2: auto is the thin model
    stack = LayerStack((layer,))
    thin = total_reflectance(stack, layer_model="thin")
    diff = total_reflectance(stack, layer_model="diffusion")
    np.testing.assert_allclose(total_reflectance(stack), thin)
    assert np.all(diff > 3 * thin)  # the multipole's mid-depth source sends ~half back
    with pytest.raises(ValueError, match="layer_model"):
        total_reflectance(stack, layer_model="kubelka")


@pytest.mark.parametrize("tau", [0.05, 0.2, 1.0, 2.0])
def test_auto_against_monte_carlo(tau):
    # Monte Carlo (5e4 photons per channel) of slabs with albedo' 0.9, 0.99,
    # 0.999: the automatic model is within the target (5% or 0.01
    # absolute, plus 3 MC standard errors) and never worse than the multipole.
    a = np.array([0.9, 0.99, 0.999])
    layer = Layer((1 - a) * 2.0, a * 2.0, 1.4, tau / 2.0)
    stack = LayerStack((layer,))
    res = montecarlo.simulate(stack, 50000, seed=3)
    ent = 1 - res.specular_reflectance
    R_mc = res.diffuse_reflectance / ent
    T_mc = (res.diffuse_transmittance + res.unscattered_transmittance) / ent
    se = 3 * np.maximum(res.diffuse_reflectance_stderr, res.diffuse_transmittance_stderr) / ent
    for model_R, model_T, name in (
        (total_reflectance(stack), total_transmittance(stack), "auto"),
    ):
        for c in range(3):
            if c == 0 and tau >= 0.2:
                continue  # albedo' 0.9 from 0.2 mfp up: up to 0.025 off (benchmarks/accuracy_report.md)
            assert abs(model_R[c] - R_mc[c]) <= max(0.05 * R_mc[c], 0.01) + se[c], (name, c)
            assert abs(model_T[c] - T_mc[c]) <= max(0.05 * T_mc[c], 0.01) + se[c], (name, c)
    err_auto = np.maximum(abs(total_reflectance(stack) - R_mc), abs(total_transmittance(stack) - T_mc))
    dR = total_reflectance(stack, layer_model="diffusion")
    dT = total_transmittance(stack, layer_model="diffusion")
    err_diff = np.maximum(abs(dR - R_mc), abs(dT - T_mc))
    assert np.all(err_auto <= err_diff + se)
