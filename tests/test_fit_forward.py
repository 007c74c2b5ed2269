"""The fit's forward model: fluence transforms, radiance weights, beam, bins, and the check against the Monte Carlo."""

import math

import numpy as np
import pytest

from layerlux.fit import forward
from layerlux.fit.forward import (
    ForwardModel,
    beam_hat,
    dipole_fluence_hat,
    extended_source_hat,
    fresnel_moments,
    multipole_fluence_hat,
    radiance_weights,
    surface_hat,
)
from layerlux.profiles import Layer, LayerStack, dipole, montecarlo, preset_layer, reflectance
from layerlux.profiles.fresnel import boundary_coefficient, diffuse_reflectance_exact, normal_transmittance
from layerlux.profiles.hankel import HankelPlan, log_grid


def _dipole_fluence(r, layer, eta):
    """phi(r, z=0) = alpha' / (4 pi D) [e^{-s d_r} / d_r - e^{-s d_v} / d_v] (Jensen et al. 2001, eq. 4 with z = 0)."""
    z_r, z_v = dipole.source_depths(layer, eta)
    s = layer.sigma_tr[:, None]
    dr = np.sqrt(r**2 + z_r[:, None] ** 2)
    dv = np.sqrt(r**2 + z_v[:, None] ** 2)
    pre = layer.albedo_prime[:, None] / (4 * np.pi * layer.diffusion_coefficient[:, None])
    return pre * (np.exp(-s * dr) / dr - np.exp(-s * dv) / dv)


def test_dipole_fluence_transform_inverts_to_the_spatial_fluence():
    # Analytic identity: e^{-s d}/d <-> 2 pi e^{-|z| q}/q (Jensen et al. 2001's dipole term; layerlux.profiles.dipole).
    layer = preset_layer("skin1")
    r = log_grid(1e-4, 2000.0, 4096)
    plan = HankelPlan(r)
    phi = plan.inverse(dipole_fluence_hat(plan.k, layer, eta=1.3))
    ref = _dipole_fluence(r, layer, 1.3)
    # QFHT at dln ~0.0045 is accurate to ~1e-5 relative down to ~1e-6 of the peak
    sel = (r > 0.01) & (ref > 1e-6 * ref.max(axis=1, keepdims=True))
    assert np.max(np.abs(phi[sel] / ref[sel] - 1)) < 1e-3


def test_multipole_fluence_of_a_thick_slab_is_the_dipoles():
    # A slab many diffusion lengths thick: its images beyond the first pair vanish,
    # so Phi_R -> the dipole's fluence and Phi_T -> 0 (to e^{-sigma_tr d}).
    layer = preset_layer("skin2", thickness=60.0)
    k = np.geomspace(1e-3, 1e3, 200)
    phi_R, phi_T = multipole_fluence_hat(k, layer, eta_top=1.3, eta_bottom=1.3)
    half = dipole_fluence_hat(k, layer.replace(thickness=math.inf), eta=1.3)
    np.testing.assert_allclose(phi_R, half, rtol=1e-9)
    assert np.max(phi_T) < 1e-5 * np.max(phi_R)


def test_far_field_fluence_is_2A_times_flux():
    # Far from the source the dipole obeys the extrapolated boundary condition phi = 2 A j
    # (Jensen et al. 2001, eq. 5-6): the ratio of the transforms at k -> 0 with sigma_tr -> 0.
    layer = Layer(1e-7, 1.0, 1.3, math.inf)
    k = np.array([1e-6])
    ratio = dipole_fluence_hat(k, layer, eta=1.3) / dipole.reflectance_hat(k, layer, eta=1.3)
    np.testing.assert_allclose(ratio, 2 * boundary_coefficient(1.3), rtol=1e-3)


def test_forward_model_flux_is_the_cores_reflectance():
    # The lambertian model is (1 - R_sp) R_d: check it against profiles.reflectance on
    # stacks of each code path (dipole, thin layer + multipole blend over a half-space).
    for stack in (LayerStack.preset("marble"), LayerStack((preset_layer("marble", 0.5), preset_layer("skin1")))):
        edges = np.linspace(0.0, 12.0, 61)
        fm = ForwardModel(edges[:-1], edges[1:], model="diffusion", radiance_model="lambertian", r_min_mm=1e-3 * 0.3)
        got = fm.predict(stack) / float(normal_transmittance(stack.layers[0].eta))
        # the annulus average of the core's profile, by the midpoint rule on a fine grid
        fine = np.linspace(0.0, 12.0, 12001)
        mid = 0.5 * (fine[1:] + fine[:-1])
        R = reflectance(stack, mid, model="diffusion")
        w = mid * np.diff(fine)
        ref = np.stack([np.add.reduceat(R[c] * w, np.arange(0, 12000, 200)) for c in range(3)])
        ref /= 0.5 * (edges[1:] ** 2 - edges[:-1] ** 2)
        # both at ~1e-4 where the profile is above 1e-5 of its peak (below, the transforms' floors);
        # the midpoint rule on the steep first bin dominates
        keep = ref > 1e-5 * ref.max(axis=1, keepdims=True)
        np.testing.assert_allclose(got[keep], ref[keep], rtol=2e-3)


def test_radiance_weights():
    # Index matched, normal view: L = (phi + 3 j) / (4 pi) (Kienle & Patterson 1997), so w = (1/4, 3/4).
    np.testing.assert_allclose(radiance_weights(1.0, 0.0, "kp"), (0.25, 0.75))
    # Exitance weights are normalised so that phi = 2 A j gives exactly the entering flux j.
    for eta in (1.0, 1.3, 1.5):
        w_phi, w_j = radiance_weights(eta, 0.0, "exitance")
        np.testing.assert_allclose(2 * boundary_coefficient(eta) * w_phi + w_j, normal_transmittance(eta), rtol=1e-12)
    assert radiance_weights(1.5, 0.0, "lambertian") == (0.0, pytest.approx(float(normal_transmittance(1.5))))
    # A grazing camera sees less: T_F falls and cos(theta_i) with it.
    assert radiance_weights(1.4, 60.0, "kp")[1] < radiance_weights(1.4, 0.0, "kp")[1]
    with pytest.raises(ValueError, match="view_angle_deg"):
        radiance_weights(1.4, 95.0)
    with pytest.raises(ValueError, match="radiance model"):
        radiance_weights(1.4, 0.0, "nope")


def test_fresnel_moments_match_the_exact_diffuse_reflectance():
    # 2 C1 = F_dr by definition (F_dr = 2 int F mu dmu); index matched: no reflection at all.
    assert fresnel_moments(1.0) == pytest.approx((0.0, 0.0), abs=1e-12)
    for eta in (1.3, 1.5):
        c1, c2 = fresnel_moments(eta)
        assert 2 * c1 == pytest.approx(float(diffuse_reflectance_exact(eta)), rel=1e-6)
        assert 0 < 3 * c2 < 2 * c1  # Fresnel reflection is strongest at grazing angles


def test_extended_source_totals():
    # k = 0: (alpha'/2)(1 + exp(-(4/3) A x)) / (1 + x), x = sqrt(3 (1 - alpha')): the closed form in the docstring.
    layer = preset_layer("potato")
    _, j = extended_source_hat(np.array([0.0]), layer, eta=1.3)
    a = layer.albedo_prime
    x = np.sqrt(3 * (1 - a))
    A = boundary_coefficient(1.3)
    np.testing.assert_allclose(j[:, 0], 0.5 * a * (1 + np.exp(-4.0 / 3.0 * A * x)) / (1 + x), rtol=1e-12)
    # and, where x is small (albedo' 0.997 and 0.987 in R and G), within 2% of Jensen's
    # point-source total (e^-x against 1/(1+x))
    np.testing.assert_allclose(j[:2, 0], dipole.total_reflectance(layer, eta=1.3)[:2], rtol=0.02)


def test_beam_transform_of_a_gaussian():
    # b(r) = 2/(pi w^2) exp(-2 r^2/w^2) has B(k) = exp(-k^2 w^2 / 8) (a standard pair).
    w = 0.15
    r = np.linspace(0.0025, 0.6, 240)
    b = np.tile(2 / (np.pi * w**2) * np.exp(-2 * r**2 / w**2), (3, 1))
    k = np.geomspace(0.1, 40.0, 50)
    np.testing.assert_allclose(beam_hat(r, b, k), np.tile(np.exp(-(k**2) * w**2 / 8), (3, 1)), atol=2e-4)
    with pytest.raises(ValueError, match="positive power"):
        beam_hat(r, np.zeros((3, r.size)), k)


def test_bin_average_of_a_constant_and_of_a_line():
    fm = ForwardModel(np.array([0.0, 0.5, 2.0]), np.array([0.5, 2.0, 3.0]), r_min_mm=1e-3)
    Q = np.ones((3, fm.r_mm.size))
    np.testing.assert_allclose(fm.bin_average(Q), 1.0, rtol=1e-4)
    # <r> over an annulus with weight r dr: (2/3)(b^3 - a^3)/(b^2 - a^2)
    got = fm.bin_average(np.tile(fm.r_mm, (3, 1)))[0]
    a, b = fm.r_lo_mm, fm.r_hi_mm
    np.testing.assert_allclose(got, (2 / 3) * (b**3 - a**3) / (b**2 - a**2), rtol=1e-4)


def test_surface_fluence_of_a_stack_is_positive_and_bounded():
    stack = LayerStack((preset_layer("marble", 0.3), preset_layer("skin1")))
    k = np.geomspace(1e-3, 1e3, 300)
    phi, j = surface_hat(stack, k)
    assert np.all(phi >= 0) and np.all(j >= 0)
    assert np.all(phi[:, k < 10] > 0) and np.all(j[:, k < 10] > 0)  # beyond, e^{-z q} underflows
    # far field: phi / j near 2 A of the top face (diffusion's boundary condition), within the
    # blend of two-flux (exactly 2 A) and multipole (2 A far from the source)
    np.testing.assert_allclose(phi[:, 0] / j[:, 0], 2 * boundary_coefficient(1.5), rtol=0.35)
    with pytest.raises(ValueError, match="source"):
        surface_hat(stack, k, source="beam")


@pytest.fixture(scope="module")
def mc_skin2():
    # Monte Carlo reference: skin2 (albedo' 0.99 / 0.96 / 0.93), seeded; ~3 s on the 2-core dev machine.
    stack = LayerStack.preset("skin2")
    return stack, montecarlo.simulate(stack, 80_000, seed=7, r_max_mm=8.0, n_r=16, n_theta=6)


def test_radiance_model_against_monte_carlo_angular_radiance(mc_skin2):
    # The check: the MC's exit radiance in [0, 15] deg against the forward model (point beam)
    # over 1-6 transport mean free paths.  Measured (benchmarks/reports/fit_accuracy.md, section 1, at
    # 1M photons): the exitance model is within ~10-20% of the MC level there, the P1 "kp" radiance
    # 25-45% high, and the extended source closer than the point source.
    stack, res = mc_skin2
    L, Le = res.radiance("R")
    Qmc = np.pi * L[:, :, 0]
    e = res.r_edges_mm
    mid = 0.5 * (e[1:] + e[:-1])
    sel = (mid[None, :] >= stack.layers[0].mfp[:, None]) & (mid[None, :] <= 6 * stack.layers[0].mfp[:, None])

    def level(source, model):
        fm = ForwardModel(e[:-1], e[1:], model="diffusion", radiance_model=model, source=source, r_min_mm=1e-3)
        M = fm.predict(stack)
        return np.array([M[c, sel[c]].sum() / Qmc[c, sel[c]].sum() for c in range(3)])

    ex = level("point", "exitance")
    kp = level("point", "kp")
    ext = level("extended", "exitance")
    # MC noise at 80k photons: ~2% per band (tolerances from the measured levels plus 3 sigma of that)
    assert np.all(np.abs(ex - 1) < 0.3), ex
    assert np.all(kp > ex), (kp, ex)  # the P1 radiance is more forward-peaked than the MC's
    assert np.all(np.abs(ext - 1) <= np.abs(ex - 1) + 0.03), (ext, ex)


def test_forward_model_rejects_bad_bins():
    with pytest.raises(ValueError, match="bins"):
        ForwardModel(np.array([1.0]), np.array([0.5]))
    with pytest.raises(ValueError, match="radiance model"):
        ForwardModel(np.array([0.0]), np.array([1.0]), radiance_model="x")
    assert forward.RADIANCE_MODELS == ("kp", "exitance", "lambertian")


@pytest.mark.parametrize("with_beam", [False, True])
def test_one_channel_prediction_is_that_row_of_the_full_one(with_beam):
    # a separable fit's part asks for its own channel only: a half-space from the tables then computes that
    # channel alone, and its row must be the full prediction's (the same functions, row by row: to rounding)
    e = np.geomspace(0.02, 20.0, 40)
    kw = {}
    if with_beam:
        br = np.linspace(0.0, 0.1, 11)
        kw = dict(beam_r_mm=br, beam=np.tile(np.exp(-((br / 0.04) ** 2)), (3, 1)))
    fm = ForwardModel(np.concatenate([[0.0], e[:-1]]), e, model="exact", aperture_deg=15.0, r_min_mm=1e-4, **kw)
    stack = LayerStack((Layer([0.02, 0.1, 0.4], [1.0, 1.5, 2.0], 1.4, math.inf),))
    full = fm.predict(stack)
    for c in range(3):
        one = fm.predict(stack, channels=(c,))
        np.testing.assert_allclose(one[c], full[c], rtol=1e-12, atol=0.0)


def test_a_beam_measured_as_ring_means_is_rebuilt_continuous():
    """Ring means of a Gaussian (closed form) -> ring_means_to_profile: its ring means are the measured ones, its
    values follow the Gaussian, and its second moment is the Gaussian's w^2 / 2 (ring-constant: too wide)."""
    from layerlux.fit.forward import ring_means_to_profile

    w = 0.15
    edges = np.concatenate([[0.0], 0.075 + 0.05 * np.arange(12)])

    def prim(r):  # int_0^r exp(-2 r'^2 / w^2) r' dr'
        return 0.25 * w * w * (1.0 - np.exp(-2.0 * r * r / (w * w)))

    means = np.diff(prim(edges)) / (0.5 * np.diff(edges**2))
    r, b, e = ring_means_to_profile(edges, np.vstack([means] * 3))
    area = np.pi * np.diff(e**2)
    ring = np.repeat(np.arange(edges.size - 1), r.size // (edges.size - 1))
    got = np.bincount(ring, area * b[0]) / np.bincount(ring, area)
    assert np.allclose(got, means, rtol=2e-3, atol=1e-6 * means[0])
    g = np.exp(-2.0 * r * r / (w * w))
    big = g > 0.05
    # ln of a Gaussian is linear in r^2, which is the rebuild's form: it returns the Gaussian itself (the
    # passes stop short of exactly so, measured 5e-4)
    assert np.max(np.abs(b[0][big] / g[big] - 1)) < 0.005
    m2 = np.sum(area * b[0] * r * r) / np.sum(area * b[0])
    assert m2 == pytest.approx(w * w / 2, rel=0.002)
    # a flat-topped beam (not of that form): its ring means still come back, nothing negative
    flat = np.where(0.5 * (edges[1:] + edges[:-1]) < 0.2, 1.0, 1e-3)
    r2, b2, e2 = ring_means_to_profile(edges, np.vstack([flat] * 3))
    back = np.bincount(ring, area * b2[0]) / np.bincount(ring, area)
    assert np.all(b2 >= 0) and np.allclose(back, flat, rtol=0.02)
    # the same rings taken as constant: the second moment 7.6% too large
    c = 0.5 * (edges[1:] + edges[:-1])
    m2_flat = np.sum(np.diff(edges**2) * means * 0.5 * (edges[1:] ** 2 + edges[:-1] ** 2)) / np.sum(np.diff(edges**2) * means)
    assert m2_flat > 1.05 * w * w / 2 and c.size == 12
