"""The round trip that matters: Monte Carlo -> synthetic capture -> acquire -> fit -> compare with the truth.

The appearance comes from the Monte Carlo (independent of the diffusion model
the fit uses), so what is left is diffusion's own error plus the pipeline's;
benchmarks/reports/fit_accuracy.md measures it over all Jensen materials with
1M photons.  Here: apple (albedo' 0.999 / 0.999 / 0.98), 60 000 photons per
channel, a 320x240 capture; about 6 s on the 2-core development machine.
"""

import warnings

import numpy as np
import pytest

from layerlux.acquire.capture import Capture
from layerlux.acquire.pipeline import measure
from layerlux.acquire.synthetic import SynthConfig, appearance_montecarlo, frame_radius_mm, render_capture, write_capture
from layerlux.fit import FitWarning, fit_profile
from layerlux.profiles import Layer, LayerStack

TRUTH = LayerStack.preset("apple")


@pytest.fixture(scope="module")
def apple_profile(tmp_path_factory):
    cfg = SynthConfig(size_px=(320, 240), pitch_mm=0.2, beam_radius_mm=0.3, spot_offset_px=(3.3, -2.7))
    app = appearance_montecarlo(TRUTH, 60_000, seed=11, r_max_mm=1.05 * frame_radius_mm(cfg) + 1.0, dr_mm=0.1)
    syn = render_capture(app, cfg, seed=12)
    path = write_capture(syn, tmp_path_factory.mktemp("cap") / "apple", material=TRUTH, fmt=".npy", sample_eta=1.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a cut-off warning: the frame holds ~4 diffusion lengths in R
        return measure(Capture.from_json(path))


def _fit(profile, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        return fit_profile(profile, LayerStack((Layer(0.01, 1.0, 1.3, np.inf),)), free=["sigma_a", "sigma_s_prime"], **kw)


@pytest.fixture(scope="module")
def fits(apple_profile):
    out = {src: _fit(apple_profile, model="diffusion", source=src) for src in ("point", "extended")}
    out["exact"] = _fit(apple_profile)
    return out


def _errors(res):
    L, T = res.stack.layers[0], TRUTH.layers[0]
    return L.sigma_s_prime / T.sigma_s_prime - 1, L.sigma_a / T.sigma_a - 1


def test_monte_carlo_capture_round_trip(fits, apple_profile):
    assert "Monte Carlo noise" in apple_profile.provenance["stderr_includes"]
    # The extended source (closest to the Monte Carlo, fit_accuracy.md sec. 1-2): at 1M photons apple
    # comes back with sigma_s' 5-11% low and sigma_a ~10% high; this capture (60k photons: ~3x the
    # noise) measured -5.5/-0.2/-8.8% and -4.3/-16.9/+4.5%.  Bounds: those plus a margin for the noise.
    res = fits["extended"]
    # the error bars hold the capture's own Monte Carlo noise (60k packets: 5-10% per bin), which is as large
    # as diffusion's model error here, so even this fit passes the chi^2 test (reduced ~0.7); with that noise
    # left out every fit of this capture failed it (reduced chi^2 ~3e3)
    assert res.status == "converged", res.message
    es, ea = _errors(res)
    assert np.all(np.abs(es) < 0.15), es
    assert np.all(np.abs(ea) < 0.30), ea
    assert res.stack.layers[0].eta == 1.3 and res.stack.layers[0].semi_infinite


def test_point_source_model_error(fits):
    # The core's point-source dipole (the default): diffusion model error, not fit error (the fit recovers
    # its own model's captures to ~1%, fit_accuracy.md sec. 3): sigma_s' 10-20% low, sigma_a 30-50% high
    # here; the extended source is closer in sigma_s' in every channel.
    res = fits["point"]
    assert res.status == "converged", res.message
    es, ea = _errors(res)
    assert np.all((es < 0) & (es > -0.3)), es
    assert np.all((ea > 0) & (ea < 0.8)), ea
    es_ext, _ = _errors(fits["extended"])
    assert np.all(np.abs(es_ext) < np.abs(es)), (es_ext, es)


def test_exact_model_recovers_the_truth(fits):
    # the same capture fitted with the default, exact model (tables + single scattering, the synthetic camera's
    # 15-degree exit cone): no model error is left, only the capture's noise (60k packets in the Monte Carlo
    # that made it); printed for the record
    res = fits["exact"]
    assert res.radiance_model == "exact"
    es, ea = _errors(res)
    print("exact model: sigma_s' errors", es, "sigma_a errors", ea)
    es_point, ea_point = _errors(fits["point"])
    assert np.all(np.abs(es) < np.abs(es_point)) and np.all(np.abs(ea) < np.abs(ea_point)), (es, ea)
