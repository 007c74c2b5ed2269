"""`layerlux fit`: one profile, a batch, and bad input (one-line errors, exit codes, no partial output)."""

import csv
import json

import pytest

from layerlux.cli import main
from layerlux.profiles import Layer, LayerStack

from test_fit import HALF, synthetic_profile


@pytest.fixture(scope="module")
def profile_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("profiles")
    p = d / "plastic" / "profile.json"
    p.parent.mkdir()
    synthetic_profile(HALF).to_json(p)
    return p


def test_fit_one_profile(profile_file, tmp_path, capsys):
    out, png = tmp_path / "material.json", tmp_path / "fit.png"
    assert main(["fit", str(profile_file), "--out", str(out), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "converged" in text and "wrote" in text
    d = json.loads(out.read_text())
    assert d["format"] == "layerlux.material/1"
    assert d["fit"]["success"] and d["fit"]["provenance"]["input"] == str(profile_file)
    assert d["layers"][0]["eta"] == pytest.approx(1.4)  # the profile's sample_eta
    assert png.stat().st_size > 1000


def test_fit_with_a_template_and_its_free_section(profile_file, tmp_path):
    tmpl = tmp_path / "stack.json"
    LayerStack((Layer(0.01, 1.0, 1.4, float("inf"), name="s"),)).to_json(tmpl, extra={"fit": {"free": ["sigma_a", "sigma_s_prime"]}})
    out = tmp_path / "m.json"
    assert main(["fit", str(profile_file), "--template", str(tmpl), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["layers"][0]["name"] == "s"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--template", "{missing}"], "does not exist"),
        (["--template", "{nofree}"], "no free parameter"),
        (["--bounds", "sigma_a=0.5,1"], "outside its bounds"),
        (["--free", "sigma_q"], "unknown name"),
        (["--mc-packets", "5000"], "--mc-packets must be in [10000, 1e+08]"),
    ],
)
def test_bad_input_gives_one_line_and_no_output(profile_file, tmp_path, capsys, extra, message):
    nofree = tmp_path / "nofree.json"
    LayerStack.preset("marble").to_json(nofree)
    extra = [e.format(missing=tmp_path / "nope.json", nofree=nofree) for e in extra]
    out = tmp_path / "m.json"
    assert main(["fit", str(profile_file), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("layerlux fit: error:") and message in err[0]
    assert not out.exists()


def test_unreadable_profile(tmp_path, capsys):
    bad = tmp_path / "profile.json"
    bad.write_text("{not json")
    out = tmp_path / "m.json"
    assert main(["fit", str(bad), "--out", str(out)]) == 2
    assert "is not valid JSON" in capsys.readouterr().err
    assert not out.exists()


def test_non_convergence_exits_non_zero_and_writes_nothing(profile_file, tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["fit", str(profile_file), "--out", str(out), "--global", "none", "--max-evaluations", "4"]) == 1
    assert "did not converge" in capsys.readouterr().err
    assert not out.exists()


def test_batch_keeps_going_past_a_failure(profile_file, tmp_path, capsys):
    bad = tmp_path / "broken" / "profile.json"
    bad.parent.mkdir()
    bad.write_text("[]")
    out_dir = tmp_path / "results"
    rc = main(["fit", str(profile_file), str(bad), "--out-dir", str(out_dir), "--jobs", "2", "--plots"])
    assert rc == 1
    with open(out_dir / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["name"] for r in rows] == ["plastic", "broken"]
    assert rows[0]["status"] == "ok" and float(rows[0]["reduced_chi2"]) > 0 and rows[0]["layers[0].sigma_a[R]"]
    assert rows[1]["status"] == "error" and "must be a JSON object" in rows[1]["message"]
    assert (out_dir / "plastic.json").exists() and (out_dir / "plastic.png").exists()
    assert not (out_dir / "broken.json").exists()
    assert "1 of 2 fits converged" in capsys.readouterr().out


def test_help():
    with pytest.raises(SystemExit) as exc:
        main(["fit", "--help"])
    assert exc.value.code == 0
