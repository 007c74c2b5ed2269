"""Numerical stability over the whole parameter range the issue names."""

import itertools
import math
import warnings
from functools import partial

import numpy as np
import pytest

from layerlux.profiles import Layer, LayerStack, preset_layer, reflectance, total_reflectance, total_transmittance, transmittance
from layerlux.profiles.model import ProfileValidityWarning

# these tests cover the diffusion path of the profiles core (the exact models have tests/test_exact.py and
# tests/test_layered_exact.py): a call that does not name a model asks for diffusion
reflectance = partial(reflectance, model="diffusion")
transmittance = partial(transmittance, model="diffusion")
total_reflectance = partial(total_reflectance, model="diffusion")
total_transmittance = partial(total_transmittance, model="diffusion")
R_OUT = np.concatenate([[0.0], np.logspace(-5, 4, 120)])

SIGMA_S = [1e-3, 1e-1, 10.0, 1e3]  # mm^-1
ABS_RATIO = [0.0, 0.01, 1.0, 10.0]  # sigma_a / sigma_s'
THICKNESS = [1e-4, 1e-2, 1.0, 1e3, math.inf]  # mm
ETA = [1.0, 1.4, 2.0]


def _check(stack, model="diffusion"):
    with warnings.catch_warnings():
        # any numpy warning (overflow, invalid, divide) is an error; our own
        # validity warning is expected for thin multipole layers
        warnings.simplefilter("error")
        warnings.simplefilter("ignore", ProfileValidityWarning)
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            R = reflectance(stack, R_OUT, model=model)
            T = transmittance(stack, R_OUT, model=model)
            tr = total_reflectance(stack, model=model)
            tt = total_transmittance(stack, model=model)
    for name, v in (("R", R), ("T", T), ("total R", tr), ("total T", tt)):
        assert np.all(np.isfinite(v)), (name, stack)
        assert np.all(v >= 0), (name, stack)
    assert np.all(tr <= 1) and np.all(tt <= 1)
    assert np.all(tr + tt <= 1 + 1e-12), stack  # energy: never more out than in


@pytest.mark.parametrize("sigma_s", SIGMA_S)
def test_single_layers_over_the_grid(sigma_s):
    for ratio, d, eta in itertools.product(ABS_RATIO, THICKNESS, ETA):
        _check(LayerStack((Layer(ratio * sigma_s, sigma_s, eta, d),)))


@pytest.mark.parametrize("sigma_s", SIGMA_S)
def test_exact_half_spaces_over_the_grid(sigma_s):
    # the tables serve every half-space here (eta 1-2, g 0); no Monte Carlo runs
    for ratio, eta in itertools.product(ABS_RATIO, ETA):
        _check(LayerStack((Layer(ratio * sigma_s, sigma_s, eta, math.inf),)), model="exact")


def test_random_two_and_three_layer_stacks():
    rng = np.random.default_rng(20261213)
    for _ in range(60):
        layers = []
        n = int(rng.integers(2, 4))
        for i in range(n):
            ss = 10 ** rng.uniform(-3, 3, size=3)
            sa = ss * np.where(rng.random(3) < 0.2, 0.0, 10 ** rng.uniform(-4, 1, size=3))
            d = math.inf if (i == n - 1 and rng.random() < 0.5) else 10 ** rng.uniform(-4, 3)
            layers.append(Layer(sa, ss, rng.uniform(1.0, 2.0), d))
        _check(LayerStack(tuple(layers)))


def test_non_absorbing_half_space_conserves_energy():
    stack = LayerStack((Layer(0.0, 2.0, 1.5, 0.3), Layer(0.0, 1.0, 1.3, math.inf)))
    np.testing.assert_allclose(total_reflectance(stack), 1.0, rtol=1e-12)
    stack = LayerStack((Layer(0.0, 2.0, 1.5, 0.3), preset_layer("skin1", 1.0)))
    assert np.all(total_reflectance(stack) + total_transmittance(stack) < 1)
