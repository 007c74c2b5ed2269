"""The acquire stage: synthetic captures of known materials measured back, and bad input.

Where the numbers come from: every expected profile is the synthetic
generator's own noise-free target, pi (L * b)(r) averaged over the same
pixels with the true geometry (``SyntheticCapture.expected``), so the
comparison isolates the acquisition (calibration, centring, binning, error
bars) from the physics that made L.  Agreement is judged by z = (measured -
expected) / sqrt(stderr^2 + (0.002 expected)^2) per bin and channel: chi^2 per
degree of freedom (mean z^2) < 2 and >= 97 % of |z| < 3.  The 0.2 % floor
stands for the geometric calibration (a board-fit pitch error of 1e-4..1e-3
shifts r and scales Q), which the per-bin stderr does not include; without
it the centred captures give chi^2/dof 1.0-1.7 already.  Pitch within 0.5 % and centre within 0.2 px are the issue's
tolerances.  Every generator is seeded.

A relative capture (no white reference) is compared with k * expected, k
fitted by weighted least squares, with the same z test; k itself must be
1 / (mean over R, G, B of the expected total in range) to 0.5 %, which is
what the stated normalisation (mean ``total_in_range`` = 1) implies.
"""

import json
import shutil
import subprocess
import sys
import warnings

import numpy as np
import pytest

from layerlux.acquire import AcquireWarning, Capture, RadialProfile, bin_edges, bin_image, measure, measure_with_image
from layerlux.acquire import hdr
from layerlux.acquire import synthetic as sy
from layerlux.acquire.capture import Camera
from layerlux.profiles import Layer, LayerStack

PLASTIC = LayerStack((Layer([0.05, 0.08, 0.15], [1.5, 1.8, 2.0], 1.49, float("inf"), name="plastic"),), name="plastic")
#: small and coarse: 240x180 px at 0.1 mm (24 x 18 mm field) keeps each round trip well under a second
SMALL = dict(size_px=(240, 180), pitch_mm=0.1, board_square_mm=3.0, board_marker_mm=2.2)
#: relative floor added in quadrature to stderr when comparing with the truth: the board fit's
#: pitch error (measured 1e-4 .. 1e-3 here) moves r and scales Q, which the per-bin stderr excludes
FLOOR = 0.002


@pytest.fixture(scope="module")
def diffusion_app():
    return sy.appearance_diffusion(PLASTIC, r_max_mm=30.0, dr_mm=0.01)


@pytest.fixture(scope="module")
def mc_app():
    # 200k photons per channel, ~1-2 s: the MC mean is the target, so its own noise does not enter z
    return sy.appearance_montecarlo(PLASTIC, 200_000, seed=3, r_max_mm=20.0, dr_mm=0.05)


def _make(tmp_path, app, *, seed=1, name="cap", fmt=".npy", **cfg):
    syn = sy.render_capture(app, sy.SynthConfig(**{**SMALL, **cfg}), seed=seed)
    path = sy.write_capture(syn, tmp_path / name, material=PLASTIC, fmt=fmt)
    return syn, path


def _z(syn, prof):
    exp = syn.expected(prof)
    return (prof.value - exp) / np.hypot(prof.stderr, FLOOR * exp)


def _check_roundtrip(syn, prof, *, centre_px=0.2):
    assert abs(prof.pixel_pitch_mm / syn.pitch_mm - 1) < 0.005
    assert np.hypot(*(prof.centre_px - np.array(syn.centre_px))) < centre_px
    z = _z(syn, prof)
    assert np.all(np.mean(z**2, axis=1) < 2.0), np.mean(z**2, axis=1)
    assert np.mean(np.abs(z) < 3) >= 0.97
    return z


def test_roundtrip_diffusion_exr(tmp_path, diffusion_app):
    syn, path = _make(tmp_path, diffusion_app, fmt=".exr")  # float16 EXR, as in sample_data
    prof = measure(Capture.from_json(path))
    _check_roundtrip(syn, prof)
    assert prof.warnings == ()
    assert np.allclose(prof.beam_radius_mm, 0.15, rtol=0.01)  # the synthetic Gaussian beam


def test_roundtrip_montecarlo(tmp_path, mc_app):
    syn, path = _make(tmp_path, mc_app)
    prof = measure(Capture.from_json(path))
    _check_roundtrip(syn, prof)
    assert prof.provenance["synthetic"]["source"] == "montecarlo"
    assert prof.provenance["synthetic"]["material_file"] == "material.json"


def test_saturated_core_and_offcentre_spot(tmp_path, diffusion_app):
    syn, path = _make(tmp_path, diffusion_app, saturate=0.2, spot_offset_px=(55.4, -40.6))
    prof = measure(Capture.from_json(path))
    assert prof.provenance["clipped_px"] > 0
    assert prof.r_lo_mm[0] > 0.2  # the clipped core is left out, not averaged
    _check_roundtrip(syn, prof)


def test_binning_kernel_matches_the_numpy_reference(diffusion_app):
    syn = sy.render_capture(diffusion_app, sy.SynthConfig(**SMALL, saturate=0.3), seed=6)
    img = syn.sample_frames[0][0] - np.float32(10.0)
    valid = img.max(axis=-1) < img.max() * 0.999
    edges, delta = bin_edges(12.0, syn.pitch_mm)
    a = bin_image(img, valid, syn.plane, syn.centre_px, edges, delta)
    b = bin_image(img, valid, syn.plane, syn.centre_px, edges, delta, fast=False)
    assert np.array_equal(a.count, b.count) and np.array_equal(a.clipped, b.clipped) and a.clipped.sum() > 0
    # the same sums in another order: float64 rounding only; the residual variance is a small
    # difference of large sums, so its rounding is amplified (1e-4 seen on the steep core)
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-9, atol=0)
    m = a.count >= 5  # the bins a profile keeps; a 1-2 pixel bin's variance is pure cancellation
    np.testing.assert_allclose(a.stderr[:, m], b.stderr[:, m], rtol=2e-3, atol=0)


def test_profile_json_round_trip(tmp_path, diffusion_app):
    syn, path = _make(tmp_path, diffusion_app)
    prof = measure(Capture.from_json(path))
    prof.to_json(tmp_path / "p.json")
    back = RadialProfile.from_json(tmp_path / "p.json")
    assert np.array_equal(back.value, prof.value) and np.array_equal(back.r_lo_mm, prof.r_lo_mm)
    # the same memory layout too, so that a fit of either does the same arithmetic
    for name in ("value", "stderr", "r_mm", "beam"):
        assert getattr(prof, name).flags.c_contiguous and getattr(back, name).flags.c_contiguous, name
    assert back.quantity == "pi_radiance_over_incident_power"
    d = json.loads((tmp_path / "p.json").read_text())
    assert d["format"] == "layerlux.profile/1"
    assert d["absolute"] is True and d["sample_eta"] is None and back.absolute is True and back.sample_eta is None
    # a file written before `absolute` and `sample_eta` existed: absolute as its white reference says
    for k in ("absolute", "sample_eta"):
        del d[k]
    assert RadialProfile.from_dict(d).absolute is True
    d["provenance"]["white_files"] = None
    assert RadialProfile.from_dict(d).absolute is False


def test_bracket_merges_to_the_linear_image(diffusion_app):
    # 6 frames 4x apart of an 8-bit camera with z = 255 (E/E_sat)^(1/2.2), merged with its table,
    # against the noise-free linear image: radially binned (so that shot noise averages out), every
    # bin above 1e-3 of the peak within 2 %, after fitting the camera's arbitrary overall scale
    cfg = sy.SynthConfig(**SMALL, bracket=6)
    syn = sy.render_capture(diffusion_app, cfg, seed=4)
    cam = Camera.from_dict(syn.camera)
    frames, times = [f for f, _ in syn.sample_frames], [t for _, t in syn.sample_frames]
    rate, valid = hdr.merge_bracket(frames, times, cam)
    truth = (syn.q_image() * sy._vignetting(cfg)[..., None]).astype(np.float32)
    edges, delta = bin_edges(8.0, syn.pitch_mm, max_bin_px=2.0)
    merged = bin_image(rate, valid, syn.plane, syn.centre_px, edges, delta).mean
    linear = bin_image(truth, valid, syn.plane, syn.centre_px, edges, delta).mean
    m = linear > 1e-3 * np.nanmax(linear)
    ratio = merged[m] / linear[m]
    rel = np.abs(ratio / np.median(ratio) - 1)
    assert rel.max() < 0.02, rel.max()


def test_missing_flat_field_warns_anisotropy(tmp_path, diffusion_app):
    syn, path = _make(tmp_path, diffusion_app, spot_offset_px=(60.0, 40.0), vignetting_scale=0.8)
    d = json.loads(path.read_text())
    del d["flat"]
    path.write_text(json.dumps(d))
    with pytest.warns(AcquireWarning, match="not isotropic"):
        prof = measure(Capture.from_json(path))
    assert any("isotropic" in w for w in prof.warnings)


def test_cut_off_profile_warns(tmp_path, diffusion_app):
    syn, path = _make(tmp_path, diffusion_app)
    d = json.loads(path.read_text())
    d["analysis"] = {"r_max_mm": 2.0}
    path.write_text(json.dumps(d))
    with pytest.warns(AcquireWarning, match="cut off"):
        measure(Capture.from_json(path))


# -- bad input: one clear ValueError each ---------------------------------------------------------
@pytest.fixture(scope="module")
def good_capture(tmp_path_factory, diffusion_app):
    tmp = tmp_path_factory.mktemp("good")
    _, path = _make(tmp, diffusion_app)
    return path


def _variant(good, tmp_path, edit=None, files=None):
    """A copy of the good capture folder, with the JSON edited and/or files replaced."""
    dst = tmp_path / "cap"
    shutil.copytree(good.parent, dst)
    d = json.loads((dst / "capture.json").read_text())
    if edit:
        edit(d)
    (dst / "capture.json").write_text(json.dumps(d))
    for name, writer in (files or {}).items():
        writer(dst / name)
    return dst / "capture.json"


def _npy(arr):
    return lambda p: np.save(p, arr)


H, W = SMALL["size_px"][1], SMALL["size_px"][0]


@pytest.mark.parametrize(
    "edit, files, words",
    [
        (lambda d: d["sample"].update(file="nothere.npy"), None, "does not exist"),
        (None, {"sample.npy": lambda p: p.write_bytes(b"not an array")}, "not a readable .npy"),
        (None, {"sample.npy": _npy(np.ones((H, W), np.float32))}, r"must hold an \(H, W, 3\) array"),
        (None, {"sample.npy": _npy(np.zeros((H, W, 3), np.float32))}, "black"),
        (lambda d: d["camera"].update(saturation_level=1.0, black_level=0.0), None, "saturated everywhere"),
        (lambda d: d["sample"].update(exposure_s="fast"), None, "exposure_s must be a number"),
        (lambda d: d["board"].update(squares_x="9"), None, "squares_x must be an integer"),
        (lambda d: d["board"].update(dictionary="DICT_4X4_50"), None, "no usable ChArUco board"),
        (lambda d: d.update(format="layerlux.capture/0"), None, "format"),
        (lambda d: d["white"].pop("reflectance"), None, "reflectance is missing"),
        (lambda d: d.update(pixel_pitch_mm=0.1), None, "exactly one of 'board' .* or 'pixel_pitch_mm' .*; got both"),
        (lambda d: d.pop("board"), None, "exactly one of 'board' .* or 'pixel_pitch_mm' .*; got neither"),
        (lambda d: (d.pop("board"), d.update(pixel_pitch_mm=-0.1)), None, r"pixel_pitch_mm must be in \[1e-05, 10\] mm"),
        (lambda d: d.update(sample_eta="1.5"), None, r"sample_eta must be a number in \[1, 4\]"),
        (lambda d: d.update(sample_eta=0.0), None, r"sample_eta must be in \[1, 4\]"),
        (lambda d: d.update(dark={"bracket": [{"file": "flat.npy", "exposure_s": 1.0}, {"file": "flat.npy", "exposure_s": 2.0}]}),
         None, "dark.bracket must have the sample's exposures"),  # fmt: skip
        (lambda d: d.update(dark={"file": "board.png"}), None, "dark frames .* differ in size|RGB image"),
    ],
)
def test_bad_input_is_one_clear_value_error(tmp_path, good_capture, edit, files, words):
    path = _variant(good_capture, tmp_path, edit, files)
    with pytest.raises(ValueError, match=words):
        measure(Capture.from_json(path))


def test_unreadable_exr_and_wrong_channels(tmp_path):
    import OpenEXR

    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01 garbage")
    with pytest.raises(ValueError, match="not a readable OpenEXR"):
        hdr.read_image(bad)
    y = tmp_path / "y.exr"
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                      {"Y": np.ones((16, 16), np.float32)}) as f:  # fmt: skip
        f.write(str(y))
    with pytest.raises(ValueError, match="R, G, B"):
        hdr.read_image(y)


def test_spot_outside_the_frame(tmp_path, good_capture, diffusion_app):
    # a spot beyond the right edge: its glow enters the frame, its brightest point is on the edge
    syn = sy.render_capture(diffusion_app, sy.SynthConfig(**SMALL, spot_offset_px=(140.0, 0.0)), seed=5)
    path = _variant(good_capture, tmp_path, files={"sample.npy": _npy(syn.sample_frames[0][0])})
    with pytest.raises(ValueError, match="outside the frame"):
        measure(Capture.from_json(path))


def test_blank_board(tmp_path, good_capture):
    import cv2

    path = _variant(good_capture, tmp_path, files={"board.png": lambda p: cv2.imwrite(str(p), np.full((H, W), 200, np.uint8))})
    with pytest.raises(ValueError, match="no usable ChArUco board"):
        measure(Capture.from_json(path))


# -- the command line -----------------------------------------------------------------------------
def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "layerlux", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_acquire_writes_profile_and_plot(tmp_path, good_capture):
    out, png = tmp_path / "o" / "p.json", tmp_path / "o" / "p.png"
    res = _cli("acquire", str(good_capture), "--out", str(out), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    assert "pitch" in res.stdout and "centre" in res.stdout
    assert RadialProfile.from_json(out).n_bins > 10
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.parent.iterdir()) == ["p.json", "p.png"]


@pytest.mark.parametrize(
    "edit, files, word",
    [
        (None, {"sample.npy": _npy(np.full((H, W, 3), 10.0, np.float32))}, "black"),
        (lambda d: d["sample"].update(exposure_s=[1]), None, "exposure_s"),
    ],
)
def test_cli_bad_input_is_one_line_no_output(tmp_path, good_capture, edit, files, word):
    path = _variant(good_capture, tmp_path, edit, files)
    out = tmp_path / "out"
    res = _cli("acquire", str(path), "--out", str(out / "p.json"), "--plot", str(out / "p.png"))
    assert res.returncode == 2
    # stderr holds the progress bar (one line, carriage returns) and the one error line
    err = [x for x in res.stderr.splitlines() if "error:" in x]
    assert len(err) == 1 and word in err[0] and "Traceback" not in res.stderr
    assert not out.exists()


def test_cli_missing_capture(tmp_path):
    res = _cli("acquire", "nothere.json", "--out", "p.json", cwd=tmp_path)
    assert res.returncode == 2 and "does not exist" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_cli_synth_then_acquire(tmp_path):
    mat = tmp_path / "m.json"
    PLASTIC.to_json(mat)
    cap = tmp_path / "cap"
    res = _cli("synth", str(mat), "--out-dir", str(cap), "--source", "diffusion", "--size", "240x180", "--pitch", "0.1", "--format", "npy")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in cap.iterdir()) == ["board.png", "capture.json", "flat.npy", "material.json", "sample.npy", "white.npy"]
    res = _cli("synth", str(mat), "--out-dir", str(cap))  # not empty: refused before any work
    assert res.returncode == 2 and "not an empty folder" in res.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AcquireWarning)  # a 24 x 18 mm field cuts this profile a little
        prof = measure(Capture.from_json(cap / "capture.json"))
    assert prof.provenance["synthetic"]["source"] == "diffusion"


# -- the optional parts: no white reference, pitch without a board, dark frame, refractive index ------
@pytest.fixture(scope="module")
def square_syn(diffusion_app):
    """A camera square to the sample (no perspective: a pure scale is the exact plane map), with a board."""
    return sy.render_capture(diffusion_app, sy.SynthConfig(**SMALL, perspective=(0.0, 0.0)), seed=11)


def test_relative_capture_round_trip(tmp_path, square_syn):
    path = sy.write_capture(square_syn, tmp_path / "rel", fmt=".npy", white=False)
    assert "white" not in json.loads(path.read_text())
    prof = measure(Capture.from_json(path))
    assert prof.absolute is False and prof.beam.shape == (3, 0) and np.all(np.isnan(prof.beam_radius_mm))
    # the stated normalisation: the mean over R, G, B of sum(value * annulus area) is 1
    np.testing.assert_allclose(prof.total_in_range.mean(), 1.0, rtol=1e-12)
    exp = square_syn.expected(prof)
    w = 1.0 / prof.stderr**2
    k = np.sum(w * prof.value * exp) / np.sum(w * exp**2)
    # k from the normalisation alone; 0.5 %: the FLOOR-sized geometric error on the sums, and noise
    k_norm = 1.0 / np.mean(np.sum(exp * prof.annulus_area_mm2, axis=1))
    assert abs(k / k_norm - 1) < 0.005, (k, k_norm)
    z = (prof.value - k * exp) / np.hypot(prof.stderr, FLOOR * k * exp)
    assert np.all(np.mean(z**2, axis=1) < 2.0), np.mean(z**2, axis=1)
    assert np.mean(np.abs(z) < 3) >= 0.97
    assert abs(prof.pixel_pitch_mm / square_syn.pitch_mm - 1) < 0.005
    # the JSON says so: absolute false, the beam radius null, the unit relative
    prof.to_json(tmp_path / "p.json")
    d = json.loads((tmp_path / "p.json").read_text())
    assert d["absolute"] is False and d["beam_radius_mm"] == [None, None, None] and "relative" in d["units"]["value"]
    back = RadialProfile.from_json(tmp_path / "p.json")
    assert back.absolute is False and np.array_equal(back.value, prof.value) and np.all(np.isnan(back.beam_radius_mm))


def test_pitch_only_capture_and_sample_eta(tmp_path, square_syn):
    path = sy.write_capture(square_syn, tmp_path / "pitch", fmt=".npy", pitch_only=True, sample_eta=1.49)
    d = json.loads(path.read_text())
    assert "board" not in d and d["pixel_pitch_mm"] == square_syn.pitch_mm and d["sample_eta"] == 1.49
    assert not (path.parent / "board.png").exists()
    prof = measure(Capture.from_json(path))
    assert prof.pixel_pitch_mm == square_syn.pitch_mm  # given, so exact: a pure scale, X = p x
    assert prof.provenance["board"] is None and prof.provenance["scale_from"] == "pixel_pitch_mm"
    _check_roundtrip(syn=square_syn, prof=prof)  # centre within 0.2 px, profile within its error bars
    assert prof.absolute is True and prof.sample_eta == 1.49
    prof.to_json(tmp_path / "p.json")
    assert json.loads((tmp_path / "p.json").read_text())["sample_eta"] == 1.49
    assert RadialProfile.from_json(tmp_path / "p.json").sample_eta == 1.49


def test_dark_frame_is_subtracted(tmp_path, diffusion_app):
    # a fixed pattern of mean 1 DN in every frame: against a sample tail of ~1e-3 DN per pixel, it
    # swamps the profile unless the dark frame removes it
    syn = sy.render_capture(diffusion_app, sy.SynthConfig(**SMALL, dark_pattern_dn=1.0), seed=12)
    path = sy.write_capture(syn, tmp_path / "dark", fmt=".npy")
    d = json.loads(path.read_text())
    assert d["dark"] == {"file": "dark.npy", "exposure_s": 1.0}
    prof = measure(Capture.from_json(path))
    _check_roundtrip(syn, prof)
    assert prof.provenance["dark_files"] == ["dark.npy"] and prof.provenance["invalid_px"] == 0
    # without the dark frame the same images miss the truth by far more than their error bars
    del d["dark"]
    path.write_text(json.dumps(d))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AcquireWarning)  # the pattern's floor looks like a cut-off tail
        raw = measure(Capture.from_json(path))
    z = _z(syn, raw)
    assert np.all(np.mean(z**2, axis=1) > 100.0) and np.mean(np.abs(z) < 3) < 0.5, np.mean(z**2, axis=1)
    # a dark frame with 100 hot pixels the images lack: negative after subtraction, masked, warned
    dark = np.load(path.parent / "dark.npy")
    rng = np.random.default_rng(0)
    ys, xs = np.divmod(rng.choice(H * 60, 100, replace=False), 60)  # 100 pixels left of the spot (x ~ 132 px)
    dark[ys, xs] += 50.0
    np.save(path.parent / "dark.npy", dark)
    d["dark"] = {"file": "dark.npy", "exposure_s": 1.0}
    path.write_text(json.dumps(d))
    with pytest.warns(AcquireWarning, match="negative after dark subtraction"):
        masked = measure(Capture.from_json(path))
    assert masked.provenance["invalid_px"] == 100
    _check_roundtrip(syn, masked)


def test_non_finite_pixels_are_masked(tmp_path, good_capture):
    img = np.load(good_capture.parent / "sample.npy")
    img[[5, 6, 170, 171, 90], [5, 200, 10, 230, 20], [0, 1, 2, 0, 1]] = [np.nan, np.inf, -np.inf, np.nan, np.nan]
    path = _variant(good_capture, tmp_path, files={"sample.npy": _npy(img)})
    with pytest.warns(AcquireWarning, match="5 pixels hold NaN or infinite"):
        prof = measure(Capture.from_json(path))
    assert prof.provenance["invalid_px"] == 5 and np.all(np.isfinite(prof.value))


def test_cli_synth_variants_then_acquire_with_plot(tmp_path):
    mat = tmp_path / "m.json"
    PLASTIC.to_json(mat)
    cap = tmp_path / "cap"
    res = _cli("synth", str(mat), "--out-dir", str(cap), "--source", "diffusion", "--size", "240x180", "--pitch", "0.1",
               "--format", "npy", "--no-white", "--pitch-only", "--dark", "--eta")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in cap.iterdir()) == ["capture.json", "dark.npy", "flat.npy", "material.json", "sample.npy"]
    d = json.loads((cap / "capture.json").read_text())
    assert d["pixel_pitch_mm"] == pytest.approx(0.1, rel=1e-9) and d["sample_eta"] == 1.49 and "white" not in d
    out, png = tmp_path / "o" / "p.json", tmp_path / "o" / "p.png"
    res = _cli("acquire", str(cap / "capture.json"), "--out", str(out), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    assert "relative profile (no white reference): scale unknown" in res.stdout
    prof = RadialProfile.from_json(out)
    assert prof.absolute is False and prof.sample_eta == 1.49 and prof.provenance["dark_files"] == ["dark.npy"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_diagnostic_png_has_the_image_panel(tmp_path, good_capture):
    import matplotlib.image

    from layerlux.acquire.plot import plot_profile

    m = measure_with_image(Capture.from_json(good_capture))
    assert m.image.shape == (H, W, 3) and m.valid.shape == (H, W)
    with_img, without = tmp_path / "a.png", tmp_path / "b.png"
    plot_profile(with_img, m.profile, image=m.image, valid=m.valid)  # plane from the profile's provenance
    plot_profile(without, m.profile)
    a, b = matplotlib.image.imread(with_img), matplotlib.image.imread(without)
    assert a.shape[1] > 1.3 * b.shape[1]  # a third panel: the image with its centre and rings
    # the panel shows the spot: magma's bright end (yellow-white) appears, and the lime centre cross
    assert np.any((a[..., 0] > 0.9) & (a[..., 1] > 0.85) & (a[..., 2] < 0.8))
    assert np.any((a[..., 0] < 0.2) & (a[..., 1] > 0.9) & (a[..., 2] < 0.2))


def test_profile_json_round_trip_with_unknown_values(tmp_path):
    # A profile built by hand may leave the pitch and the centre unknown (NaN):
    # they are written as null and read back as NaN, not refused by the JSON
    # writer (allow_nan=False keeps the files strict JSON).
    import dataclasses

    from layerlux.acquire import RadialProfile

    n = 5
    base = RadialProfile(
        r_mm=np.linspace(0.1, 1.0, n), r_lo_mm=np.linspace(0.0, 0.9, n), r_hi_mm=np.linspace(0.2, 1.1, n),
        value=np.ones((3, n)), stderr=np.full((3, n), 0.01), count=np.full(n, 10), coverage=np.ones(n),
        beam_r_mm=np.zeros(0), beam=np.zeros((3, 0)), beam_stderr=np.zeros((3, 0)), beam_radius_mm=np.full(3, np.nan),
    )  # fmt: skip
    prof = dataclasses.replace(base, pixel_pitch_mm=float("nan"), centre_px=np.full(2, np.nan))
    path = tmp_path / "p.json"
    prof.to_json(path)
    back = RadialProfile.from_json(path)
    assert np.isnan(back.pixel_pitch_mm) and np.all(np.isnan(back.centre_px))
    np.testing.assert_array_equal(back.value, prof.value)
