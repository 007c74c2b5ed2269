"""The exact model of layered and finite stacks: reweighted Monte Carlo histories (profiles/layered_mc.py).

Independent checks: the MCML-style reference of profiles/montecarlo.py (a
separate kernel that tallies on the fly, other seeds), the tabulated
half-space of profiles/exact.py (a different simulation and estimator), and
analytic identities of the closed-form single scattering.  Tolerances are
4 combined standard errors (a false alarm about once in 16000 per
comparison) unless stated.
"""

import math

import numpy as np
import pytest

from layerlux.fit.forward import ForwardModel
from layerlux.profiles import Layer, LayerStack, exact, layered_mc, montecarlo
from layerlux.profiles.model import models_used, radiance, radiance_peak, reflectance, total_reflectance, transmittance


def _coat_over_base(coat_sa=0.1, coat_ssp=1.0, base_sa=0.3, d=0.4, eta_coat=1.4, eta_base=1.3):
    coat = Layer(sigma_a=coat_sa, sigma_s_prime=coat_ssp, eta=eta_coat, thickness=d, g=0.5)
    base = Layer(sigma_a=base_sa, sigma_s_prime=1.5, eta=eta_base, thickness=math.inf, g=0.0)
    return LayerStack((coat, base))


def _tally_total(h, w):
    """Tallied diffuse reflectance per entering photon and its standard error (each packet exits at most once)."""
    x = np.where((h.side == 0) & ~h.simple, w, 0.0) / h.w_launch
    n = h.n_photons
    mean = x.sum() / n
    return mean, math.sqrt(max((x @ x) / n - mean * mean, 0.0) / (n - 1))


def _mc_total(res, c=0):
    """The reference's scattered diffuse reflectance per entering photon, and its standard error."""
    wl = 1.0 - res.specular_reflectance[c]
    return (res.diffuse_reflectance[c] - res.unscattered_reflectance[c]) / wl, res.diffuse_reflectance_stderr[c] / wl


def test_reweighted_histories_match_an_independent_simulation_at_the_new_coefficients():
    a = _coat_over_base()
    b = _coat_over_base(coat_sa=0.15, coat_ssp=0.85, base_sa=0.4)
    h = layered_mc.simulate_histories(a, 0, 100_000, seed=3)
    ss, st = layered_mc._coefficients(b, 0)
    w = h.w0 * h.ratio(ss, st)
    assert 0.5 < h.relative_ess(w) < 1.0
    got, got_e = _tally_total(h, w)
    top = b.layers[0]
    got += exact.single_total(0.15, 0.85, top.eta, top.g, top.thickness)
    ref, ref_e = _mc_total(montecarlo.simulate(b, 200_000, seed=11))
    assert abs(got - ref) <= 4.0 * math.hypot(got_e, ref_e)
    # at the simulated coefficients the ratio is exactly one
    ss0, st0 = layered_mc._coefficients(a, 0)
    assert np.allclose(h.ratio(ss0, st0), 1.0)


def test_the_closed_form_top_layer_singles_are_the_simulated_ones():
    stack = _coat_over_base(d=0.3)
    top = stack.layers[0]
    h = layered_mc.simulate_histories(stack, 0, 200_000, seed=5)
    x = np.where(h.simple, h.w0, 0.0) / h.w_launch
    n = h.n_photons
    mean = x.sum() / n
    err = math.sqrt((x @ x / n - mean * mean) / (n - 1))
    s1 = exact.single_total(0.1, 1.0, top.eta, top.g, top.thickness)
    assert abs(mean - s1) <= 4.0 * err
    # identities of the depth-limited forms: the flux integrates to the total, and deeper layers give more
    r = np.geomspace(1e-5, 40.0, 4000)
    f = exact.single_flux(0.1, 1.0, top.eta, top.g, r, top.thickness)
    integral = np.trapezoid(2 * np.pi * r * r * f, np.log(r))
    assert integral == pytest.approx(s1, rel=2e-3)  # the trapezoid in ln r on 4000 points
    assert exact.single_total(0.1, 1.0, 1.4, 0.5, 0.3) < exact.single_total(0.1, 1.0, 1.4, 0.5, 3.0) < exact.single_total(0.1, 1.0, 1.4, 0.5)
    assert exact.peak(0.1, 1.0, 1.4, 0.5, 0.0, 0.3) == pytest.approx(
        -math.expm1(-2 * (0.1 + 2.0) * 0.3) * exact.peak(0.1, 1.0, 1.4, 0.5, 0.0))


def test_two_identical_layers_are_the_tabulated_half_space():
    layer = Layer(sigma_a=0.05, sigma_s_prime=1.0, eta=1.4, thickness=math.inf, g=0.5)
    split = LayerStack((layer.replace(thickness=0.7), layer))
    whole = LayerStack((layer,))
    assert models_used(split) == [["exact (Monte Carlo)"] * 3] * 2
    # 0.2 to 8 transport mean free paths, where the tables' own angular rebuild (four moments) is unbiased
    r = np.geomspace(0.2, 8.0, 14)
    for kw in (dict(cone_deg=25.0), dict(view_deg=40.0)):
        q_mc = radiance(split, r, **kw)[0]
        q_tab = radiance(whole, r, **kw)[0]
        # 3e5 packets: the histories' radiance counts the exits inside the camera's window (18% of them in a
        # 25-degree cone, 34% at 40 +- 12 degrees); a point's noise is then 2-4% (seeds 0-2 differ by that
        # much; in a 15-degree cone, 7% of the exits, 3-7%), the tables' 1-2%; the worst of 14 such points is up
        # to ~3 combined standard errors
        assert np.median(np.abs(q_mc / q_tab - 1)) < 0.03
        assert np.max(np.abs(q_mc / q_tab - 1)) < 0.12
    assert total_reflectance(split)[0] == pytest.approx(total_reflectance(whole)[0], rel=0.01)
    # the peak at r = 0: the top layer's share, 1 - exp(-2 sigma_t d), and the base's (layered_single) in closed
    # form; they sum to the half-space's (the camera on the normal tallies multiple scattering only, so before
    # the base's share was missing)
    assert radiance_peak(split)[0] == pytest.approx(radiance_peak(whole)[0], rel=1e-12)


def test_profile_integrates_to_the_total_and_finite_slabs_transmit():
    slab = LayerStack((Layer(sigma_a=0.1, sigma_s_prime=0.9, eta=1.5, thickness=1.0, g=0.75),))
    r = np.geomspace(1e-4, 60.0, 6000)
    R = reflectance(slab, r, model="exact")[0]
    T = transmittance(slab, r, model="exact")[0]
    lr = np.log(r)
    R_int = np.trapezoid(2 * np.pi * r * r * R, lr)
    T_int = np.trapezoid(2 * np.pi * r * r * T, lr)
    tot_R = total_reflectance(slab, model="exact")[0]
    from layerlux.profiles.model import total_transmittance

    tot_T = total_transmittance(slab, model="exact")[0]
    assert R_int == pytest.approx(tot_R, rel=0.01)  # the bins' centre correction is second order
    assert T_int == pytest.approx(tot_T, rel=0.01)
    ref = montecarlo.simulate(slab, 200_000, seed=21)
    wl = 1.0 - ref.specular_reflectance[0]
    t_ref, t_err = ref.diffuse_transmittance[0] / wl, ref.diffuse_transmittance_stderr[0] / wl
    assert abs(tot_T - t_ref) <= 4.0 * math.hypot(t_err, 2 * t_err) + 1e-4  # ours: 3e5 packets, similar noise
    r_ref, r_err = _mc_total(ref)
    assert abs(tot_R - r_ref) <= 4.0 * math.hypot(r_err, 2 * r_err)



def test_a_thin_slabs_profiles_hold_the_histories_totals():
    # a 0.08 mm two-layer slab: few exits per radial bin everywhere (every bin smoothed) and 1-2% of the
    # reflected light inside the first radial edge. The Monte Carlo part's 2 pi int r R dr and int r T dr
    # against the tallies they were made from: the smoothing's fit of a log moved them by 0.6-4.6% and the
    # power law below the first bin put 2-3x the tallied mass there, before each was made to hold its tally;
    # what is left is the bins' centre correction (second order, ~1e-4)
    slab = LayerStack((Layer([1e-4, 1e-3, 1e-2], [0.8, 0.5, 0.2], 1.3, 0.02, g=0.5),
                       Layer([3e-3, 3e-3, 3e-3], [0.9, 0.4, 0.13], 1.8, 0.06, g=0.3)))  # fmt: skip
    r = np.geomspace(1e-6, 1e3, 6000)
    tot_R, tot_T, _ = layered_mc.totals(slab, seed=3)
    for what, tot in (("R", tot_R), ("T", tot_T)):
        prof = layered_mc.profiles(slab, r, what=what, seed=3)
        np.testing.assert_allclose(np.trapezoid(2 * np.pi * r * r * prof, np.log(r), axis=1), tot, rtol=1e-3)

def test_a_large_step_simulates_afresh_and_a_small_one_reweights():
    layered_mc.CACHE.clear()
    a = _coat_over_base(base_sa=0.35)
    total_reflectance(a, model="exact")
    n0 = layered_mc.CACHE.simulations
    total_reflectance(_coat_over_base(base_sa=0.37), model="exact")
    assert layered_mc.CACHE.simulations == n0  # reweighted
    total_reflectance(_coat_over_base(base_sa=3.5, coat_ssp=3.0), model="exact")
    assert layered_mc.CACHE.simulations == n0 + 1  # the effective sample size fell below MIN_ESS


def test_pinned_with_refuse_keeps_the_optimiser_where_the_histories_reach():
    # inside pinned(refuse=True) a point the histories held cannot reach with the pinned ESS raises instead of
    # simulating (the fit's trust region); a near point reweights as always, and outside the block a far point
    # simulates afresh again
    layered_mc.CACHE.clear()
    total_reflectance(_coat_over_base(base_sa=0.35), model="exact")
    n0 = layered_mc.CACHE.simulations
    far = _coat_over_base(base_sa=3.5, coat_ssp=3.0)
    with layered_mc.CACHE.pinned(0.3, refuse=True):
        total_reflectance(_coat_over_base(base_sa=0.37), model="exact")
        with pytest.raises(layered_mc.FewEffective, match="effective sample size of .* below the pinned 0.3"):
            total_reflectance(far, model="exact")
    assert layered_mc.CACHE.simulations == n0
    total_reflectance(far, model="exact")
    assert layered_mc.CACHE.simulations == n0 + 1


def test_reach_is_the_effective_sample_size_the_reweighting_reports():
    # CACHE.reach (what a fit's rounds narrow their trust region by) against the compiled reweighting's own ESS
    layered_mc.CACHE.clear()
    a = _coat_over_base(base_sa=0.35)
    total_reflectance(a, model="exact")
    assert layered_mc.CACHE.reach(a) == pytest.approx(1.0, abs=1e-12)
    n0 = layered_mc.CACHE.simulations
    for near in (_coat_over_base(base_sa=0.45), _coat_over_base(base_sa=0.3, coat_ssp=1.2, d=0.45)):
        with layered_mc.CACHE.pinned(0.0):
            ess = min(layered_mc.CACHE.tallies(near, c, layered_mc.DEFAULT_PACKETS, 0)[-1] for c in range(3))
        assert 0.05 < ess < 0.999 and layered_mc.CACHE.reach(near) == pytest.approx(ess, rel=1e-9)
    assert layered_mc.CACHE.simulations == n0
    assert layered_mc.CACHE.reach(LayerStack((Layer(0.1, 1.0, 1.4, math.inf),))) == 0.0  # nothing held for it


def test_what_serves_what():
    translucent = LayerStack((Layer(0.01, 1.0, 1.4, 0.5), Layer(0.0, 1.0, 1.3, math.inf)))
    assert models_used(translucent)[0][0].startswith("diffusion (a semi-infinite bottom layer without absorption")
    assert models_used(_coat_over_base(), "diffusion") == [["diffusion"] * 3] * 2
    # the fit's "auto" takes the layered Monte Carlo too (thicknesses and coefficients are reweightings)
    fm = ForwardModel(np.array([0.0, 0.5]), np.array([0.5, 1.0]))
    assert fm.served_by(_coat_over_base()) == "exact (Monte Carlo)"
    assert ForwardModel(np.array([0.0]), np.array([0.5]), model="diffusion").served_by(_coat_over_base()) == "diffusion"
    assert ForwardModel(np.array([0.0]), np.array([0.5]), model="exact").is_exact(_coat_over_base())
    with pytest.raises(ValueError, match="n_photons must be an integer >= 1000"):
        layered_mc.simulate_histories(_coat_over_base(), 0, 10)


@pytest.mark.parametrize("spans", [False, True])
def test_the_compiled_reweighting_is_the_reference_arithmetic(spans, monkeypatch):
    """Histories.reweighed (one compiled pass, or its spans on threads) against ratio / placement / tallies /
    relative_ess in numpy."""
    if spans:  # these 2e4-packet histories are below the size at which the exits are split into spans
        monkeypatch.setattr(layered_mc, "REWEIGH_MIN_EXITS", 1)
    stack = _coat_over_base(d=0.3)
    h = layered_mc.simulate_histories(stack, 0, 20_000, seed=2)
    mu_lo = math.cos(math.radians(15.0))
    for d, k in ((0.3, 1.0), (0.25, 1.2), (0.36, 0.8)):
        ss, st = layered_mc._coefficients(_coat_over_base(coat_ssp=k, d=d), 0)
        lam = h.scale_of(np.array([d, math.inf]))
        w = h.w0 * h.ratio(ss, st, lam)
        top, bot, n_top, n_bot = h.tallies(w, h.placement(lam))
        got = h.reweighed(ss, st, lam, [(mu_lo, 1.0)])
        # rounding: an exit on a bin edge can give 1e-16 of its weight to either neighbour
        assert np.allclose(got[0][:, :layered_mc.N_MOMENTS], top, rtol=1e-12, atol=1e-14 * float(top.max()))
        live = top[:, 0] > 1e-12 * float(top[:, 0].max())
        assert np.allclose(got[2][live], n_top[live], rtol=1e-12)
        assert got[4] == pytest.approx(h.relative_ess(w), rel=1e-12)
        # the window column counts the exits inside the 15-degree cone, as a direct sum would
        keep = (h.side == 0) & ~h.simple & (h.mu >= mu_lo)
        assert got[0][:, -1].sum() == pytest.approx(np.sum(w[keep]) / h.n_photons, rel=1e-12)
    assert np.array_equal(h.scale_of(np.array([0.6, math.inf])), [2.0, 1.0])


def test_a_thickness_reached_by_similarity_matches_a_fresh_simulation():
    """Histories of a 0.4 mm coat, mapped to 0.32 and 0.5 mm (lengths scaled in the coat, reweighted), against
    independent simulations at those thicknesses (other seeds)."""
    h = layered_mc.simulate_histories(_coat_over_base(d=0.4), 0, 200_000, seed=4)
    for d in (0.32, 0.5):
        target = _coat_over_base(d=d)
        ss, st = layered_mc._coefficients(target, 0)
        lam = h.scale_of(np.array([d, math.inf]))
        w = h.w0 * h.ratio(ss, st, lam)
        assert h.relative_ess(w) > 0.5
        got, got_e = _tally_total(h, w)
        fresh = layered_mc.simulate_histories(target, 0, 200_000, seed=40 + int(d * 100))
        ref, ref_e = _tally_total(fresh, fresh.w0)
        assert abs(got - ref) <= 4.0 * math.hypot(got_e, ref_e)
        # the radial shape: the moved exits' bins against the fresh run's, 0.1-5 mm, where each holds >= 2000 exits
        top = h.tallies(w, h.placement(lam))[0][:, 0]
        top_f = fresh.tallies(fresh.w0)[0][:, 0]
        c = 0.5 * (h.r_edges_mm[1:-2] + h.r_edges_mm[2:-1])
        sel = np.nonzero((c > 0.1) & (c < 5.0))[0] + 1
        assert np.allclose(h.r_edges_mm, fresh.r_edges_mm)
        ratio = top[sel] / top_f[sel]
        assert np.median(np.abs(ratio - 1)) < 0.03 and np.max(np.abs(ratio - 1)) < 0.12


def test_the_profile_is_continuous_in_the_thickness():
    """A fit's steps and derivatives need it: exits moved by a small scaling pass on a small share of their weight."""
    layered_mc.CACHE.clear()
    r = np.geomspace(0.1, 5.0, 9)
    q0 = radiance(_coat_over_base(d=0.4), r, model="exact", cone_deg=15.0)[0]
    n0 = layered_mc.CACHE.simulations
    dq = []
    for eps in (1e-6, 1e-4, 1e-2):
        q = radiance(_coat_over_base(d=0.4 * (1 + eps)), r, model="exact", cone_deg=15.0)[0]
        dq.append(np.max(np.abs(q / q0 - 1)))
    assert layered_mc.CACHE.simulations == n0  # mapped, not simulated afresh
    assert dq[0] < 1e-4 and dq[1] < 1e-2 and dq[0] < dq[1] < dq[2]


def test_a_fit_that_moves_the_index_under_the_layered_exact_model_is_warned():
    import warnings

    from layerlux.fit import FitWarning, fit_profile
    from test_fit import HALF, synthetic_profile

    prof = synthetic_profile(HALF)
    stack = LayerStack((Layer(0.5, 1.0, 1.4, 0.5, g=0.5), Layer(1.0, 1.5, 1.4, math.inf)))  # cheap: absorbing
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit_profile(prof, stack, free=["0.thickness"], model="exact", local_evaluations=2, global_algorithm="none")
    texts = [str(w.message) for w in caught if issubclass(w.category, FitWarning)]
    assert not any("fresh simulation" in t for t in texts), texts  # a thickness is reached by similarity
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit_profile(prof, stack, free=["0.eta"], model="exact", local_evaluations=2, global_algorithm="none")
    texts = [str(w.message) for w in caught if issubclass(w.category, FitWarning)]
    assert any("every trial of eta is a fresh simulation" in t for t in texts), texts


def test_normal_camera_sees_no_single_scattering_of_deeper_layers():
    # a camera on the normal sees single scattering off the beam's axis only at r = 0; the window of +-12 degrees
    # the histories are tallied in held that of the base 1 mm down (at 8-16 degrees from 0.1-0.2 mm), and a
    # half-space split into a 1 mm coat over itself read 1.2-1.4x the tables at 0.1-0.25 mfp.  The tables
    # (a separate simulation and estimator) are the reference; 10%: the band mean's noise at 3e5 packets
    # (about 3%, seeds 0-2 measured) three times over, and the tables' own 2%.
    base = Layer(0.02, 1.0, 1.4, math.inf)
    split = LayerStack((base.replace(thickness=1.0), base))
    r = np.geomspace(0.1, 0.3, 12) / 1.02  # 0.1-0.3 transport mean free paths
    layered_mc.CACHE.clear()
    ratio = radiance(split, r, model="exact", seed=3)[0] / radiance(LayerStack((base,)), r, model="exact")[0]
    assert abs(np.mean(ratio) - 1.0) < 0.10, ratio
    assert layered_mc.camera_window(0.0)[2] == layered_mc.NORMAL_RECORDS
    assert layered_mc.camera_window(30.0)[2] == layered_mc.NO_DIRECT
    assert layered_mc.camera_window(0.0, cone_deg=10.0)[2] == 1  # a cone is an angle bin: it holds singles


@pytest.mark.parametrize("albedo", [0.9, 0.99])
def test_the_records_towards_the_normal_hold_chandrasekhars_multiple_scattering(albedo):
    """The collision estimator's records (Histories.normal) against an analytic identity: for an index-matched,
    isotropically scattering half-space under a normal beam, pi times the radiance leaving along the normal,
    integrated over the surface, is a H(1)^2 / 8 (Chandrasekhar 1950, the bidirectional reflection of a
    semi-infinite atmosphere at mu = mu0 = 1), of which a / 8 is single scattering; the records hold the rest.
    The half-space is split into a coat over itself, so the vertical path to the surface crosses a face; the
    records are then reweighted to another albedo and the coat rescaled (still a half-space: the same total).
    Tolerance 2.5%: 4 seeds of 1e5 packets were within 1.1% of the identity (the records of one packet are
    correlated, so their standard error is estimated from seeds, not from the records)."""
    from test_exact import _h_function

    def identity(a):
        return a * (_h_function(a, 1.0)[0] ** 2 - 1.0) / 8.0

    def pi_total(h, stack, scale=None):
        ss, st = layered_mc._coefficients(stack, 0)
        return math.pi * h.normal.reweighed(ss, st, scale)[0][:, 0].sum()

    def half_space(a, coat=0.5):
        layer = Layer((1.0 - albedo) / albedo if a is None else (1.0 - a) / a, 1.0, 1.0, math.inf)
        return LayerStack((layer.replace(thickness=coat), layer))

    stack = half_space(None)
    h = layered_mc.simulate_histories(stack, 0, 100_000, seed=1)
    assert pi_total(h, stack) == pytest.approx(identity(albedo), rel=0.025)
    other = albedo + 0.5 * (1.0 - albedo)
    assert pi_total(h, half_space(other)) == pytest.approx(identity(other), rel=0.025)
    assert pi_total(h, stack, np.array([2.0, 1.0])) == pytest.approx(identity(albedo), rel=0.025)
    # every record is off the beam's axis (the first event, on it, is the closed forms' part) and carries a
    # finite positive weight; and the profile on the normal is built from them
    assert np.all(h.normal.r_mm > 0) and np.all(np.isfinite(h.normal.w0)) and np.all(h.normal.w0 > 0)


@pytest.mark.parametrize("cone", [15.0, 30.0])
def test_the_cone_records_hold_chandrasekhars_reflection_law_over_the_cone(cone):
    """The collision estimator's records into a camera's cone (Histories.cone) against the reflection law of an
    index-matched isotropic half-space (Chandrasekhar 1950): pi int L dA at exit cosine mu is
    a H(mu) H(1) / (4 (1 + mu)); averaged over the cone with the weight mu dmu, less the top layer's simple singles
    (the closed form's part, a / (4 (1 + mu)) (1 - exp(-sigma_t d (1 + 1 / mu))) for a coat d), it is what the
    records hold.  Tolerance 2.5%: 3 seeds of 1e5 packets were within 0.5% (a' 0.9, 0.99; 15 and 30 degrees)."""
    from test_exact import _h_function

    a, d = 0.9, 0.5
    layer = Layer((1.0 - a) / a, 1.0, 1.0, math.inf)
    stack = LayerStack((layer.replace(thickness=d), layer))
    x, wq = np.polynomial.legendre.leggauss(64)
    c0 = math.cos(math.radians(cone))
    mu = c0 + (1.0 - c0) * 0.5 * (x + 1.0)
    wmu = wq * mu
    f = a * (_h_function(a, mu) * _h_function(a, 1.0)[0] - 1.0 + np.exp(-d / a * (1.0 + 1.0 / mu))) / (4.0 * (1.0 + mu))
    ref = (wmu @ f) / wmu.sum()
    h = layered_mc.simulate_histories(stack, 0, 100_000, seed=4, cone_deg=cone)
    ss, st = layered_mc._coefficients(stack, 0)
    assert h.cone[0] == cone
    assert math.pi * h.cone[1].reweighed(ss, st)[0][:, 0].sum() == pytest.approx(ref, rel=0.025)


def test_the_cone_records_agree_with_the_exits_counted_in_the_cone():
    """Two estimators of one quantity from the same histories: the exits that leave inside a 30-degree cone,
    counted, and the collision estimator's records into it (slanted paths through a coat of index 1.4 over a
    base of 1.3, Fresnel at both faces, the base's singles included).  Bands of radius 0.1-0.3, 0.3-1, 1-3 mm:
    within 3% (1e6 packets; two seeds of 4e6 were within 1.1%, the exits' count noise)."""
    stack = _coat_over_base()
    h = layered_mc.simulate_histories(stack, 0, 1_000_000, seed=6, cone_deg=30.0)
    ss, st = layered_mc._coefficients(stack, 0)
    lo = math.cos(math.radians(30.0))
    assert h.cone_records((lo, 1.0, 1)) is h.cone[1] and h.cone_records((lo, 1.0, 2)) is None
    rec = h.reweighed(ss, st, None, [(lo, 1.0, 1)])[0][:, layered_mc.N_MOMENTS]
    kept, h_cone = h.cone, None
    object.__setattr__(h, "cone", h_cone)  # the same histories, the cone counted from their exits
    counted = h.reweighed(ss, st, None, [(lo, 1.0, 1)])[0][:, layered_mc.N_MOMENTS]
    object.__setattr__(h, "cone", kept)
    e = h.r_edges_mm
    for a, b in ((0.1, 0.3), (0.3, 1.0), (1.0, 3.0)):
        sel = (e[:-1] >= a) & (e[1:] <= b * 1.0001)
        assert math.pi * rec[sel].sum() == pytest.approx(counted[sel].sum() / (1.0 - lo * lo), rel=0.03), (a, b)
    # a camera's cone asked of a fresh cache is served by its records
    layered_mc.CACHE.clear()
    radiance(stack, np.array([0.5, 1.0]), cone_deg=15.0, model="exact")
    run = next(iter(layered_mc.CACHE._store.values()))[0]
    assert run.cone is not None and run.cone[0] == pytest.approx(15.0)
