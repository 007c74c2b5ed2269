"""`layerlux profile` and the program's common behaviour, through a subprocess."""

import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

SAMPLE = REPO / "sample_data" / "two_layer.json"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "layerlux", *args], capture_output=True, text=True, cwd=cwd)


def test_version_and_help():
    out = run("--version")
    assert out.returncode == 0 and out.stdout.startswith("layerlux ")
    out = run("profile", "--help")
    assert out.returncode == 0 and "--plot" in out.stdout


def test_profile_of_the_sample_writes_csv_and_png(tmp_path):
    csv, png = tmp_path / "p.csv", tmp_path / "p.png"
    out = run("profile", str(SAMPLE), "--out", str(csv), "--plot", str(png), "--samples", "500")
    assert out.returncode == 0, out.stderr
    assert "total R" in out.stdout and "marble coat" in out.stdout
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (500, 4)
    assert np.all(np.diff(data[:, 0]) > 0) and np.all(data[:, 1:] >= 0)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv", "p.png"]  # no temp files


def test_printed_totals_match_the_library():
    from layerlux.profiles import LayerStack, total_reflectance

    out = run("profile", "--preset", "marble")
    assert out.returncode == 0
    line = [x for x in out.stdout.splitlines() if x.strip().startswith("G ")][0]
    assert float(line.split()[1]) == pytest.approx(total_reflectance(LayerStack.preset("marble"))[1], abs=1e-6)


@pytest.mark.parametrize(
    "args, word",
    [
        (["profile", "missing.json"], "does not exist"),
        (["profile"], "required"),
        (["profile", str(SAMPLE), "--out", "x.txt"], "--out"),
        (["profile", str(SAMPLE), "--samples", "1"], "--samples"),
        (["profile", str(SAMPLE), "--r-max", "-3"], "--r-max"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(tmp_path, args, word):
    out = run(*args, cwd=tmp_path)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in out.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_malformed_material_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "layerlux.material/1", "layers": [{"sigma_a": [0, 0, -1], "sigma_s_prime": 1, "eta": 1.3, "thickness_mm": null}]}')
    out = run("profile", str(bad), "--out", str(tmp_path / "o.csv"))
    assert out.returncode == 2 and "sigma_a" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()


def test_basis_overlay(tmp_path):
    csv = tmp_path / "p.csv"
    out = run("profile", str(SAMPLE), "--basis", "64", "--out", str(csv))
    assert out.returncode == 0, out.stderr
    assert "edge-response error" in out.stdout
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape == (4096, 7)
    # the box basis keeps each cell's energy: the reconstruction's integral
    # matches the profile's to the trapezoid's accuracy on 4096 samples
    r = data[:, 0]
    e_exact = np.trapezoid(r * data[:, 1], r)
    e_basis = np.trapezoid(r * data[:, 4], r)
    assert e_basis == pytest.approx(e_exact, rel=3e-3)
    bad = run("profile", str(SAMPLE), "--basis", "0")
    assert bad.returncode == 2 and "--basis" in bad.stderr


def test_tolerance_picks_diffusion_where_its_measured_error_allows(tmp_path):
    # skim milk is a high-albedo half-space: diffusion's measured error (the shipped map) is ~60% near the beam
    exact_run = run("profile", "--preset", "skimmilk")
    loose = run("profile", "--preset", "skimmilk", "--tolerance", "0.95")
    assert exact_run.returncode == 0 and loose.returncode == 0, loose.stderr
    assert "model: layer 1: exact (tables)" in exact_run.stdout
    assert "model: layer 1: diffusion (measured error" in loose.stdout
