"""`layerlux demo --quick`: the whole pipeline on the bundled sample data, end to end.

One quick run (a 20 mm bunny remeshed to ~1500 vertices, 96x72 pictures, a
short fit; about 45 s on the 2-core development machine, 34 s of it the fit with
the exact layered model) is shared by the checks below; it runs in-process
through ``layerlux.cli.main`` so that pytest's ``filterwarnings = error``
sees any warning the pipeline lets escape.  The fit's numbers are not
compared with the truth here (the quick fit stops on its budget; the full
run's accuracy is reported in its summary.md): only that they are finite and
reported consistently.
"""

import contextlib
import io
import json
import math
import re

import numpy as np
import pytest

from conftest import REPO

SAMPLE_DIR = REPO / "sample_data"
#: the summary table's parameter names, in order
PARAMETERS = [
    "coat sigma_a (all channels)",
    "coat sigma_s' (all channels)",
    "coat thickness",
    "base sigma_a [R]",
    "base sigma_a [G]",
    "base sigma_a [B]",
    "base sigma_s' [R]",
    "base sigma_s' [G]",
    "base sigma_s' [B]",
]
PNGS = ["profile.png", "fit.png", "layered_profile.png", "renders.png", "render_fitted.png", "render_thick_coat.png",
        "render_blue_base.png", "render_truth.png"]  # fmt: skip
JSONS = ["profile.json", "material_fit.json", "material_thick_coat.json", "material_blue_base.json"]


def _main(args):
    from layerlux.cli import main

    return main(args)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    # capsys is function-scoped: capture this module-wide run by hand
    err, std = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        rc = _main(["demo", "--quick", "--no-cache", "--sample-dir", str(SAMPLE_DIR), "--out", str(out)])
    return rc, out, std.getvalue(), err.getvalue()


def test_runs_and_reports_each_stage(quick_run):
    rc, out, stdout, stderr = quick_run
    assert rc == 0, stderr
    for stage in ("acquire", "fit", "layered profile", "mesh", "precompute", "render"):
        # a start line and an end line, each with the elapsed time
        assert len(re.findall(rf"^\[\s*[\d.]+ s\] {stage}: ", stderr.replace("\r", "\n"), flags=re.M)) == 2, stage
    assert "done in" in stdout


def test_every_output_is_there_and_valid(quick_run):
    import matplotlib.image

    from layerlux.acquire import RadialProfile
    from layerlux.profiles import LayerStack

    rc, out, _, stderr = quick_run
    assert rc == 0, stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(PNGS + JSONS + ["summary.md"])  # and no temporary files left behind
    for name in PNGS:
        img = matplotlib.image.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 10 and img.shape[1] > 10, name
    for key in ("fitted", "thick_coat", "blue_base", "truth"):
        img = matplotlib.image.imread(out / f"render_{key}.png")
        assert img.shape[:2] == (72, 96), key
        assert img[..., :3].max() > 0.3, key  # the bunny is lit, not a black frame
    prof = RadialProfile.from_json(out / "profile.json")
    assert prof.absolute and prof.n_bins > 20
    fitted = LayerStack.from_json(out / "material_fit.json")
    thick = LayerStack.from_json(out / "material_thick_coat.json")
    blue = LayerStack.from_json(out / "material_blue_base.json")
    assert len(fitted.layers) == 2 and fitted.layers[1].semi_infinite
    # the edits are what the summary says they are: exact arithmetic on the fitted values
    assert thick.layers[0].thickness == pytest.approx(4.0 * fitted.layers[0].thickness, rel=1e-12)
    np.testing.assert_allclose(blue.layers[1].sigma_a, fitted.layers[1].sigma_a[::-1], rtol=1e-12)
    section = json.loads((out / "material_fit.json").read_text())["fit"]
    values = [p["value"] for p in section["parameters"]]
    assert len(values) == 9 and all(v is not None and math.isfinite(v) and v > 0 for v in values)


def test_summary_table(quick_run):
    rc, out, _, stderr = quick_run
    assert rc == 0, stderr
    text = (out / "summary.md").read_text()
    head = "| parameter | fitted | 1-sigma | truth | relative error | within 2 sigma? |"
    lines = text.splitlines()
    i = lines.index(head)
    rows = []
    for line in lines[i + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    assert [re.sub(r" \([^)]*\)$", "", r[0]) for r in rows] == PARAMETERS
    for r in rows:
        value, truth_v = float(r[1]), float(r[3])
        assert math.isfinite(value) and value > 0
        assert r[2] == "unconstrained" or float(r[2]) > 0
        # the relative error column follows from the (4-digit) value and truth columns
        rel = 100 * (value / truth_v - 1)
        assert r[4].endswith("%") and math.isclose(float(r[4][:-1]), rel, abs_tol=0.1 + 1e-3 * abs(rel))
        assert r[5] in ("yes", "no")
    assert [float(r[3]) for r in rows] == pytest.approx(_truth_column(), rel=1e-3)
    for name in ("fit.png", "layered_profile.png", "render_fitted.png", "render_thick_coat.png", "render_blue_base.png",
                 "profile.json", "material_fit.json"):  # fmt: skip
        assert f"({name})" in text, name
    assert "| precompute |" in text and "| total |" in text
    assert "Appearance, fitted against ground-truth render" in text and "relative RMSE" in text


def _truth_column():
    """The truth column, in the table's order, from the sample's material.json."""
    from layerlux.profiles import LayerStack

    coat, base = LayerStack.from_json(SAMPLE_DIR / "coated" / "material.json").layers
    return [coat.sigma_a[0], coat.sigma_s_prime[0], coat.thickness, *base.sigma_a, *base.sigma_s_prime]


@pytest.mark.parametrize(
    "make, word",
    [
        (lambda tmp: ["--sample-dir", str(tmp / "missing"), "--out", str(tmp / "o")], "does not exist"),
        (lambda tmp: ["--sample-dir", str(tmp), "--out", str(tmp / "o")], "lacks coated/capture.json"),
        (lambda tmp: ["--out", str(_file(tmp))], "not a folder"),
        (lambda tmp: ["--out", str(_file(tmp) / "sub")], "cannot write"),
        (lambda tmp: ["--out", str(tmp / "o"), "--size", "big"], "--size"),
        (lambda tmp: ["--out", str(tmp / "o"), "--vertices", "3"], "--vertices"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, make, word):
    args = make(tmp_path)
    if "--sample-dir" not in args:
        args += ["--sample-dir", str(SAMPLE_DIR)]
    rc = _main(["demo", "--quick", "--no-cache", *args])
    err = capsys.readouterr().err
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("layerlux demo: error: ") and word in lines[0], err
    assert not (tmp_path / "o").exists()  # nothing made on bad input


def _file(tmp):
    f = tmp / "a_file"
    f.write_text("x")
    return f


def test_image_difference_known_answers():
    from layerlux.demo import image_difference

    ref = np.zeros((4, 5, 4))
    ref[1:3, 1:4] = [0.2, 0.4, 0.6, 1.0]
    same = image_difference(ref, ref)
    assert same["rmse"] == 0 and same["p95"] == 0 and same["mean_ratio"] == [1.0, 1.0, 1.0] and same["pixels"] == 6
    brighter = ref.copy()
    brighter[..., :3] *= 1.1  # 10% brighter everywhere: every relative error is 0.1
    d = image_difference(brighter, ref)
    assert math.isclose(d["rmse"], 0.1) and math.isclose(d["median"], 0.1) and math.isclose(d["p95"], 0.1)
    assert d["mean_ratio"] == pytest.approx([1.1, 1.1, 1.1])
    with pytest.raises(ValueError, match="no common pixel"):
        image_difference(np.zeros((4, 5, 4)), ref)
