"""model="auto" and its tolerance: the shipped map of diffusion's measured error, and the choice made by it."""

import json
import math
from importlib import resources

import numpy as np
import pytest

from layerlux.profiles import (Layer, LayerStack, diffusion_error, models_used, radiance, radiance_peak, reflectance,
                               total_reflectance)


def _half_space(ap: float, eta: float, g: float = 0.0) -> LayerStack:
    return LayerStack((Layer(1.0 - ap, ap, eta, math.inf, g=g),))  # sigma_t' = 1


def test_the_shipped_map_is_what_the_models_measure_now():
    # the map is a measurement of two models; recomputed at nodes across its range it must be the same numbers
    # (rounded to 1e-6 when written), or it is stale: run scripts/make_diffusion_error_map.py
    with resources.files("layerlux.profiles.data").joinpath("diffusion_error_map.json").open() as f:
        d = json.load(f)
    err = np.array(d["error"])
    for i, j, k in [(0, 0, 0), (2, 8, 0), (3, 5, 1), (5, 11, 2), (1, 3, 2)]:
        fresh = diffusion_error.measure(d["etas"][i], d["albedos_prime"][j], d["g"][k])
        assert fresh == pytest.approx(err[i, j, k], abs=2e-6), (i, j, k)


def test_map_interpolation_holds_nodes_and_ends():
    d = json.loads(resources.files("layerlux.profiles.data").joinpath("diffusion_error_map.json").read_text())
    err = np.array(d["error"])
    assert diffusion_error.half_space_error(1.4, [0.9], 0.5)[0] == pytest.approx(err[2, 5, 1])
    # halfway in eta between nodes 1.2 and 1.4 (g 0, a' 0.99): the mean of the two
    assert diffusion_error.half_space_error(1.3, [0.99], 0.0)[0] == pytest.approx(0.5 * (err[1, 8, 0] + err[2, 8, 0]))
    # beyond the albedo nodes the end values are held
    assert diffusion_error.half_space_error(1.0, [0.999999], 0.0)[0] == pytest.approx(err[0, 11, 0])
    assert diffusion_error.half_space_error(1.0, [0.01], 0.0)[0] == pytest.approx(err[0, 0, 0])
    assert diffusion_error.smallest_error() == pytest.approx(err.min())


def test_tolerance_changes_the_choice_where_the_map_allows_it():
    st = _half_space(0.99, 1.4)  # the map: diffusion ~64% off near the beam
    e = float(diffusion_error.half_space_error(1.4, [0.99], 0.0)[0])
    assert 0.3 < e < 0.9
    assert models_used(st) == [["exact (tables)"] * 3]  # the default 2%
    assert models_used(st, tolerance=e - 0.01) == [["exact (tables)"] * 3]
    used = models_used(st, tolerance=e + 0.01)[0][0]
    assert used.startswith("diffusion (measured error") and "tolerance" in used
    r = np.geomspace(0.05, 10, 50)
    np.testing.assert_array_equal(reflectance(st, r, tolerance=e + 0.01), reflectance(st, r, model="diffusion"))
    np.testing.assert_array_equal(radiance(st, r, tolerance=e + 0.01), radiance(st, r, model="diffusion"))
    # "exact" asked by name is exact whatever the tolerance
    assert models_used(st, "exact", tolerance=0.99) == [["exact (tables)"] * 3]
    # per channel: a low-albedo channel (map > 100%) keeps the tables while the others take diffusion, and
    # every output's rows come from the model that served them
    mixed = LayerStack((Layer([0.01, 0.01, 1.0], [0.99, 0.99, 0.5], 1.4, math.inf),))
    used = models_used(mixed, tolerance=e + 0.01)[0]
    assert [u.startswith("diffusion (measured error") for u in used] == [True, True, False]
    assert used[2] == "exact (tables)"
    for fn, kw in ((reflectance, {}), (radiance, {}), (radiance, {"view_deg": 30.0})):
        got = fn(mixed, r, tolerance=e + 0.01, **kw)
        np.testing.assert_array_equal(got[:2], fn(mixed, r, model="diffusion", **kw)[:2])
        np.testing.assert_allclose(got[2], fn(mixed, r, model="exact", **kw)[2], rtol=1e-12)  # one channel's product
    tot = total_reflectance(mixed, tolerance=e + 0.01)
    np.testing.assert_array_equal(tot[:2], total_reflectance(mixed, model="diffusion")[:2])
    assert tot[2] == pytest.approx(total_reflectance(mixed, model="exact")[2], rel=1e-12)
    peak = radiance_peak(mixed, tolerance=e + 0.01)
    assert peak[0] == peak[1] == 0.0 and peak[2] == radiance_peak(mixed, model="exact")[2] > 0


def test_layered_stacks_keep_the_monte_carlo_at_any_tolerance():
    st = LayerStack((Layer(0.01, 1.0, 1.4, 0.5), Layer(0.01, 1.0, 1.4, math.inf)))
    assert models_used(st, tolerance=0.99)[0][0] == "exact (Monte Carlo)"
