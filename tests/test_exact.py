"""The exact half-space model (tabulated Monte Carlo) against analytic transport and an independent Monte Carlo."""

import math
import warnings

import numpy as np
import pytest

from layerlux.profiles import Layer, LayerStack, exact, montecarlo
from layerlux.profiles.halfspace_mc import TableGrid, runs_of_table, simulate_halfspace, write_table
from layerlux.profiles.model import (
    ProfileValidityWarning,
    models_used,
    radiance,
    radiance_peak,
    reflectance,
    total_reflectance,
)


def _h_function(a: float, mu, n: int = 200) -> np.ndarray:
    """Chandrasekhar's H-function of isotropic scattering (Radiative Transfer, 1950, eq. IV.12), by iteration
    of 1/H(mu) = sqrt(1 - a) + (a / 2) int_0^1 mu' H(mu') / (mu + mu') dmu' on Gauss-Legendre nodes."""
    x, w = np.polynomial.legendre.leggauss(n)
    m, w = 0.5 * (x + 1.0), 0.5 * w
    H = np.ones(n)
    for _ in range(5000):
        new = 1.0 / (math.sqrt(1.0 - a) + 0.5 * a * (w * m * H / (m[:, None] + m[None, :])).sum(axis=1))
        if np.max(np.abs(new - H)) < 1e-13:
            break
        H = new
    mu = np.atleast_1d(np.asarray(mu, float))
    return 1.0 / (math.sqrt(1.0 - a) + 0.5 * a * (w * m * H / (mu[:, None] + m[None, :])).sum(axis=1))


def _half_space(albedo_prime: float, eta: float, g: float = 0.0, sigma_s_prime: float = 1.0) -> LayerStack:
    sa = sigma_s_prime * (1.0 - albedo_prime) / albedo_prime
    return LayerStack((Layer(sa, sigma_s_prime, eta, math.inf, g=g),))


@pytest.mark.parametrize("a", [0.1, 0.5, 0.9, 0.99, 0.999])
def test_reflection_law_matches_chandrasekhar(a):
    # index-matched, isotropic half-space under a normal beam: the radiance integrated over the surface is
    # (a / 4) H(mu) H(1) / (1 + mu) per unit incident power (times pi; Chandrasekhar 1950, eq. IV.62);
    # the table (1.5e6 packets) plus the closed-form single scattering is within 0.45% of it at
    # mu 0.3-1 (measured); 1% leaves room for the table's noise
    tab = exact.table()
    h1 = _h_function(a, 1.0)[0]
    for mu in (1.0, 0.95, 0.8, 0.5, 0.3):
        q = np.pi * exact._angular_vector(mu, tab.n_moments)
        ours = tab.bin_mass(0, 0, a, q).sum() + a / (4.0 * (1.0 + mu))
        ref = a * _h_function(a, mu)[0] * h1 / (4.0 * (1.0 + mu))
        assert ours == pytest.approx(ref, rel=0.01), (a, mu)
    # along the normal the camera takes the tables' collision estimator U, a tally of its own (1.2e6 packets):
    # within 0.33% of the identity at every albedo here (the moments' rebuild at mu = 1: 0.04-0.37%); 1% as above
    ours = tab.bin_mass(0, 0, a, tab.q(("view", 0.0), 0), key=("view", 0.0)).sum() + a / 8.0
    assert ours == pytest.approx(a * h1 * h1 / 8.0, rel=0.01), a


@pytest.mark.parametrize("a", [0.05, 0.5, 0.9, 0.99, 0.9999])
def test_total_reflectance_matches_chandrasekhar(a):
    # the albedo of a semi-infinite isotropic medium at normal incidence: 1 - H(1) sqrt(1 - a)
    # (Chandrasekhar 1950, eq. IV.53); 0.5% is ~3x the table's noise in the total
    stack = _half_space(a, 1.0)
    ref = 1.0 - _h_function(a, 1.0)[0] * math.sqrt(1.0 - a)
    assert total_reflectance(stack, model="exact")[0] == pytest.approx(ref, rel=0.005)


def test_giovanelli_half_space():
    # semi-infinite, n = 1.5, mu_a = 10, mu_s = 90 cm^-1, g = 0: total reflectance with the specular 0.04 is
    # 0.2600 (Giovanelli 1955, MCML manual Table 6.2; MCML itself 0.25907 +- 0.00170): within MCML's 3 sigma
    stack = LayerStack((Layer(1.0, 9.0, 1.5, math.inf),))
    r_sp = 0.04
    total = r_sp + (1.0 - r_sp) * total_reflectance(stack, model="exact")[0]
    assert abs(total - 0.2600) < 3 * 0.0017


def test_single_scattering_closed_form_matches_the_tallies():
    # the generator tallies the exits after exactly one scattering; their total at albedo 1 must be the closed
    # form's, for every index node (noise of 1.5e6 packets: ~1e-3 relative at the smallest total, 0.0007)
    with np.load(exact._table_path(), allow_pickle=False) as z:
        single = z["single"][0]
        etas = z["etas"]
    for k, eta in enumerate(etas):
        _, s1 = exact.totals(1e-12, 1.0, float(eta), 0.0)
        assert single[k] == pytest.approx(s1, rel=0.02), eta


def test_peak_is_the_normal_limit_of_the_oblique_line():
    # at an oblique view single scattering is a 1/r line spread over r ~ tan(theta) / sigma_t; its area integral
    # tends to the view-0 peak as the view closes in: pi a T_in T_F p / (eta^2 (1 + mu_i)) -> the peak
    sa, ssp, eta = 0.05, 1.0, 1.4
    r = np.geomspace(1e-9, 1.0, 20001)
    q = exact.single(sa, ssp, eta, 0.0, r, 0.05)
    area = np.trapezoid(2 * np.pi * r * q, r)
    assert area == pytest.approx(exact.peak(sa, ssp, eta, 0.0, 0.0), rel=2e-3)
    assert exact.peak(sa, ssp, eta, 0.0, 10.0) == 0.0


def test_profile_integrates_to_the_total():
    # 2 pi int r R dr of the point profile against the tables' own bin sums; 0.5% is the issue's bound
    rng = np.random.default_rng(4)
    r = np.geomspace(1e-5, 1e4, 6000)
    for _ in range(12):
        ssp = 10 ** rng.uniform(-1, 1)
        sa = ssp * 10 ** rng.uniform(-7, 0.5)
        eta = float(rng.choice([1.0, 1.3, 1.4, 1.5]))
        stack = LayerStack((Layer(sa, ssp, eta, math.inf),))
        R = reflectance(stack, r / ssp, model="exact")
        integral = np.trapezoid(2 * np.pi * (r / ssp) * R, r / ssp, axis=1)
        assert integral == pytest.approx(total_reflectance(stack, model="exact"), rel=5e-3), (sa, ssp, eta)


def test_a_regenerated_slice_agrees_within_its_noise():
    # 2e5 fresh packets of g = 0 at two of the table's indices, another seed: the profile at three albedos over
    # the radii where the slice's own noise (spread of its 8 groups) is below 5% and the light above 1e-8 of
    # its peak agrees within 5 sigma + 1% (some 50 bins a case, correlated through shared packets)
    run = simulate_halfspace(0.0, [1.0, 1.4], 200_000, grid=TableGrid(n_max_transport=2048), seed=99)
    shipped = exact.table()
    ei = {1.0: 0, 1.4: int(np.argmin(np.abs(shipped.etas - 1.4)))}
    for k, eta in enumerate((1.0, 1.4)):
        for a in (0.5, 0.9, 0.99):
            w = shipped.count_weights(0, a)
            fresh = run.H[k, :, :, 0] @ w
            groups = run.H_groups_m0[:, k] @ w
            err = groups.std(axis=0, ddof=1) / math.sqrt(groups.shape[0])
            ref = shipped.H[0][ei[eta], :, :, 0] @ w
            ok = (fresh > 1e-8 * fresh.max()) & (err < 0.05 * fresh)
            assert ok.sum() > 25, (eta, a)
            dev = np.abs(fresh[ok] - ref[ok])
            assert np.all(dev <= 5 * err[ok] + 0.01 * ref[ok]), (eta, a, np.max(dev / err[ok]))
            # the normal radiance U (the shipped one from 1.2e6 packets of other seeds) in bands of a decade of
            # radius from 0.01 to 10 transport mean free paths: within 3% (measured within 0.6%, the same
            # histories serving all three albedos)
            edges = shipped.x_edges
            for lo in (0.01, 0.1, 1.0):
                band = (edges[:-1] >= lo) & (edges[1:] <= 10 * lo * 1.0001)
                u_new = (run.U[k] @ w)[band].sum()
                u_old = (shipped.U[0][ei[eta]] @ w)[band].sum()
                assert u_new == pytest.approx(u_old, rel=0.03), (eta, a, lo)


def test_write_table_round_trip(tmp_path):
    run = simulate_halfspace(0.0, [1.0, 1.5], 8192, grid=TableGrid(n_max_transport=256), seed=1)
    path = tmp_path / "t.npz"
    write_table([run], path)
    tab = exact.HalfspaceTable.from_npz(path)
    assert tab.g.tolist() == [0.0] and tab.etas.tolist() == [1.0, 1.5]
    assert np.allclose(tab.H[0], run.H, rtol=1e-3, atol=0)
    assert tab.U is not None and np.allclose(tab.U[0], run.U, rtol=1e-3, atol=0)
    assert tab.provenance["per_g"][0]["packets"] == 8192
    # a=1: what left plus what the cut kept is everything that entered (no absorption): exactly for eta 1
    # (no roulette), in expectation for 1.5, whose weights roulette played with (8192 packets: ~1e-3)
    total = tab.H[0][..., 0].sum(axis=(1, 2)) + run.single + run.truncated
    assert total[0] == pytest.approx(1.0, abs=1e-9)
    assert total[1] == pytest.approx(1.0, abs=3e-3)


def test_a_table_gains_a_g_node_and_keeps_the_others(tmp_path):
    # the nodes read back from a table file and written again beside a new one are the same arrays, and the
    # provenance of the kept node (its packets and seeds) survives
    grid = TableGrid(n_max_transport=128)
    old = tmp_path / "old.npz"
    write_table([simulate_halfspace(0.0, [1.0, 1.4], 4096, grid=grid, seed=3)], old, seeds={0.0: [3, 4]})
    kept, prov = runs_of_table(old)
    assert [r.g for r in kept] == [0.0] and kept[0].n_packets == 4096
    new = tmp_path / "new.npz"
    write_table(kept + [simulate_halfspace(0.5, [1.0, 1.4], 2048, grid=grid, seed=9)], new,
                seeds={0.0: prov["per_g"][0]["seeds"]})  # fmt: skip
    a, b = exact.HalfspaceTable.from_npz(old), exact.HalfspaceTable.from_npz(new)
    assert b.g.tolist() == [0.0, 0.5]
    assert np.array_equal(a.H[0], b.H[0]) and np.array_equal(a.n_edges[0], b.n_edges[0])
    assert np.array_equal(a.tail_c[0], b.tail_c[0]) and np.array_equal(a.tail_kappa[0], b.tail_kappa[0])
    assert b.provenance["per_g"][0]["seeds"] == [3, 4] and b.provenance["per_g"][1]["packets"] == 2048
    with pytest.raises(ValueError, match="halfspace-table"):
        np.savez(tmp_path / "x.npz", format="other")
        runs_of_table(tmp_path / "x.npz")


def test_against_the_independent_monte_carlo():
    # the project's MCML-rules Monte Carlo (all-or-none Fresnel, absorption by weight, another code path) at
    # a' = 0.9, eta 1.4: radiance in the [0, 30] degree exit bin, averaged over its radial bins; bins whose
    # noise is under 3%: within 3 sigma + 1.5%
    stack = _half_space(0.9, 1.4)
    res = montecarlo.simulate(stack, 300_000, seed=5, r_max_mm=5.0, n_r=20, n_theta=3)
    L, Le = res.radiance("R")
    q_mc, q_err = math.pi * L[0, :, 0], math.pi * Le[0, :, 0]
    e = res.r_edges_mm
    sub = (np.arange(16) + 0.5) / 16
    rs = (e[:-1, None] + np.diff(e)[:, None] * sub[None, :]).ravel()
    q = radiance(stack, rs, cone_deg=30.0, model="exact")[0].reshape(-1, 16)
    q_bins = (q * rs.reshape(-1, 16)).sum(axis=1) / rs.reshape(-1, 16).sum(axis=1)
    ok = (q_err < 0.03 * q_mc) & (res.r_mm > 0.05)
    assert ok.sum() >= 8
    assert np.all(np.abs(q_bins[ok] - q_mc[ok]) <= 3 * q_err[ok] + 0.015 * q_mc[ok])


def test_the_radiance_on_the_normal_against_the_independent_monte_carlo():
    # the camera on the normal is where rebuilding the radiance from four angular moments is least
    # constrained (the end of the cosine range): the MCML-rules Monte Carlo's [0, 10] degree exit bin over
    # the annulus 0.5-4.5 transport mean free paths at a' = 0.9, eta 1.4 (4e6 packets, its standard error
    # 0.56%) against the tables' cone average.  Within 3 sigma; the plain cubic in mu_o the tables used
    # before read +1.1 to +2.8% here over seeds 1-4 (this basis -0.7 to +0.9%)
    stack = LayerStack((Layer(0.1, 0.9, 1.4, math.inf),))
    res = montecarlo.simulate(stack, 4_000_000, seed=2, r_max_mm=4.5, n_r=9, n_theta=9)
    L, Le = res.radiance("R")
    e = res.r_edges_mm
    area = np.pi * (e[2:] ** 2 - e[1:-1] ** 2)  # the annuli from 0.5 mm out
    q_mc = math.pi * float((L[0, 1:, 0] * area).sum() / area.sum())
    q_err = math.pi * float(np.sqrt(((Le[0, 1:, 0] * area) ** 2).sum()) / area.sum())
    rs = np.linspace(0.5, 4.5, 1025)[:-1] + 2.0 / 1024  # midpoints: the annulus average with the weight r dr
    q = radiance(stack, rs, cone_deg=10.0, model="exact")[0]
    ours = float((q * rs).sum() / rs.sum())
    assert abs(ours - q_mc) <= 3.0 * q_err, (ours / q_mc - 1.0, q_err / q_mc)

def test_models_used_and_fallback():
    assert models_used(_half_space(0.9, 1.4)) == [["exact (tables)"] * 3]
    assert models_used(_half_space(0.9, 1.4), "diffusion") == [["diffusion"] * 3]
    # outside the tables' eta the Monte Carlo serves an absorbing half-space; a very translucent one would
    # cost ~1e10 events per channel, more than "exact" runs, and falls back to diffusion with the reason
    assert models_used(_half_space(0.9, 2.5)) == [["exact (Monte Carlo)"] * 3]
    out = Layer(sigma_a=1e-6, sigma_s_prime=1.0, eta=2.5, thickness=math.inf)
    assert models_used(out)[0][0].startswith("diffusion (the Monte Carlo would take about")
    with pytest.warns(ProfileValidityWarning, match="falls back"):
        reflectance(out, [1.0], model="exact")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reflectance(out, [1.0])  # "auto" takes diffusion without a warning: it was not asked for "exact"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(model="tables"), "model must be one of"),
        (dict(view_deg=95.0), "view_deg must be an angle in"),
        (dict(view_deg=10.0, cone_deg=5.0), "cone_deg applies to a camera on the normal"),
        (dict(tolerance=0.0), "tolerance must be"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        radiance(_half_space(0.9, 1.4), [1.0], **kwargs)


def test_radiance_peak_only_on_the_normal():
    stack = _half_space(0.5, 1.3)
    p0 = radiance_peak(stack)
    assert np.all(p0 > 0)
    assert np.all(radiance_peak(stack, view_deg=5.0) == 0)
    assert np.all(radiance_peak(stack, model="diffusion") == 0)
    # at view 0 nothing of single scattering is left at r > 0; at 10 degrees it is there and the peak is not
    assert np.all(exact.single(0.5, 0.5, 1.3, 0.0, np.array([0.01, 0.5]), 0.0) == 0)
    assert np.all(exact.single(0.5, 0.5, 1.3, 0.0, np.array([0.01, 0.5]), 10.0) > 0)


def test_tabulated_cone_single_scattering_is_the_quadrature():
    # single(..., cone_deg) of a half-space interpolates F(rho) = Q_1 / (a sigma_t^2), tabulated once per
    # (eta, g, cone): against the quadrature itself within 1.1e-4 relative (measured over a' 0.05-0.999,
    # eta 1-2, g 0/0.8, cones 5-30 deg, r 1e-6-200 mm); bound 3e-4.  A top layer (finite depth) keeps the nodes
    r = np.concatenate([[0.0], np.geomspace(1e-6, 200.0, 800)])
    for ap, eta, g, cone in ((0.05, 1.0, 0.0, 15.0), (0.9, 1.5, 0.8, 30.0), (0.999, 2.0, 0.0, 5.0)):
        sa = (1.0 - ap) / ap
        fast = exact.single(sa, 1.0, eta, g, r, 0.0, cone)
        slow = exact._single_nodes(sa, 1.0, eta, g, r, 0.0, cone, math.inf)
        live = slow > 1e-250
        assert fast[0] == 0.0 and np.all(np.abs(fast[live] / slow[live] - 1.0) < 3e-4), (ap, eta, g, cone)
    assert np.array_equal(exact.single(0.1, 1.0, 1.4, 0.0, r, 0.0, 15.0, depth_mm=0.3),
                          exact._single_nodes(0.1, 1.0, 1.4, 0.0, r, 0.0, 15.0, 0.3))


def test_index_nodes_at_once_equal_one_at_a_time():
    # the combined evaluation of several index nodes (what multiple() uses) against bin_mass node by node,
    # and the compiled low-end slopes against the per-row reference
    tab = exact.table()
    a = np.array([0.3, 0.9, 0.999])
    for key in (None, ("view", 30.0), ("cone", 15.0)):
        both = tab.bin_masses(1, (2, 3, 4), a, key)
        for k, ei in enumerate((2, 3, 4)):
            np.testing.assert_allclose(both[k], tab.bin_mass(1, ei, a, tab.q(key, ei), key), rtol=1e-12, atol=0)
    t, ys = exact._bins_to_points(tab.bin_masses(0, (3,), a, None), tab.x_edges, tab.dln_x)
    rows = ys.reshape(-1, ys.shape[-1]).copy()
    rows[1, :3] = -np.inf  # an empty start: the slope comes from the next finite bins
    want = [exact._low_slope(t, row) for row in rows]
    np.testing.assert_allclose(exact._low_slopes(t, rows), want, rtol=1e-12)


def _multiple_node_by_node(sa, ssp, eta, g, r, view_deg):
    """multiple() the long way: every (g, index) node's bins through bin_mass and _bins_to_points one at a time,
    the index nodes combined on the bins' centres, each g node interpolated at its own radii (_interp_log),
    and beyond the table the tail's density evaluated at every radius (no interpolation grid)."""
    tab = exact.table()
    key = None if view_deg is None else ("view", float(view_deg))
    st_p = sa + ssp
    ap = ssp / st_p
    gidx, gw = exact._lagrange(tab.g, g, exact.G_ORDER)
    eidx, ew = exact._lagrange(tab.etas, eta, 3)
    logs = np.zeros((sa.size, r.size))
    dark = np.zeros(logs.shape, bool)
    for gi, wg in zip(gidx, gw):
        a_g, c_g = exact._reduced_albedo_to_node(ap, float(tab.g[gi]))
        lx = np.log(np.maximum(r[None, :] * (st_p * c_g)[:, None], 0.1 * tab.x_edges[1]))
        y, slope, tail = 0.0, 0.0, 0.0
        for ei, we in zip(eidx, ew):
            q = tab.q(key, ei)  # the index node's own basis
            t, ys = exact._bins_to_points(tab.bin_mass(gi, ei, a_g, q, key), tab.x_edges, tab.dln_x)
            with np.errstate(invalid="ignore"):
                y = y + we * ys
            slope = slope + we * np.array([exact._low_slope(t, row) for row in ys])
            with np.errstate(divide="ignore", invalid="ignore"):
                dens = np.array([tab.tail_density(gi, ei, a_g[c], np.exp(lx[c])) for c in range(sa.size)])
                tail = tail + we * np.log(dens * float(tab.tail_ang[gi, ei] @ q))
        yo = exact._interp_log(t, y, lx, np.clip(slope, -1.5, 0.0))
        beyond = lx > t[-1]
        yo[beyond] = tail[beyond]
        dark |= ~np.isfinite(yo)
        logs += wg * (np.where(np.isfinite(yo), yo, 0.0) + 2.0 * np.log(st_p * c_g)[:, None])
    out = np.exp(logs)
    out[dark] = 0.0
    return out, beyond


@pytest.mark.parametrize("eta, g, view", [(1.37, 0.62, 0.0), (1.3, 0.0, None), (1.55, 0.9, 60.0), (1.0, 0.3, 30.0)])
def test_multiple_equals_its_node_by_node_evaluation(eta, g, view):
    # the compiled evaluation (weights and bins in one product, the points and the g nodes in one pass) against
    # the same model evaluated node by node, inside the table and beyond it (the tail's asymptote)
    sa = np.array([1e-4, 0.03, 0.5])
    ssp = np.array([1.0, 0.8, 1.5])
    r = np.concatenate([[0.0, 1e-7], np.geomspace(1e-4, 2000.0, 1500)])
    got = exact.multiple(sa, ssp, eta, g, r, view)
    want, beyond = _multiple_node_by_node(sa, ssp, eta, g, r, view)
    assert beyond.any() and (~beyond).any()
    np.testing.assert_array_equal(got == 0, want == 0)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=0)


def test_tail_closed_form_against_adaptive_quadrature():
    # the inverse-Gaussian closed forms of the histories beyond n_max (mass I and density integral J), against
    # scipy's adaptive quadrature in u = sqrt(N / n) (another route to the same integrals): 1e-9 is the
    # quadrature's own tolerance; J where it is used (b >= 0.01 N, the density beyond the table)
    from scipy.integrate import quad

    for n_max in (2048, 40960):
        N = n_max + 0.5
        for a in (1.0, 1 - 1e-7, 0.9999, 0.999, 0.99):
            lam = -math.log(a)
            for b in (0.0, 1e-2, 1.0, 1e2, 1e4, N, 10 * N, 100 * N):
                def f(u, p):
                    # n = N / u^2: n^-p dn = 2 N^(1 - p) u^(2p - 3) du
                    if u <= 0:
                        return 0.0
                    return 2.0 * N ** (1.0 - p) * u ** (2 * p - 3) * math.exp(-lam * N / u**2 - b * u**2 / N)

                i_b, j_b = (float(v[0, 0]) for v in exact.tail_integral(n_max, a, [b]))
                opts = dict(epsabs=0.0, epsrel=1e-12, limit=400, points=[0.5, 0.9, 0.99])
                i_q = quad(f, 0.0, 1.0, args=(1.5,), **opts)[0]
                assert i_b == pytest.approx(i_q, rel=1e-9), (n_max, a, b)
                if b >= 0.01 * N:
                    j_q = quad(f, 0.0, 1.0, args=(2.5,), **opts)[0]
                    assert j_b == pytest.approx(j_q, rel=1e-9), (n_max, a, b)


@pytest.mark.parametrize("gi", [0, 2, 5])
def test_tail_quadrature_against_its_closed_form(gi):
    # the fixed nodes the tables' tail is summed on against the closed form, lambda N = 0-40 (beyond, the tail
    # is below e^-40 of its mass at a = 1): its mass within 1e-6, each radial bin's within 1e-4 where the bin
    # holds more than 1e-12 of the tail (and its edges are not so small that the closed form's difference
    # cancels: b >= 0.01 N); the trapezoid used before was 0.6% off in the mass at lambda N = 2, 25% at 19
    tab = exact.table()
    N = float(tab.n_max[gi]) + 0.5
    for ei in (0, 3, 7):
        P = tab._tail_matrix(gi, ei)
        b = tab.x_edges**2 / tab.tail_kappa[gi, ei]
        for lam_n in np.concatenate([[0.0], np.geomspace(1e-6, 40.0, 12)]):
            a = math.exp(-lam_n / N)
            w = exact.tail_weights(int(tab.n_max[gi]), a)
            i_edge = exact.tail_integral(int(tab.n_max[gi]), a, b[:-1])[0][0]
            ref = i_edge - np.append(i_edge[1:], 0.0)
            assert w.sum() == pytest.approx(i_edge[0], rel=1e-6), lam_n
            ok = (b[1:] >= 0.01 * N) & (ref > 1e-12 * i_edge[0])
            np.testing.assert_allclose((w @ P)[ok], ref[ok], rtol=1e-4, err_msg=f"lambda N {lam_n:g}")


def test_tabulated_single_flux_is_the_quadrature():
    # a half-space's R_1 from its table in sigma_t r against the depth quadrature at every radius: 1e-4 where
    # the profile is above 1e-12 of its peak (the table's log-linear interpolation reaches 3e-5 there)
    rng = np.random.default_rng(1)
    for _ in range(6):
        eta, g = float(rng.uniform(1.0, 2.0)), float(rng.uniform(0.0, 0.95))
        ssp = 10 ** rng.uniform(-2, 1.5)
        sa = ssp * 10 ** rng.uniform(-6, 1)
        r = np.concatenate([[0.0, 1e-12], np.geomspace(1e-7, 300.0, 1500) / ssp])
        got = exact.single_flux(sa, ssp, eta, g, r)
        want = exact._single_flux_quadrature(sa, ssp, eta, g, r, math.inf)
        seen = want > 1e-12 * want.max()
        np.testing.assert_allclose(got[seen], want[seen], rtol=1e-4, err_msg=f"eta {eta:.3f} g {g:.3f}")


def test_no_dark_radius_at_the_tables_edge():
    # radii within 1e-13 of the table's last reduced radius: the choice "beyond the table" (the tail's
    # asymptote) is made by the same arithmetic as the compiled evaluation's, so no radius falls between the
    # two (it read 0 for 30 of 492 such radii before)
    tab = exact.table()
    _, t = tab.bin_geometry()
    sa, ssp = np.array([1e-4, 1e-3]), np.array([1.0, 2.0])
    st = sa + ssp
    for g, eta in ((0.0, 1.3), (0.62, 1.37), (0.3, 1.55)):
        for gi in exact._stencil("g", g, exact.G_ORDER)[0]:
            _, c_g = exact._reduced_albedo_to_node(ssp / st, float(tab.g[gi]))
            for c in range(2):
                r = np.exp(t[-1]) / (st[c] * c_g[c]) * (1.0 + np.linspace(-1e-13, 1e-13, 41))
                assert (exact.multiple(sa, ssp, eta, g, r, 0.0)[c] > 0).all(), (g, eta, gi, c)


@pytest.mark.parametrize("case", [(0.02, 1.0, 1.4, 0.0), (0.05, 2.0, 1.3, 0.8), (0.1, 1.0, 1.0, 0.5)])
def test_a_ten_degree_cone_near_the_beam_sees_what_the_normal_sees(case):
    """Near the beam (0.1-1 transport mean free paths) direct counts of 1.2e7 histories put the radiance averaged
    over a 10-degree cone within 0.5% of its value on the normal (g 0, eta 1.4; benchmarks/normal_view.py and the
    layered model's collision estimator).  The tables' normal value is their collision estimator U, a cone's
    average the moments' rebuild corrected by the moments' error on the normal; without that correction the two
    differed by up to 6% here.  3%: the moments' own variation over the cone, measured within 2.2%."""
    sa, ssp, eta, g = case
    r = np.geomspace(0.1, 1.0, 8) / (sa + ssp)
    ratio = exact.multiple(sa, ssp, eta, g, r, 0.0, cone_deg=10.0) / exact.multiple(sa, ssp, eta, g, r, 0.0)
    assert np.all(np.abs(ratio - 1.0) < 0.03), ratio
