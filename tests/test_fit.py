"""fit_profile: parameterisation, round trips, uncertainties, results on disk, bad input.

Profiles here are made by the fit's own forward model (so the fit must recover
its input up to the noise added: a test of the fit, not of diffusion), except
the last test, a Monte Carlo capture through capture -> acquire -> fit.
"""

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest

from layerlux.acquire.radial import RadialProfile
from layerlux.fit import FitWarning, fit_profile, parse_free
from layerlux.fit.driver import _seed_covariance
from layerlux.fit.forward import ForwardModel
from layerlux.fit.params import Parameterisation
from layerlux.profiles import Layer, LayerStack, preset_layer

RNG_SEED = 20261213


def _bins(r_max=12.0, pitch=0.05):
    """Bins like acquire's: ~1 px wide at the centre, 8% of r beyond, at most 4 px."""
    edges = [0.0]
    while edges[-1] < r_max:
        edges.append(edges[-1] + min(max(0.08 * edges[-1], pitch), 4 * pitch))
    e = np.array(edges)
    return e[:-1], e[1:]


def synthetic_profile(stack, *, noise=0.005, floor=1e-6, seed=RNG_SEED, beam_radius=0.15, absolute=True, factor=1.0,
                      model="auto", mc_seeds=None):  # fmt: skip
    """A RadialProfile predicted by the forward model (default: the fit's own), with seeded Gaussian noise.

    ``noise``: relative error of each bin; ``floor``: an absolute error of that
    fraction of the channel's peak (a camera's dynamic range); ``mc_seeds``: a layered stack's model is the mean
    of these seeds' Monte Carlo models (default seed 0 alone).
    """
    lo, hi = _bins()
    br = np.linspace(0.01, 0.6, 60)
    beam = np.tile(2 / (np.pi * beam_radius**2) * np.exp(-2 * br**2 / beam_radius**2), (3, 1))
    fm = ForwardModel(lo, hi, beam_r_mm=br, beam=beam, r_min_mm=2e-4, layer_model="diffusion", model=model)
    fm.seeds = None if mc_seeds is None else tuple(mc_seeds)
    M = fm.predict(stack) * factor
    err = noise * M + floor * M.max(axis=1, keepdims=True)
    rng = np.random.default_rng(seed)
    value = M + err * rng.standard_normal(M.shape)
    n = lo.size
    return RadialProfile(
        r_mm=0.5 * (lo + hi), r_lo_mm=lo, r_hi_mm=hi, value=value, stderr=err, count=np.full(n, 50),
        coverage=np.ones(n), beam_r_mm=br, beam=beam, beam_stderr=np.zeros_like(beam),
        beam_radius_mm=np.full(3, beam_radius), scale=np.ones(3), absolute=absolute,
        sample_eta=stack.layers[0].eta, centre_px=np.zeros(2), pixel_pitch_mm=0.05,
    )  # fmt: skip


def quiet_fit(*args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        return fit_profile(*args, **kw)


HALF = LayerStack((Layer([0.02, 0.05, 0.12], [1.2, 1.5, 1.8], 1.4, math.inf, name="plastic"),))


@pytest.fixture(scope="module")
def half_profile():
    return synthetic_profile(HALF)


@pytest.fixture(scope="module")
def half_fit(half_profile):
    tmpl = LayerStack((Layer(0.01, 1.0, 1.4, math.inf),))
    return quiet_fit(half_profile, tmpl, free=["sigma_a", "sigma_s_prime"])


# -- parameters ---------------------------------------------------------------------------------
def test_parse_free_names_layers_modes_and_bounds():
    stack = LayerStack((Layer(0.01, 1.0, 1.5, 0.3, name="coat"), Layer(0.1, 1.0, 1.3, math.inf, name="base")))
    specs = parse_free(["sigma_a", "coat.thickness", "1.sigma_s_prime:shared", "scale:rgb"], stack, {"thickness": (0.01, 2)})
    assert [(p.name, p.layer, p.shared) for p in specs] == [
        ("sigma_a", 0, False), ("thickness", 0, True), ("sigma_s_prime", 1, True), ("scale", None, False)]  # fmt: skip
    assert specs[1].bounds == (0.01, 2.0)
    for bad, match in [
        (["sigma_b"], "unknown name"),
        (["5.sigma_a"], "does not exist"),
        (["skin.sigma_a"], "no layer is named"),
        (["1.thickness"], "semi-infinite"),
        (["eta:rgb"], "one number"),
        (["sigma_a", "0.sigma_a"], "twice"),
        (["0.scale"], "profile, not to a layer"),
        ([], "no free parameter"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_free(bad, stack)
    with pytest.raises(ValueError, match="not free"):
        parse_free(["sigma_a"], stack, {"eta": (1, 2)})
    with pytest.raises(ValueError, match="lo < hi"):
        parse_free(["eta"], stack, {"eta": (2, 1)})


def test_parameterisation_round_trip_and_shared_ratios():
    stack = LayerStack((Layer([0.01, 0.02, 0.04], [1.0, 2.0, 4.0], 1.5, 0.3),))
    par = Parameterisation(stack, parse_free(["sigma_a:shared", "sigma_s_prime", "thickness", "eta"], stack))
    th = par.start_theta()
    assert par.stack(th) == stack  # the template is the start point, exactly
    u = par.theta_to_u(th)
    np.testing.assert_allclose(par.u_to_theta(u), th)
    th2 = th.copy()
    th2[0] += math.log(2.0)  # the shared sigma_a doubled: ratios kept
    np.testing.assert_allclose(par.stack(th2).layers[0].sigma_a, [0.02, 0.04, 0.08])
    assert par.labels[0] == "layers[0].sigma_a"


def test_start_outside_bounds_is_an_error(half_profile):
    with pytest.raises(ValueError, match="outside its bounds"):
        fit_profile(half_profile, HALF, free=["sigma_a"], bounds={"sigma_a": (0.5, 2.0)})


# -- round trips on the forward model's own profiles --------------------------------------------
def test_half_space_round_trip(half_fit):
    # 0.5% noise per bin: the coefficients come back to well under 1%, and inside 3 sigma.
    res = half_fit
    assert res.success, res.message
    L, T = res.stack.layers[0], HALF.layers[0]
    np.testing.assert_allclose(L.sigma_s_prime, T.sigma_s_prime, rtol=0.01)
    np.testing.assert_allclose(L.sigma_a, T.sigma_a, rtol=0.03)
    z = np.r_[(L.sigma_a - T.sigma_a), (L.sigma_s_prime - T.sigma_s_prime)] / res.stderr
    assert np.all(np.abs(z) < 4), z  # 6 Gaussian z-values: |z| < 4 fails with probability ~4e-4
    assert 0.5 < res.reduced_chi2 < 1.6  # the error bars are the noise that was added
    assert res.algorithm == "GN_MLSL_LDS + LN_BOBYQA"
    assert res.n_evaluations > 0 and res.dof == int(res.mask.sum()) - 6
    np.testing.assert_allclose(np.diag(res.correlation), 1.0)
    assert not res.warnings


def test_result_is_frozen_and_reads_back_as_a_material(half_fit, tmp_path):
    res = half_fit
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.success = False
    with pytest.raises(ValueError):
        res.values[0] = 1.0  # read-only arrays
    path = tmp_path / "material.json"
    res.to_json(path)
    back = LayerStack.from_json(path)
    assert back == res.stack
    d = json.loads(path.read_text())
    assert d["format"] == "layerlux.material/1"
    fit = d["fit"]
    assert fit["success"] is True and fit["algorithm"] == res.algorithm
    assert [p["name"] for p in fit["parameters"]] == list(res.labels)
    assert fit["cost"] == pytest.approx(res.chi2)
    assert "provenance" in fit and fit["provenance"]["absolute"] is True
    png = tmp_path / "fit.png"
    res.plot(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_relative_profile_fits_its_scale(half_profile):
    # The same light, in arbitrary units: a factor 37 that the fit must find (shared scale).
    prof = dataclasses.replace(half_profile, value=half_profile.value * 37.0, stderr=half_profile.stderr * 37.0, absolute=False)
    res = quiet_fit(prof, LayerStack((Layer(0.01, 1.0, 1.4, math.inf),)), free=["sigma_a", "sigma_s_prime"])
    assert res.success and res.scale_mode == "shared"
    assert res.labels[-1] == "scale"
    np.testing.assert_allclose(res.scale, 37.0, rtol=0.03)
    np.testing.assert_allclose(res.stack.layers[0].sigma_s_prime, HALF.layers[0].sigma_s_prime, rtol=0.03)
    np.testing.assert_allclose(res.stack.layers[0].sigma_a, HALF.layers[0].sigma_a, rtol=0.08)


def test_fitted_index():
    # eta with one coefficient pair shared by the channels (a grey material): a coupled 3-parameter fit.
    grey = LayerStack((Layer(0.05, 1.5, 1.45, math.inf),))
    prof = synthetic_profile(grey)
    tmpl = LayerStack((Layer(0.01, 1.0, 1.3, math.inf),))
    res = quiet_fit(prof, tmpl, free=["sigma_a:shared", "sigma_s_prime:shared", "eta"], bounds={"eta": (1.1, 1.8)})
    assert res.success
    assert res.value("layers[0].eta") == pytest.approx(1.45, abs=0.03)
    assert res.value("layers[0].sigma_s_prime") == pytest.approx(1.5, rel=0.03)


def test_layer_thickness_over_a_known_substrate():
    # the diffusion model fitted to its own profile: deterministic, so the thickness comes back to 1%
    truth = LayerStack((Layer([0.01, 0.01, 0.01], [3.0, 3.0, 3.0], 1.4, 0.4, name="coat"), preset_layer("skin1").replace(eta=1.4)))
    prof = synthetic_profile(truth, noise=0.01, model="diffusion")
    tmpl = LayerStack((Layer(0.01, 3.0, 1.4, 1.0, name="coat"), truth.layers[1]))
    res = quiet_fit(prof, tmpl, free=["thickness"], bounds={"thickness": (0.02, 5.0)}, model="diffusion")
    assert res.success
    assert res.value("layers[0].thickness") == pytest.approx(0.4, rel=0.01)


def test_layered_exact_fit_recovers_the_thickness_and_counts_its_own_noise():
    """The default (exact) model of a coat over a base: its Monte Carlo noise is measured and in the error bars.

    The profile is the layered model's own at the truth (four seeds); the fit reaches other thicknesses from
    histories centred elsewhere (its start, 1 mm), another noise realisation, and ends on the mean of
    two seeds' models, so the thickness comes back within the model's noise, not exactly, and the error
    bar says so."""
    truth = LayerStack((Layer([0.01, 0.01, 0.01], [3.0, 3.0, 3.0], 1.4, 0.4, name="coat"), preset_layer("skin1").replace(eta=1.4)))
    prof = synthetic_profile(truth, noise=0.01, mc_seeds=(50, 51, 52, 53))
    tmpl = LayerStack((Layer(0.01, 3.0, 1.4, 1.0, name="coat"), truth.layers[1]))
    res = quiet_fit(prof, tmpl, free=["thickness", "0.sigma_s_prime:shared"], bounds={"thickness": (0.02, 5.0)},
                    mc_seeds=2, global_algorithm="none")  # short: two seeds (default MC_SEEDS), no starts (tested below)
    assert res.radiance_model == "exact" and "Monte Carlo" in res.provenance["forward_model"]
    d0 = res.value("layers[0].thickness")
    assert "mean of 2 independent layered Monte Carlo models" in res.model_noise
    noise = res.provenance["mc_seeds"]["model_noise_sigma"]
    assert res.provenance["mc_seeds"]["seeds"] == 2 and set(noise) == set(res.labels)
    # the reported chi^2 is from histories simulated at the result: data-only chi^2 there is recorded beside the
    # last round's, and the reported one (the model's noise added to the error bars) cannot exceed it
    end = res.provenance["mc_end"]
    assert math.isfinite(end["fresh_chi2"]) and math.isfinite(end["last_round_chi2"])
    assert res.chi2 <= end["fresh_chi2"] * (1 + 1e-9)
    # the model's share of the thickness's error bar (ln units) is part of it, and not nothing
    assert 0.0 < noise["layers[0].thickness"] * d0 <= res.error("layers[0].thickness") * 1.0001
    # the model's noise (measured from the seeds) accounts for most of the misfit against its own noisy profile:
    # measured reduced chi^2 0.8-1.5 (it would be ~3 with the profile's 1% alone)
    assert res.reduced_chi2 < 2.0, res.message
    d, s = res.value("layers[0].thickness"), res.error("layers[0].thickness")
    # the profile itself carries model noise, which no fit can know of: it is the mean of four other seeds' models,
    # whose noise moves the thickness by 1 / sqrt(2) of what the mean of the fit's two seeds does.  (Made from
    # seed 0 alone, one model's noise, the fit gave 0.4066 +- 0.0011, 6 sigma off, its 2-seed estimate of the
    # model's share 0.0004; from these four seeds 0.4012 +- 0.0023, share 0.0021.)
    data_model = noise["layers[0].thickness"] * d / math.sqrt(2.0)
    assert d == pytest.approx(0.4, rel=0.05) and abs(d - 0.4) <= 4.0 * math.hypot(s, data_model)
    assert [st.algorithm for _, st in res.stages] == ["LM"] * len(res.stages)


def test_a_round_whose_end_fresh_histories_do_not_confirm_is_rejected(monkeypatch):
    """A layered round's end is kept only where histories simulated afresh there give a lower chi^2 than the best
    point's.  The local stage is replaced by one that jumps far from its start on its first call (as a round that
    followed its reweighted histories' noise would) and stays put after: the fit must come back to its start (the
    truth, whose own model made the profile), with the jump's round tagged rejected and left out of the status."""
    import layerlux.fit.driver as drv
    from layerlux.fit.optimize import Stage

    calls = []

    def jumpy(cost, u0, **kw):
        v = np.clip(u0 + (0.15 if not calls else 0.0), 0.0, 1.0)
        calls.append(v)
        return v, cost(v), [Stage("LM", 1, cost(v), True, "stub")]

    monkeypatch.setattr(drv, "minimise", jumpy)
    truth = LayerStack((Layer(0.01, 3.0, 1.4, 0.4, name="coat"), Layer(0.05, 1.5, 1.4, math.inf, name="base")))
    prof = synthetic_profile(truth, noise=0.01)
    res = quiet_fit(prof, truth, free=["thickness", "0.sigma_s_prime:shared"], bounds={"thickness": (0.02, 5.0)},
                    mc_seeds=1, mc_packets=50_000, global_algorithm="none")  # fmt: skip
    rejected = [p for p, _ in res.stages if " rejected: fresh chi^2" in p]
    assert len(rejected) == 1 and "round 1" in rejected[0], [p for p, _ in res.stages]
    assert res.value("layers[0].thickness") == pytest.approx(0.4, rel=1e-9)
    assert res.value("layers[0].sigma_s_prime") == pytest.approx(3.0, rel=1e-9)


def test_seed_covariance_is_the_linear_propagation_of_the_seeds_spread():
    # a model linear in its coordinates: each seed's ln Q is the mean's moved along J by a known shift delta_j,
    # so the optimum each seed alone would give moves by delta_j exactly; the mean's covariance is then the
    # sample covariance of the delta_j over K (an identity, no fit involved)
    rng = np.random.default_rng(3)
    n_bins, K = 40, 5
    use = np.zeros((3, n_bins), bool)
    use[0, 5:35] = True
    use[2, 10:40] = True
    sigma = np.where(use, rng.uniform(0.01, 0.05, (3, n_bins)), np.inf)
    dlnq = rng.normal(size=(3, n_bins, 2))  # d ln Q / d theta per bin, two coordinates
    J = dlnq[use] / sigma[use][:, None]
    delta = rng.normal(scale=[0.02, 0.1], size=(K, 2))
    preds = np.log(2.0) + np.einsum("cbk,jk->jcb", dlnq, delta)
    C = _seed_covariance(J, preds, use, sigma)
    d = delta - delta.mean(axis=0)
    np.testing.assert_allclose(C, d.T @ d / (K * (K - 1)), rtol=1e-9, atol=1e-15)
    assert _seed_covariance(J, preds[:1], use, sigma).shape == (2, 2) and not _seed_covariance(J, preds[:1], use, sigma).any()


def test_the_starts_run_from_three_thicknesses_and_the_best_goes_on():
    # the coat 4x as thick as the template's: the starts (0.25, 1 and 4 x the template's thickness) each run a
    # short round, and the fit goes on from the best to the truth
    from layerlux.fit.driver import _START_TAG, LAYERED_STARTS

    truth = LayerStack((Layer([0.01, 0.01, 0.01], [3.0, 3.0, 3.0], 1.4, 0.4, name="coat"), preset_layer("skin1").replace(eta=1.4)))
    prof = synthetic_profile(truth, noise=0.01)
    tmpl = LayerStack((truth.layers[0].replace(thickness=0.1), truth.layers[1]))
    res = quiet_fit(prof, tmpl, free=["thickness"], bounds={"thickness": (0.02, 5.0)}, mc_seeds=1, mc_packets=100_000)
    tags = sorted({float(p.split(_START_TAG)[1].rstrip(")")) for p, _ in res.stages if _START_TAG in p})
    assert tags == sorted(LAYERED_STARTS)
    assert res.value("layers[0].thickness") == pytest.approx(0.4, rel=0.1), res.message


def test_thickness_starts_are_for_layered_exact_fits_only():
    prof = synthetic_profile(HALF)
    with pytest.raises(ValueError, match="'starts'.*layered template under the exact model"):
        fit_profile(prof, global_algorithm="starts")


def test_mc_seeds_is_checked():
    prof = synthetic_profile(HALF)
    for bad in (0, 65, 2.5, True):
        with pytest.raises(ValueError, match="mc_seeds must be an integer from 1 to 64"):
            fit_profile(prof, mc_seeds=bad)
    for bad in (9_999, 100_000_001, 3e5, False):
        with pytest.raises(ValueError, match="mc_packets must be an integer from 10,000 to 100,000,000"):
            fit_profile(prof, mc_packets=bad)


def test_extended_source_on_a_thin_top_layer_warns():
    # the beam-integrated source exists for a half-space top layer only: asked for under a 0.4 mm
    # coat, the fit says that it uses the point source, and the result is the point source's
    truth = LayerStack((Layer([0.01, 0.01, 0.01], [3.0, 3.0, 3.0], 1.4, 0.4, name="coat"), preset_layer("skin1").replace(eta=1.4)))
    prof = synthetic_profile(truth, noise=0.01, model="diffusion")
    kw = dict(free=["thickness"], bounds={"thickness": (0.02, 5.0)}, global_algorithm="none", model="diffusion")
    with pytest.warns(FitWarning, match="point source is used"):
        ext = fit_profile(prof, truth, source="extended", **kw)
    point = quiet_fit(prof, truth, **kw)
    assert ext.value("layers[0].thickness") == point.value("layers[0].thickness")


def test_unconstrained_thickness_is_flagged():
    # An absorbing 8 mm top layer (sigma_tr d >= 20 in every channel for any d in the bounds: the core
    # treats it as a half-space), so the data say nothing about its thickness.
    top = Layer(1.0, 5.0, 1.4, 8.0, name="thick")
    truth = LayerStack((top, preset_layer("skin1")))
    prof = synthetic_profile(LayerStack((top.replace(thickness=math.inf),)))
    with pytest.warns(FitWarning, match="thickness is not constrained"):
        res = fit_profile(prof, truth, free=["thickness"], bounds={"thickness": (6.0, 20.0)}, global_algorithm="none")
    assert not res.constrained[0]
    assert not math.isfinite(res.stderr[0])
    assert any("not constrained" in w for w in res.warnings)


def test_non_convergence_is_reported_not_raised(half_profile):
    res = quiet_fit(half_profile, HALF, free=["sigma_a", "sigma_s_prime"], global_algorithm="none", local_evaluations=4)
    assert not res.success
    assert "evaluation budget" in res.message


# -- bad input -------------------------------------------------------------------------------------
def test_bad_input_is_a_clear_error(half_profile):
    with pytest.raises(ValueError, match="no free parameter"):
        fit_profile(half_profile, HALF, free=[])
    dead = dataclasses.replace(half_profile, stderr=np.zeros_like(half_profile.stderr))
    with pytest.raises(ValueError, match="too few valid bins"):
        fit_profile(dead, HALF, free=["sigma_a"])
    few = dataclasses.replace(half_profile, value=np.where(np.arange(half_profile.n_bins) < 2, half_profile.value, -1.0))
    with pytest.raises(ValueError, match="too few valid bins"):
        fit_profile(few, HALF, free=["sigma_a", "sigma_s_prime"])
    with pytest.raises(ValueError, match="RadialProfile"):
        fit_profile({"r_mm": [1]}, HALF, free=["sigma_a"])
    with pytest.raises(ValueError, match="radiance_model"):
        fit_profile(half_profile, HALF, free=["sigma_a"], radiance_model="magic")
    # NaN never reaches the fit: the profile itself refuses it, naming the field
    d = json.loads(half_profile.to_json())
    d["value"][0][3] = float("nan")
    with pytest.raises(ValueError, match="value must be finite"):
        RadialProfile.from_dict(d)
