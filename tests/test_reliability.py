"""Hostile input through the command line: one-line errors, all-or-nothing outputs, bounded work.

The cases are rows of the reliability issue's table (each failed before its fix); the
whole table is rerun by hand with benchmarks/hostile_inputs.py.
"""

import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

from layerlux.cli._common import Outputs, Progress
from layerlux.profiles import Layer

SAMPLE = REPO / "sample_data" / "two_layer.json"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "layerlux", *args], capture_output=True, text=True, cwd=cwd)


def _material(tmp_path, **layer):
    base = {"sigma_a": [0.01] * 3, "sigma_s_prime": [1.0] * 3, "eta": 1.4, "g": 0.0, "thickness_mm": None}
    base.update(layer)
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"format": "layerlux.material/1", "layers": [base]}))
    return path


def _error_line(out) -> str:
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert "Traceback" not in out.stderr, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, out.stderr
    return lines[0]


def _unwritable(tmp_path):
    # a folder that cannot be made: its parent is a regular file (chmod does not stop root, this does)
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    return blocker / "x.png"


@pytest.mark.parametrize("command, out_name", [("profile", "p.csv"), ("mc", "m.json")])
def test_an_unwritable_plot_leaves_no_out_file(tmp_path, command, out_name):
    # the --out file used to be written before the --plot failed and was left behind
    plot = _unwritable(tmp_path)
    extra = ["--photons", "2000"] if command == "mc" else ["--samples", "50"]
    out = run(command, str(SAMPLE), "--out", str(tmp_path / out_name), "--plot", str(plot), *extra)
    line = _error_line(out)
    assert "--plot" in line and str(plot) in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing written, no temporaries


def test_a_failed_run_keeps_the_old_output(tmp_path):
    # all-or-nothing also means nothing lost: an existing file of the same name is left as it was
    csv = tmp_path / "p.csv"
    csv.write_text("old")
    out = run("profile", str(SAMPLE), "--out", str(csv), "--plot", str(_unwritable(tmp_path)), "--samples", "50")
    _error_line(out)
    assert csv.read_text() == "old"


def test_an_error_after_the_outputs_are_reserved_leaves_nothing(tmp_path):
    # the outputs are reserved (and so checked writable) before the material is read; the Monte Carlo
    # then refuses a non-absorbing half-space: neither output nor a temporary remains
    mat = _material(tmp_path, sigma_a=[0.0] * 3)
    out = run("mc", str(mat), "--out", str(tmp_path / "m.json.out.json"), "--plot", str(tmp_path / "m.png"),
              "--photons", "2000")  # fmt: skip
    line = _error_line(out)
    assert "sigma_a" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_outputs_commit_and_discard(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.png"
    outs = Outputs()
    assert outs.add(str(a), (".csv",), "--out") == a and outs.add(None, (".png",), "--plot") is None
    outs.add(str(b), (".png",), "--plot")
    outs.temp(a).write_text("1")
    with pytest.raises(ValueError, match="--plot .*nothing was written"):
        outs.commit(report=False)  # b's temporary is still empty: nothing renamed
    assert not a.exists() and not b.exists()
    outs.temp(b).write_text("2")
    outs.commit(report=False)
    assert a.read_text() == "1" and b.read_text() == "2"
    outs = Outputs()
    outs.add(str(a), (".csv",), "--out")
    outs.temp(a).write_text("new")
    outs.discard()
    assert a.read_text() == "1" and sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.png"]


def test_progress_off_a_terminal_is_one_line_a_tenth():
    # a log used to get one endless line of \r redraws
    stream = io.StringIO()
    bar = Progress(1000, "work", stream=stream)
    for i in range(1001):
        bar.update(i)
    bar.close()
    text = stream.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 11 and lines[-1].startswith("work [") and "100.0%" in lines[-1], lines


def test_progress_of_a_failed_run_does_not_say_100_percent():
    stream = io.StringIO()
    bar = Progress(1.0, "work", stream=stream)
    try:
        try:
            bar.update(0.35)
            raise RuntimeError("boom")
        finally:
            bar.close()
    except RuntimeError:
        pass
    assert "100.0%" not in stream.getvalue() and "(stopped)" in stream.getvalue()


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("sigma_s_prime", 1e300, "sigma_s_prime must be <= 100000"),
        ("sigma_s_prime", 1e-300, "sigma_s_prime must be >= 1e-06"),
        ("sigma_a", 1e300, "sigma_a must be <= 100000"),
        ("eta", 1e6, "eta must be a refractive index in [1, 4]"),
        ("eta", 0.5, "eta must be a refractive index in [1, 4]"),
        ("thickness", 1e-300, "thickness must be in [1e-06, 1e+06] mm"),
        ("thickness", 1e9, "thickness must be in [1e-06, 1e+06] mm"),
    ],
)
def test_layer_refuses_values_outside_radiative_transfer(field, value, words):
    # these values used to give NaN or Inf profiles (exit 0), a ZeroDivisionError, or a Monte Carlo
    # that never finished (steps of 1/sigma underflowing against millimetre positions)
    kw = dict(sigma_a=0.01, sigma_s_prime=1.0, eta=1.4, thickness=1.0)
    kw[field] = value
    with pytest.raises(ValueError) as err:
        Layer(**kw)
    assert words in str(err.value)


def test_layers_at_the_limits_are_finite():
    from layerlux.profiles import LayerStack, reflectance, total_reflectance, total_transmittance

    r = np.array([0.0, 1e-3, 0.1, 10.0])
    for kw in (dict(sigma_a=1e5, sigma_s_prime=1.0), dict(sigma_a=0.0, sigma_s_prime=1e5),
               dict(sigma_a=1e-3, sigma_s_prime=1e-6), dict(sigma_a=1.0, sigma_s_prime=1.0, eta=4.0)):  # fmt: skip
        kw.setdefault("eta", 1.4)
        for d in (1e-6, 1.0, math.inf):
            stack = LayerStack((Layer(thickness=d, **kw),) + (() if math.isinf(d) else (Layer(0.1, 1.0, 1.4, math.inf),)))
            for model in ("diffusion", "auto"):
                R = reflectance(stack, r, model=model)
                tr, tt = total_reflectance(stack, model=model), total_transmittance(stack, model=model)
                assert np.all(np.isfinite(R)) and np.all(R >= 0), (kw, d, model)
                assert np.all((tr >= 0) & (tr <= 1) & (tr + tt <= 1 + 1e-9)), (kw, d, model, tr, tt)


def test_profile_samples_have_a_bound(tmp_path):
    # --samples 1000000000 used to run without end
    out = run("profile", str(SAMPLE), "--out", str(tmp_path / "p.csv"), "--samples", "1000000000")
    line = _error_line(out)
    assert "--samples" in line and "1000000" in line
    assert list(tmp_path.iterdir()) == []


def test_a_changed_display_mesh_cache_is_computed_again(tmp_path):
    # a cache file with half its triangles used to be drawn as it was (a holed bunny, exit 0)
    from layerlux.render.mesh import display_mesh, icosphere

    mesh = icosphere(4, 10.0)  # 5120 triangles
    first = display_mesh(mesh, 1000, cache=tmp_path)
    (path,) = tmp_path.glob("display-*.npz")
    with np.load(path) as z:
        data = dict(z)
    data["faces"] = data["faces"][: len(data["faces"]) // 2]
    np.savez(path, **data)
    again = display_mesh(mesh, 1000, cache=tmp_path)
    assert "fails its checksum" in again.cache_note and str(path) in again.cache_note
    assert np.array_equal(again.mesh.faces, first.mesh.faces)
    path.write_bytes(b"garbage")
    assert "could not be read" in display_mesh(mesh, 1000, cache=tmp_path).cache_note
    served = display_mesh(mesh, 1000, cache=tmp_path)  # the file rewritten by the call before
    assert served.cache_note == "" and np.array_equal(served.mesh.faces, first.mesh.faces)


@pytest.mark.parametrize("bad", ["nan", "inf", "face"])
def test_a_mesh_with_unreadable_vertices_or_faces_is_refused(tmp_path, bad):
    # NaN / Inf vertices used to be dropped by the reader, with the faces using them, and another
    # shape rendered; an out-of-range face index in an OBJ was taken as some other vertex
    from layerlux.render.mesh import load_mesh

    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    f = [[1, 3, 2], [1, 2, 4], [1, 4, 3], [2, 3, 4]]
    if bad in ("nan", "inf"):
        v[3][0] = bad
    else:
        f[3][2] = 9
    path = tmp_path / "m.obj"
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a} {b} {c}\n" for a, b, c in f))
    with pytest.raises(ValueError, match="m.obj"):
        load_mesh(path)
    if bad != "face":
        ply = tmp_path / "m.ply"
        body = "".join(f"{a} {b} {c}\n" for a, b, c in v) + "".join(f"3 {a - 1} {b - 1} {c - 1}\n" for a, b, c in f)
        ply.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                       "element face 4\nproperty list uchar int vertex_indices\nend_header\n" + body)  # fmt: skip
        with pytest.raises(ValueError, match="declares 4 vertices and 4 faces but only 3 and 1"):
            load_mesh(ply)


def test_a_dark_framed_exr_capture_is_measured(tmp_path):
    # `synth --dark` in the default EXR format used to make captures that acquire refused ("the white
    # reference is clipped ... in ~240 pixels"): an unlit frame differs from its dark frame only by
    # the half-float rounding, which the negative-pixel test took for pixels below zero
    cap = tmp_path / "cap"
    made = run("synth", "--preset", "skin1", "--out-dir", str(cap), "--size", "160x120", "--pitch-only", "--dark",
               "--source", "diffusion")  # fmt: skip
    assert made.returncode == 0, made.stderr
    out = run("acquire", str(cap / "capture.json"), "--out", str(tmp_path / "p.json"))
    assert out.returncode == 0, out.stderr
    assert "dark frame subtracted" in out.stdout


def _exp_profile(kappa, noise, rng, r_end=10.0, n=100):
    edges = np.linspace(0.0, r_end, n + 1)
    r_lo, r_hi = edges[:-1], edges[1:]
    rc = 0.5 * (r_lo + r_hi)
    q = np.exp(-kappa * rc)
    err = np.full((3, n), noise)
    value = q[None, :] + rng.normal(0.0, noise, (3, n))
    return r_lo, r_hi, value, err


def test_tail_fraction_against_the_exponential_it_assumes():
    # Q = exp(-kappa r) cut at R: the energy beyond over the energy inside is, exactly,
    # e^{-kR} (R/k + 1/k^2) / (1/k^2 - e^{-kR} (R/k + 1/k^2)); 1e-5 noise, bins of 0.1 mm
    from layerlux.acquire.radial import tail_fraction

    rng = np.random.default_rng(3)
    for kappa in (0.3, 0.6):
        r_lo, r_hi, value, err = _exp_profile(kappa, 1e-5, rng)
        frac, k = tail_fraction(r_lo, r_hi, value, err)
        R = 10.0
        beyond = math.exp(-kappa * R) * (R / kappa + 1 / kappa**2)
        exact = beyond / (1 / kappa**2 - beyond)
        # eight bins over 0.8 mm at SNR 250-500 (kappa 0.6): kappa to ~1%, 5 seeds gave at most 1.2%
        np.testing.assert_allclose(k, kappa, rtol=0.03)
        np.testing.assert_allclose(frac, exact, rtol=0.04)  # 5 seeds: at most 1.6%


def test_tail_fraction_of_noise_is_zero_or_unknown_never_one():
    # noisy outer bins used to give exactly 1.0 ("100 % lies beyond") or a fit through a lone outlier
    from layerlux.acquire.radial import tail_fraction

    rng = np.random.default_rng(4)
    r_lo, r_hi, value, err = _exp_profile(2.0, 1e-3, rng)  # in the noise from ~3.5 mm on
    value[:, -3] = 10e-3  # one 10-sigma outlier near the edge
    frac, _ = tail_fraction(r_lo, r_hi, value, err)
    np.testing.assert_array_equal(frac, 0.0)
    flat = np.full_like(value, 0.05) + rng.normal(0.0, 1e-3, value.shape)  # a background that does not decay
    frac, _ = tail_fraction(r_lo, r_hi, flat, err)
    assert np.all(np.isnan(frac))


def test_an_8_bit_bracket_is_calibrated_like_a_linear_capture(tmp_path):
    # an 8-bit white frame reads a few DN everywhere (read noise clipped at zero through the gamma
    # curve); summed over the disc it used to double the white's power and halve every calibrated
    # value (total in range 0.51x a linear capture's, beam radius 8 mm for 0.15); the profile's
    # own far floor is flagged as a tail that does not decay
    from layerlux.acquire.radial import RadialProfile

    totals = {}
    for name, extra in (("lin", ["--format", "npy"]), ("br", ["--bracket", "4"])):
        made = run("synth", "--preset", "skin1", "--out-dir", str(tmp_path / name), "--size", "320x240",
                   "--source", "diffusion", "--pitch-only", "--pitch", "0.08", *extra)  # fmt: skip
        assert made.returncode == 0, made.stderr
        out = run("acquire", str(tmp_path / name / "capture.json"), "--out", str(tmp_path / f"{name}.json"))
        assert out.returncode == 0, out.stderr
        prof = RadialProfile.from_json(tmp_path / f"{name}.json")
        totals[name] = prof.total_in_range
        if name == "br":
            assert "background level outside the beam" in out.stdout
            np.testing.assert_allclose(prof.beam_radius_mm, 0.15, rtol=0.05)
    # the bracket's own quantisation and its far floor: within 2% of the linear capture
    np.testing.assert_allclose(totals["br"], totals["lin"], rtol=0.02)


@pytest.fixture(scope="module")
def npy_capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cap") / "c"
    made = run("synth", "--preset", "skin1", "--out-dir", str(folder), "--size", "160x120", "--format", "npy",
               "--source", "diffusion", "--pitch-only")  # fmt: skip
    assert made.returncode == 0, made.stderr
    return folder


def _copy_capture(src, dst, **sample):
    import shutil

    shutil.copytree(src, dst)
    doc = json.loads((dst / "capture.json").read_text())
    doc["sample"].update(sample)
    (dst / "capture.json").write_text(json.dumps(doc))
    return dst / "capture.json"


@pytest.mark.parametrize("how", ["parent", "absolute", "symlink"])
def test_a_capture_reads_only_its_own_folder(tmp_path, npy_capture, how):
    # `../outside/x.npy` and absolute paths used to be read; a symbolic link to a system file was
    # opened and read before being rejected
    outside = tmp_path / "outside"
    outside.mkdir()
    np.save(outside / "x.npy", np.load(npy_capture / "sample.npy"))
    if how == "parent":
        cap = _copy_capture(npy_capture, tmp_path / "c", file="../outside/x.npy")
    elif how == "absolute":
        cap = _copy_capture(npy_capture, tmp_path / "c", file=str(outside / "x.npy"))
    else:
        cap = _copy_capture(npy_capture, tmp_path / "c")
        (tmp_path / "c" / "sample.npy").unlink()
        (tmp_path / "c" / "sample.npy").symlink_to(outside / "x.npy")
    out = run("acquire", str(cap), "--out", str(tmp_path / "p.json"))
    line = _error_line(out)
    assert "capture.sample.file" in line and "outside the capture's folder" in line and "--allow-outside" in line
    assert not (tmp_path / "p.json").exists()
    allowed = run("acquire", str(cap), "--out", str(tmp_path / "p.json"), "--allow-outside")
    assert allowed.returncode == 0, allowed.stderr


@pytest.mark.parametrize("content, words", [
    (b"", "is not a readable .npy array: it is empty"),
    ("rgba", "must hold an (H, W, 3) array, got shape (120, 160, 4)"),
])  # fmt: skip
def test_a_bad_npy_image_is_one_line(tmp_path, npy_capture, content, words):
    # a zero-byte sample.npy used to end in a traceback (EOFError); an (H, W, 4) array was accepted
    cap = _copy_capture(npy_capture, tmp_path / "c")
    target = tmp_path / "c" / "sample.npy"
    if content == "rgba":
        img = np.load(target)
        np.save(target, np.concatenate([img, np.ones_like(img[..., :1])], axis=-1))
    else:
        target.write_bytes(content)
    line = _error_line(run("acquire", str(cap), "--out", str(tmp_path / "p.json")))
    assert words in line and "sample.npy" in line


def test_a_huge_pixel_pitch_is_named(tmp_path, npy_capture):
    # a pitch of 1e300 mm used to end in "spot could not be centred"
    cap = _copy_capture(npy_capture, tmp_path / "c")
    doc = json.loads(cap.read_text())
    doc["pixel_pitch_mm"] = 1e300
    cap.write_text(json.dumps(doc))
    line = _error_line(run("acquire", str(cap), "--out", str(tmp_path / "p.json")))
    assert "capture.pixel_pitch_mm must be in [1e-05, 10] mm" in line


def test_synth_theta_max_must_divide_90(tmp_path):
    line = _error_line(run("synth", "--preset", "skin1", "--out-dir", str(tmp_path / "c"), "--theta-max", "7"))
    assert "--theta-max must divide 90" in line and not (tmp_path / "c").exists()


def test_fit_refuses_a_profile_in_reverse_order(tmp_path, npy_capture):
    # r_mm in reverse order used to be fitted ("converged", reduced chi^2 6.8e4)
    prof = tmp_path / "p.json"
    assert run("acquire", str(npy_capture / "capture.json"), "--out", str(prof)).returncode == 0
    doc = json.loads(prof.read_text())
    doc["r_mm"] = doc["r_mm"][::-1]
    prof.write_text(json.dumps(doc))
    line = _error_line(run("fit", str(prof), "--out", str(tmp_path / "m.json"), "--model", "diffusion"))
    assert "r_mm must lie in its bin" in line and not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("bad", ["mesh", "cache"])
def test_a_failed_demo_writes_nothing(tmp_path, bad):
    # a bad mesh or an unwritable cache used to end in exit 2 after seven files were written
    import shutil

    samples = tmp_path / "samples"
    shutil.copytree(REPO / "sample_data" / "coated", samples / "coated")
    shutil.copy(REPO / "sample_data" / "bunny.ply", samples / "bunny.ply")
    args = ["demo", "--quick", "--sample-dir", str(samples), "--out", str(tmp_path / "out")]
    if bad == "mesh":
        (samples / "bunny.ply").write_text("ply\nthis is not a mesh\n")
        args.append("--no-cache")
    else:
        (tmp_path / "afile").write_text("a file where the cache folder should be")
        args += ["--cache", str(tmp_path / "afile" / "cache")]
    line = _error_line(run(*args))
    assert ("bunny.ply" if bad == "mesh" else "--cache") in line, line
    assert not (tmp_path / "out").exists()


def test_a_demo_that_fails_midway_leaves_nothing(tmp_path):
    # the acquire stage's files are written (into the hidden staging folder) before the fit fails
    from layerlux.demo import run_demo

    def progress(stage, done, total):
        if stage == "fit":
            raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        run_demo(REPO / "sample_data", tmp_path / "out", quick=True, progress=progress)
    assert not (tmp_path / "out").exists()
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "mine.txt").write_text("a file of the user's")
    with pytest.raises(RuntimeError, match="stop here"):
        run_demo(REPO / "sample_data", tmp_path / "kept", quick=True, progress=progress)
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["mine.txt"]


def test_the_repository_cites_nothing_outside_itself():
    # a fresh clone has no parent folder of notes and references: no code, test or doc may read or
    # cite one (a test once read a CSV from there; sixteen docstrings cited files that were not here)
    import re

    pattern = re.compile(r"\.\./shared|physics_notes|exact_transport_notes|ARCHITECTURE\.md|\.\./\.library")
    listed = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True)
    files = listed.stdout.split() if listed.returncode == 0 else [str(p.relative_to(REPO)) for p in REPO.rglob("*")]
    hits = []
    for name in files:
        path = REPO / name
        if not path.is_file() or path.suffix not in {".py", ".md", ".toml", ".txt", ".json", ".sh", ".csv", ""}:
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        hits += [f"{name}: {m.group(0)}" for m in pattern.finditer(text)]
    hits = [h for h in hits if not h.startswith("tests/test_reliability.py")]  # this test's own pattern
    assert hits == [], hits


@pytest.mark.parametrize("content, words", [
    ("pickle", "it holds Python objects, which layerlux never writes"),
    ("truncated", "not a complete .npz archive"),
    ("text", "not an .npz archive"),
])  # fmt: skip
def test_a_damaged_transport_cache_says_why_in_its_own_words(tmp_path, content, words):
    # the reasons used to be numpy's ("Object arrays cannot be loaded when allow_pickle=False") or a
    # UnicodeDecodeError's
    from layerlux.render.transport import CorruptCacheError, load_transport

    path = tmp_path / "t.npz"
    if content == "pickle":
        np.savez(path, cells=np.array([object()], dtype=object), edges_mm=np.zeros(2), irradiance=np.zeros((1, 3)),
                 visibility=np.zeros((1, 1)), meta=np.array("{}"))  # fmt: skip
    elif content == "truncated":
        np.savez(path, cells=np.zeros((4, 2, 3)))
        path.write_bytes(path.read_bytes()[:40])
    else:
        path.write_bytes("é not an archive".encode("latin-1"))
    with pytest.raises(CorruptCacheError) as err:
        load_transport(path)
    assert words in str(err.value) and str(path) in str(err.value) and "delete it to recompute" in str(err.value)


def test_each_fit_note_is_printed_once(tmp_path, npy_capture):
    # the fit's notes (a parameter at a bound) used to be printed twice: as a note of the summary
    # and again as a warning
    prof = tmp_path / "p.json"
    assert run("acquire", str(npy_capture / "capture.json"), "--out", str(prof)).returncode == 0
    template = _material(tmp_path, sigma_a=[0.6] * 3)
    out = run("fit", str(prof), "--out", str(tmp_path / "fit.json"), "--model", "diffusion", "--eta", "1.4",
              "--template", str(template), "--free", "sigma_a", "sigma_s_prime", "--bounds", "sigma_a=0.5,1",
              "--global", "none")  # fmt: skip
    assert out.returncode in (1, 3), out.stderr  # the truth (skin1's sigma_a 0.032-0.17) lies below the bound
    text = out.stdout + out.stderr
    assert "is at its lower bound" in text
    for line in text.splitlines():
        if "is at its lower bound" in line:
            body = line.split("note: ")[-1].split("warning: ")[-1]
            assert text.count(body) == 1, (body, text)


@pytest.mark.parametrize("args, words", [
    (["--r-min", "3", "--r-max", "1"], "--r-min (3 mm) must be below --r-max (1 mm)"),
    (["--r-min", "-1"], "--r-min must be in [0, 100000] mm"),
    (["--r-max", "nan"], "--r-max must be in (0, 100000] mm"),
    (["--global-evaluations", "1000000000"], "--global-evaluations must be in [1, 100000]"),
    (["--seed", "-1"], "--seed must be in [0, 4.29497e+09]"),
    (["--free", "0.thickness"], "free parameter '0.thickness' names a layer, but no template"),
])  # fmt: skip
def test_fit_options_are_checked_by_name(tmp_path, npy_capture, args, words):
    # these used to be accepted (--r-min -1), fitted to "too few valid bins", run for ever
    # (1e9 evaluations) or end in nlopt's OverflowError
    prof = tmp_path / "p.json"
    assert run("acquire", str(npy_capture / "capture.json"), "--out", str(prof)).returncode == 0
    line = _error_line(run("fit", str(prof), "--out", str(tmp_path / "m.json"), "--model", "diffusion", *args))
    assert words in line, line
    assert not (tmp_path / "m.json").exists()


def test_synth_offset_outside_the_frame_is_named(tmp_path):
    # used to say only "n_r must be in [1, 100000], got 2828427239"
    line = _error_line(run("synth", "--preset", "skin1", "--out-dir", str(tmp_path / "c"), "--offset", "1e9,0"))
    assert "--offset must put the incidence point inside the 640x480 frame" in line


def test_single_scattering_at_the_beam_is_its_disc_average():
    # R_1(r) ~ C / r near a pencil beam: integrable, with no value at r = 0, where a clamp used to give
    # 1.8e17 mm^-2; within 1e-6 optical radii the value is the disc's average, 2 C / rho, which keeps
    # the integral over that disc
    from layerlux.profiles import exact

    st = 0.05 + 1.5
    r_core = 1e-6 / st
    r = np.array([0.0, 0.5 * r_core, 2 * r_core, 4 * r_core])
    R = exact.single_flux(0.05, 1.5, 1.3, 0.0, r)
    c = R[2] * 2 * r_core  # C from the 1/r law just outside the disc (R[2] * r = R[3] * r to 1e-3)
    np.testing.assert_allclose(R[2] * 2, R[3] * 4, rtol=1e-3)
    np.testing.assert_allclose(R[:2], 2 * c / r_core, rtol=1e-3)
