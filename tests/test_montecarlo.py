"""Tests of the Monte Carlo reference, layerlux.profiles.montecarlo, and `layerlux mc`.

Where the numbers come from:
- van de Hulst slab and Giovanelli half-space: van de Hulst 1980 and
  Giovanelli 1955, as tabulated in the MCML manual (Wang & Jacques 1992,
  Tables 6.1 and 6.2).
- ballistic light through a mismatched slab: the geometric series of Fresnel
  echoes (derived in the test).
- everything else: identities the estimator satisfies by construction.

Tolerances are three combined standard errors, the errors being those the
simulation reports (sums of weights and of squared weights per photon), so a
run with fewer photons gets a wider tolerance automatically.  All runs are
seeded, so each test is deterministic.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from layerlux.cli import main
from layerlux.profiles import Layer, LayerStack
from layerlux.profiles import fresnel
from layerlux.profiles import montecarlo as mc

# mu_a = 10 cm^-1 = 1.0 mm^-1, mu_s = 90 cm^-1 = 9.0 mm^-1, g = 0.75, d = 0.02 cm,
# index-matched: sigma_s' = mu_s (1 - g) = 2.25 mm^-1.
VDH = LayerStack((Layer(sigma_a=1.0, sigma_s_prime=2.25, eta=1.0, thickness=0.2, g=0.75),), name="van de Hulst")
VDH_RD, VDH_TT = 0.09739, 0.66096
VDH_TU = math.exp(-2.0)  # mu_t d = 10 * 0.2 = 2: the unscattered beam, analytic
# van de Hulst's values are an exact (adding-doubling) solution quoted to five
# decimals: their only uncertainty is the rounding, half a unit of the last digit.
VDH_REF_ERR = 0.5e-5

# mu_a = 10, mu_s = 90 cm^-1, g = 0, n = 1.5 in air, semi-infinite.
GIOVANELLI = LayerStack((Layer(sigma_a=1.0, sigma_s_prime=9.0, eta=1.5, thickness=math.inf, g=0.0),), name="Giovanelli")
GIO_R_TOTAL = 0.2600  # incl. the specular 0.04
# Giovanelli's value comes from an approximate treatment of the mismatched
# boundary and is quoted to four digits; the MCML manual (Table 6.2) judges
# agreement with it at MCML's own 0.00170 (0.25907 +- 0.00170), so that is the
# reference uncertainty combined with ours: a pure 3-sigma test on our error
# alone would test Giovanelli's approximation, not the simulator.
GIO_REF_ERR = 0.0017

FAST_PHOTONS = 300_000  # per channel; a grey material traces one channel, so this is the run's photon count
SLOW_PHOTONS = 3_000_000


def _pooled(value, stderr):
    """The value of a grey material's channels and its standard error.

    A grey material traces one channel and copies it to the other two
    (simulate's docstring), so the three are one run, not three to pool.
    """
    value, stderr = np.asarray(value), np.asarray(stderr)
    assert np.all(value == value[0]), "a grey material's channels are one traced channel"
    return float(value[0]), float(stderr[0])


def _check_within(name, got, err, ref, ref_err):
    tol = 3.0 * math.hypot(err, ref_err)
    assert abs(got - ref) <= tol, f"{name}: {got:.5f} +- {err:.5f} vs {ref:.5f} (3 sigma = {tol:.5f})"


def _van_de_hulst_checks(res):
    rd, rd_e = _pooled(res.diffuse_reflectance, res.diffuse_reflectance_stderr)
    tt, tt_e = _pooled(res.total_transmittance, res.total_transmittance_stderr)
    tu, tu_e = _pooled(res.unscattered_transmittance, res.unscattered_transmittance_stderr)
    td, td_e = _pooled(res.diffuse_transmittance, res.diffuse_transmittance_stderr)
    _check_within("Rd", rd, rd_e, VDH_RD, VDH_REF_ERR)
    _check_within("Tt", tt, tt_e, VDH_TT, VDH_REF_ERR)
    _check_within("Tu", tu, tu_e, VDH_TU, 0.0)
    _check_within("Td", td, td_e, VDH_TT - VDH_TU, VDH_REF_ERR)
    np.testing.assert_array_equal(res.specular_reflectance, 0.0)  # n = 1: no specular


def _giovanelli_checks(res):
    np.testing.assert_allclose(res.specular_reflectance, 0.04, rtol=1e-12)  # ((1.5-1)/(1.5+1))^2
    r, r_e = _pooled(res.total_reflectance, res.total_reflectance_stderr)
    _check_within("R_total", r, r_e, GIO_R_TOTAL, GIO_REF_ERR)
    np.testing.assert_array_equal(res.diffuse_transmittance, 0.0)  # a half-space transmits nothing


def test_van_de_hulst_slab_fast():
    _van_de_hulst_checks(mc.simulate(VDH, FAST_PHOTONS, seed=11))


def test_giovanelli_half_space_fast():
    _giovanelli_checks(mc.simulate(GIOVANELLI, FAST_PHOTONS, seed=12))


@pytest.mark.slow
def test_van_de_hulst_slab_slow():
    _van_de_hulst_checks(mc.simulate(VDH, SLOW_PHOTONS, seed=21))


@pytest.mark.slow
def test_giovanelli_half_space_slow():
    _giovanelli_checks(mc.simulate(GIOVANELLI, SLOW_PHOTONS, seed=22))


def test_ballistic_light_through_mismatched_slab():
    # n = 1.5 slab in air, mu_t d = tau.  The unscattered packet bounces between
    # the faces with R0 = ((n-1)/(n+1))^2 at each, surviving e^-tau per pass:
    #   T_u = (1 - R0) e^-tau (1 - R0) / (1 - R0^2 e^-2tau)
    #   R_u = (1 - R0) e^-tau R0 e^-tau (1 - R0) / (1 - R0^2 e^-2tau)
    n, d, sa, ssp = 1.5, 0.1, 2.0, 8.0  # mu_t = 2 + 8 = 10 mm^-1 with g = 0: tau = 1
    stack = LayerStack((Layer(sa, ssp, n, d, g=0.0),))
    res = mc.simulate(stack, 200_000, seed=3)
    r0 = ((n - 1.0) / (n + 1.0)) ** 2
    a = math.exp(-(sa + ssp) * d)
    series = 1.0 / (1.0 - r0**2 * a**2)
    tu, tu_e = _pooled(res.unscattered_transmittance, res.unscattered_transmittance_stderr)
    ru, ru_e = _pooled(res.unscattered_reflectance, res.unscattered_reflectance_stderr)
    _check_within("T_u", tu, tu_e, (1 - r0) ** 2 * a * series, 0.0)
    _check_within("R_u", ru, ru_e, (1 - r0) ** 2 * r0 * a**2 * series, 0.0)
    np.testing.assert_allclose(res.specular_reflectance, r0, rtol=1e-12)


def test_split_slab_is_identical():
    # transport_benchmarks.md: a slab split into two identical, index-matched
    # halves has the same R(r), T(r) under exact transport.  With the same seed
    # the packets even draw the same random numbers (no draw at a matched
    # interface; the optical depth left over carries across), so the runs agree
    # to rounding: a path that diverges through rounding moves one packet's
    # weight, ~1e-5 here, i.e. ~0.01 standard error; 0.05 standard error allows
    # a few such packets and still fails on any real error in the carry-over.
    halves = LayerStack(tuple(Layer(1.0, 2.25, 1.0, 0.1, g=0.75) for _ in range(2)))
    a = mc.simulate(VDH, 50_000, seed=5)
    b = mc.simulate(halves, 50_000, seed=5)
    for name in ("diffuse_reflectance", "diffuse_transmittance", "unscattered_transmittance", "absorbed_total"):
        diff = np.abs(getattr(a, name) - getattr(b, name))
        assert np.all(diff <= 0.05 * getattr(a, name + "_stderr")), name
    np.testing.assert_allclose(b.absorbed.sum(axis=1), a.absorbed_total, rtol=1e-9)


def test_fresnel_kernel_matches_fresnel_module():
    cos_i = np.linspace(0.0, 1.0, 201)
    for n_i, n_t in ((1.4, 1.0), (1.0, 1.4), (1.3, 1.5), (1.5, 1.3), (1.33, 1.33)):
        got = np.array([mc._fresnel(n_i, n_t, c) for c in cos_i])
        want = fresnel.fresnel_reflectance(cos_i, n_i / n_t)
        # rounding only: the same formula in another arrangement
        np.testing.assert_allclose(got[:, 0], want, rtol=1e-12, atol=1e-12, err_msg=f"{n_i}->{n_t}")
        ok = got[:, 0] < 1.0  # Snell where there is a transmitted ray
        sin_t = np.sqrt(1.0 - got[ok, 1] ** 2)
        np.testing.assert_allclose(n_t * sin_t, n_i * np.sqrt(1.0 - cos_i[ok] ** 2), atol=1e-12)


# -- identities and bookkeeping ---------------------------------------------------------
TWO_LAYERS = LayerStack(
    (
        Layer([0.05, 0.1, 0.2], [1.0, 1.5, 2.0], 1.4, 0.3, g=0.8, name="coat"),
        Layer([0.3, 0.5, 0.8], [2.0, 2.5, 3.0], 1.33, 2.0, g=0.5, name="base"),
    )
)


def test_energy_conservation_with_roulette():
    # specular + diffuse R + unscattered T + diffuse T + absorbed = 1 holds per
    # packet except through roulette, which keeps it only in expectation.  The
    # simulator tallies that sum per packet, so its standard error is the
    # roulette noise: tolerance 4 of them (plus 1e-12 for rounding).
    res = mc.simulate(TWO_LAYERS, 30_000, seed=7)
    assert np.all(res.n_roulette_kills > 0)  # roulette was exercised
    parts = (
        res.specular_reflectance
        + res.diffuse_reflectance
        + res.unscattered_transmittance
        + res.diffuse_transmittance
        + res.absorbed.sum(axis=1)
    )
    np.testing.assert_allclose(parts, res.energy_balance, rtol=0, atol=1e-12)  # same tallies, other order
    assert np.all(np.abs(res.energy_balance - 1.0) <= 4.0 * res.energy_balance_stderr + 1e-12)
    assert np.all(res.energy_balance_stderr < 1e-3)  # roulette noise is small at threshold 1e-4


def test_energy_is_exact_without_absorption():
    # sigma_a = 0: weights never fall, so there is no roulette and every packet
    # leaves whole; the balance is exact to rounding (mismatched interfaces everywhere).
    stack = LayerStack((Layer(0.0, 1.0, 1.45, 0.2, g=0.9), Layer(0.0, 3.0, 1.3, 0.3, g=0.0)))
    res = mc.simulate(stack, 5_000, seed=8)
    assert np.all(res.n_roulette_kills == 0)
    np.testing.assert_array_equal(res.absorbed, 0.0)
    total = res.specular_reflectance + res.diffuse_reflectance + res.total_transmittance
    np.testing.assert_allclose(total, 1.0, rtol=0, atol=1e-12)


def test_radial_and_angular_integrals():
    # annulus-area normalisation: 2 pi sum r R dr is what landed inside r_max,
    # exactly (pi (r1^2 - r0^2) = 2 pi r_c dr); the rest is reported apart.
    res = mc.simulate(TWO_LAYERS, 20_000, seed=9, r_max_mm=1.5, n_r=60, n_theta=6)
    dr = np.diff(res.r_edges_mm)
    assert np.all(res.reflectance_beyond_r_max > 0)  # the small r_max cuts off some light
    for prof, beyond, total in (
        (res.R, res.reflectance_beyond_r_max, res.diffuse_reflectance),
        (res.T, res.transmittance_beyond_r_max, res.diffuse_transmittance),
    ):
        integral = 2.0 * math.pi * np.sum(res.r_mm * prof * dr, axis=1)
        np.testing.assert_allclose(integral + beyond, total, rtol=1e-12)
    # the angular split adds back up to R(r), T(r)
    np.testing.assert_allclose(np.sum(res.R_angular * res.solid_angle_sr, axis=2), res.R, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(np.sum(res.T_angular * res.solid_angle_sr, axis=2), res.T, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(res.solid_angle_sr.sum(), 2.0 * math.pi, rtol=1e-12)  # the hemisphere
    np.testing.assert_allclose(res.projected_solid_angle_sr.sum(), math.pi, rtol=1e-12)
    L, L_e = res.radiance("R")
    np.testing.assert_allclose(L * res.projected_solid_angle_sr, res.R_angular * res.solid_angle_sr, rtol=1e-12)
    assert L.shape == L_e.shape == (3, 60, 6)
    # every binned value has an error, zero only where nothing landed
    assert np.all((res.R_stderr > 0) == (res.R > 0))


def test_default_r_max_rule():
    # van de Hulst slab: sigma_t' = 3.25, sigma_tr = sqrt(3 * 1 * 3.25) = 3.122:
    # max(6 / 3.122, 10 / 3.25) = 3.077 mm
    np.testing.assert_allclose(mc.default_r_max(VDH), 10.0 / 3.25, rtol=1e-12)
    no_absorption = LayerStack((Layer(0.0, 1.0, 1.3, math.inf),))
    assert mc.default_r_max(no_absorption) == 100.0  # sigma_tr = 0: the cap
    res = mc.simulate(VDH, 100, seed=0, n_r=10)
    np.testing.assert_allclose(res.r_edges_mm[-1], 10.0 / 3.25, rtol=1e-12)


def test_reproducible():
    a = mc.simulate(TWO_LAYERS, 20_000, seed=42, n_r=30)
    b = mc.simulate(TWO_LAYERS, 20_000, seed=42, n_r=30)
    c = mc.simulate(TWO_LAYERS, 20_000, seed=43, n_r=30)
    for name in ("R", "T", "R_angular", "diffuse_reflectance", "absorbed", "R_stderr", "n_scattering_events"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert not np.array_equal(a.R, c.R)
    assert not np.array_equal(a.diffuse_reflectance, c.diffuse_reflectance)
    # a grey material is traced once and copied; channels that differ are separate random streams
    same = mc.simulate(VDH, 2_000, seed=1)
    assert len(set(same.diffuse_reflectance.tolist())) == 1
    assert same.n_scattering_events[0] > 0 and np.all(same.n_scattering_events[1:] == 0)
    layer = VDH.layers[0]
    two = mc.simulate(LayerStack((layer.replace(sigma_a=[1.0, 1.0, 1.1]),)), 2_000, seed=1)
    assert two.diffuse_reflectance[0] == two.diffuse_reflectance[1] != two.diffuse_reflectance[2]
    np.testing.assert_array_equal(two.R[0], same.R[0])  # channel 0 draws the same stream either way


def test_progress_is_reported():
    seen = []
    mc.simulate(VDH, 40_000, seed=0, progress=seen.append)  # 3 batches of the one channel a grey slab traces
    assert len(seen) == 3
    assert all(0 < a < b for a, b in zip(seen, seen[1:]))
    assert seen[-1] == 1.0


def test_result_is_frozen_and_serialises(tmp_path):
    res = mc.simulate(TWO_LAYERS, 2_000, seed=1, n_r=20, n_theta=3)
    with pytest.raises(ValueError):
        res.R[0, 0] = 1.0  # read-only arrays
    path = tmp_path / "sub" / "mc.json"
    res.to_json(path)
    assert sorted(os.listdir(path.parent)) == ["mc.json"]  # no temp file left behind
    d = json.loads(path.read_text())
    assert d["format"] == "layerlux.mc/1"
    assert LayerStack.from_dict(d["material"]) == TWO_LAYERS
    np.testing.assert_array_equal(np.array(d["R"]), res.R)
    np.testing.assert_array_equal(np.array(d["absorbed"]), res.absorbed_total)
    np.testing.assert_array_equal(np.array(d["absorbed_per_layer"]), res.absorbed)
    assert np.array(d["R_angular"]).shape == (3, 20, 3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_photons=0), "n_photons must be >= 1"),
        (dict(n_photons=-5), "n_photons"),
        (dict(n_photons=10.5), "n_photons must be an integer"),
        (dict(n_photons=True), "n_photons"),
        (dict(n_photons="100"), "n_photons"),
        (dict(seed=-1), "seed must be >= 0"),
        (dict(seed=1.5), "seed"),
        (dict(r_max_mm=0.0), r"r_max_mm must be a number in \(0, inf\)"),
        (dict(r_max_mm=float("nan")), "r_max_mm"),
        (dict(r_max_mm=float("inf")), "r_max_mm"),
        (dict(n_r=0), r"n_r must be in \[1, 100000\]"),
        (dict(n_theta=0), "n_theta"),
        (dict(n_theta=2.0), "n_theta"),
        (dict(progress=5), "progress must be a callable"),
        (dict(roulette_threshold=0.0), "roulette_threshold"),
        (dict(roulette_survival=1.5), "roulette_survival"),
        (dict(stack="skin1"), "stack must be a LayerStack"),
        (dict(stack=LayerStack((Layer([0.1, 0.0, 0.1], 1.0, 1.3, math.inf),))), r"layers\[0\].sigma_a must be > 0"),
    ],
)
def test_bad_input(kwargs, match):
    args = dict(stack=VDH, n_photons=10)
    args.update(kwargs)
    stack = args.pop("stack")
    n = args.pop("n_photons")
    with pytest.raises(ValueError, match=match):
        mc.simulate(stack, n, **args)


def test_accepts_a_layer_and_numpy_ints():
    res = mc.simulate(VDH.layers[0], np.int64(100), seed=np.int32(2), n_r=np.int64(5))
    assert res.n_photons == 100 and res.R.shape == (3, 5)


# -- the command line -------------------------------------------------------------------
REQUIRED_KEYS = (
    "specular_reflectance",
    "diffuse_reflectance",
    "unscattered_transmittance",
    "diffuse_transmittance",
    "absorbed",
)


@pytest.fixture
def material_file(tmp_path):
    path = tmp_path / "two.json"
    TWO_LAYERS.to_json(path)
    return path


def test_cli_writes_json_and_plot(tmp_path, material_file, capsys):
    out, png = tmp_path / "mc.json", tmp_path / "plots" / "mc.png"
    rc = main(["mc", str(material_file), "--photons", "3000", "--seed", "4", "--out", str(out), "--plot", str(png)])
    assert rc == 0
    captured = capsys.readouterr()
    assert "diffuse R" in captured.out and "+/-" in captured.out
    assert "%" in captured.err  # the progress bar
    d = json.loads(out.read_text())
    assert d["format"] == "layerlux.mc/1"
    assert LayerStack.from_dict(d["material"]) == TWO_LAYERS
    for key in REQUIRED_KEYS:
        for k in (key, key + "_stderr"):
            assert len(d[k]) == 3 and all(isinstance(x, float) for x in d[k]), k
    n_r = len(d["r_mm"])
    for key in ("R", "R_stderr", "T", "T_stderr"):
        assert np.array(d[key]).shape == (3, n_r), key
    # the CLI is a thin layer: the same numbers as the library call
    ref = mc.simulate(TWO_LAYERS, 3000, seed=4)
    np.testing.assert_array_equal(np.array(d["R"]), ref.R)
    np.testing.assert_array_equal(np.array(d["diffuse_transmittance_stderr"]), ref.diffuse_transmittance_stderr)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(tmp_path / "plots")) == ["mc.png"]


def test_cli_preset(tmp_path, capsys):
    out = tmp_path / "skin.json"
    assert main(["mc", "--preset", "skin1", "--photons", "300", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["material"]["layers"][0]["name"] == "skin1"
    assert d["diffuse_transmittance"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--photons", "0"], "--photons must be"),
        (["--seed", "-3"], "--seed must be"),
        (["--out", "mc.txt"], "--out must end in .json"),
        (["--plot", "mc.jpg"], "--plot must end in .png"),
        (["--r-max", "-1"], "--r-max must be"),
        (["--preset", "skin1"], "not both"),
    ],
)
def test_cli_bad_input(tmp_path, material_file, capsys, argv, message):
    argv = [a if not a.startswith("mc.") else str(tmp_path / a) for a in argv]
    rc = main(["mc", str(material_file), *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.json"]  # nothing half-written


def test_cli_missing_material(tmp_path, capsys):
    assert main(["mc", str(tmp_path / "nope.json"), "--photons", "10"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_python_dash_m(tmp_path, material_file):
    out = tmp_path / "m.json"
    proc = subprocess.run(
        [sys.executable, "-m", "layerlux", "mc", str(material_file), "--photons", "500", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["n_photons"] == 500
    help_proc = subprocess.run(
        [sys.executable, "-m", "layerlux", "mc", "--help"], capture_output=True, text=True, timeout=60
    )
    assert help_proc.returncode == 0 and "--photons" in help_proc.stdout
