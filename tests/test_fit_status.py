"""The fit's honest status (a chi^2 test and the bounds), the exact forward model's far tail, and the
synthetic capture's own noise in acquire's error bars."""

import math
import warnings

import numpy as np
import pytest
from test_fit import HALF, _bins, synthetic_profile

import layerlux.fit.forward as forward
from layerlux.acquire.pipeline import appearance_rel_stderr
from layerlux.fit import FitWarning, fit_profile
from layerlux.fit.driver import _START_TAG, CHI2_P_MIN, _deciding_stages, _status, chi2_p_value
from layerlux.fit.optimize import Stage
from layerlux.fit.forward import ForwardModel
from layerlux.profiles import Layer, LayerStack

TEMPLATE = LayerStack((Layer(0.01, 1.0, 1.4, math.inf),))


def _fit(profile, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        return fit_profile(profile, TEMPLATE, free=["sigma_a", "sigma_s_prime"], **kw)


def test_the_status_follows_the_chi2_test_and_the_bounds():
    prof = synthetic_profile(HALF)
    good = _fit(prof)
    assert good.status == "converged" and good.success and good.chi2_p_value >= CHI2_P_MIN
    assert "acceptable below" in good.message
    # the same data declared 5x more precise than they are: chi^2 ~25x its expected value
    tight = prof.__class__(**{**prof.__dict__, "stderr": prof.stderr / 5.0})
    poor = _fit(tight)
    assert poor.status == "poor fit" and not poor.success and poor.reduced_chi2 > 10
    assert poor.fit_section()["status"] == "poor fit"
    # a bound the truth lies beyond: the fit ends on it and says so
    capped = _fit(prof, bounds={"sigma_s_prime": (0.5, 1.3)})
    assert capped.status == "at bound" and "layers[0].sigma_s_prime" in capped.message


def test_a_layered_fits_status_follows_its_last_round():
    # a round that used up its budget is superseded by the rounds after it (each starts where it ended); an
    # ordinary fit's every local stage counts, and a start's short stage never does
    budget = Stage("LM", 120, 5.0, False, "the evaluation budget was used")
    done = Stage("LM", 40, 4.0, True, "converged")
    glob = Stage("GN_CRS2_LM", 90, 6.0, False, "global")
    stages = [("all" + _START_TAG + "4)", budget), ("all", glob), ("all (round 1)", budget), ("all (round 2)", done),
              ("all (mean of 4 seeds)", done)]  # fmt: skip
    assert _deciding_stages(stages, rounds=True) == [("all (mean of 4 seeds)", done)]
    assert _deciding_stages(stages, rounds=False) == [("all (round 1)", budget), ("all (round 2)", done),
                                                      ("all (mean of 4 seeds)", done)]  # fmt: skip
    status, _ = _status(250.0, 250, chi2_p_value(250.0, 250), _deciding_stages(stages, True), [], 1)
    assert status == "converged"
    status, msg = _status(250.0, 250, chi2_p_value(250.0, 250), _deciding_stages(stages, False), [], 1)
    assert status == "not converged" and msg == "all (round 1): the evaluation budget was used"
    # the last round itself out of budget: not converged, whatever came before
    assert _status(250.0, 250, 0.5, _deciding_stages(stages[:3], True), [], 1)[0] == "not converged"


def test_chi2_p_value_is_the_survival_function():
    # chi^2 with 2 degrees of freedom is exponential with mean 2: P(X >= x) = exp(-x / 2)
    assert chi2_p_value(3.0, 2) == pytest.approx(math.exp(-1.5), rel=1e-12)
    assert math.isnan(chi2_p_value(1.0, 0))


def test_the_exact_models_far_tail_does_not_move_with_the_grid():
    lo, hi = _bins()
    br = np.linspace(0.01, 0.6, 60)
    beam = np.tile(2 / (np.pi * 0.15**2) * np.exp(-2 * br**2 / 0.15**2), (3, 1))
    a = ForwardModel(lo, hi, beam_r_mm=br, beam=beam, r_min_mm=2e-4).predict(HALF)
    b = ForwardModel(lo, hi, beam_r_mm=br, beam=beam, r_min_mm=1e-4).predict(HALF)
    live = b > 1e-6 * b.max(axis=1, keepdims=True)
    # before the far-field form the two grids differed by 1.5% at 1e-5 of the peak and 70% at 3.5e-6
    assert np.max(np.abs(a[live] / b[live] - 1)) < 5e-3


def test_the_far_field_form_matches_the_transform_where_both_hold(monkeypatch):
    lo, hi = _bins()
    br = np.linspace(0.01, 0.6, 60)
    beam = np.tile(2 / (np.pi * 0.15**2) * np.exp(-2 * br**2 / 0.15**2), (3, 1))
    fm = ForwardModel(lo, hi, beam_r_mm=br, beam=beam, r_min_mm=1e-4)
    monkeypatch.setattr(forward, "TAIL_SWITCH", 1e-12)  # the transform everywhere
    full, _ = fm.profile_and_peak(HALF)
    monkeypatch.setattr(forward, "TAIL_SWITCH", 1.0)  # the far-field form from 10 rms radii out
    monkeypatch.setattr(forward, "TAIL_BEAM_RADII", 10.0)
    far, _ = fm.profile_and_peak(HALF)
    # on the bins (what the fit compares), from 10 rms radii to 3 mm, where the profile is above 1e-3 of its
    # peak and the transform good to ~0.1% after the bin average (pointwise it rings by up to 2%)
    sel = (lo > 10 * fm.beam_rms_mm) & (hi < 3.0)
    assert sel.sum() > 5
    a, b = fm.bin_average(far)[:, sel], fm.bin_average(full)[:, sel]
    assert np.max(np.abs(a / b - 1)) < 5e-3  # O((beam / r)^2) = 0.1-1% and the transform's error


def test_appearance_noise_scales_with_the_packets_a_bin_gathers():
    e = np.linspace(0.0, 10.0, 101)  # Monte Carlo bins of 0.1 mm
    noise = {"r_edges_mm": e.tolist(), "rel_stderr": np.full((3, 100), 0.04).tolist()}
    # a bin inside one Monte Carlo bin keeps its error; one of four times its area gathers 4x the packets
    a_mc = math.pi * (5.1**2 - 5.0**2)
    lo, hi = np.array([5.02, 5.0]), np.array([5.08, math.sqrt(5.0**2 + 4 * a_mc / math.pi)])
    rel = appearance_rel_stderr(noise, lo, hi)
    assert rel[0, 0] == pytest.approx(0.04)
    assert rel[0, 1] == pytest.approx(0.02, rel=0.02)  # 1/sqrt(4); 2% for the neighbouring bin's larger area
    with pytest.raises(ValueError, match="appearance_noise"):
        appearance_rel_stderr({"r_edges_mm": [0, 1]}, lo, hi)


def test_an_assumed_index_is_warned_and_recorded():
    prof = synthetic_profile(HALF)
    bare = prof.__class__(**{**prof.__dict__, "sample_eta": None})
    with pytest.warns(FitWarning, match="refractive index assumed 1.4"):
        res = fit_profile(bare, free=["sigma_a", "sigma_s_prime"])
    assert res.provenance["eta_source"].startswith("assumed 1.4")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        res = fit_profile(prof, free=["sigma_a", "sigma_s_prime"])
    assert res.provenance["eta_source"] == "the profile's sample_eta"


def test_the_plot_reads_the_truth_and_scales_the_residuals(tmp_path):
    # the fit plot's table: truth values taken from a material by the fitted labels (per channel, shared, none
    # for the scale); and the PNG is written for a poor fit too (its residuals in the scaled sigma)
    prof = synthetic_profile(HALF)
    res = _fit(prof)
    tv = res.truth_values(HALF)
    np.testing.assert_allclose(tv[:3], HALF.layers[0].sigma_a)
    np.testing.assert_allclose(tv[3:6], HALF.layers[0].sigma_s_prime)
    assert np.all(np.isnan(res.truth_values(None)))
    assert res.truth() is None  # a profile made in memory names no capture
    tight = prof.__class__(**{**prof.__dict__, "stderr": prof.stderr / 5.0})
    poor = _fit(tight)
    assert poor.covariance_scaled
    poor.plot(tmp_path / "fit.png", truth=HALF)
    assert (tmp_path / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
