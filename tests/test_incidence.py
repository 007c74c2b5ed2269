"""The oblique-incidence half-space tables (profiles/incidence.py) against Chandrasekhar, the walker's own
single-scattering tally, the normal-incidence tables (an independent run) and energy conservation."""

import math

import pytest

from layerlux.profiles import exact, incidence
from layerlux.profiles.halfspace_mc import TableGrid, simulate_halfspace
from test_exact import _h_function


def _sa(a_prime: float) -> float:
    return (1.0 - a_prime) / a_prime  # sigma_a with sigma_s' = 1


@pytest.mark.parametrize("a", [0.3, 0.9, 0.99])
def test_oblique_reflection_law_matches_chandrasekhar(a):
    # index-matched isotropic half-space, a broad beam entering at mu0, seen at mu: pi L / E =
    # (a / 4) H(mu) H(mu0) / (mu + mu0) (Chandrasekhar 1950, eq. IV.62; exact and independent of azimuth).
    # Ours: the incidence table's multiple scattering plus the closed-form single scattering.  The tables'
    # noise (2e5 packets per cosine) and the cubic in mu: within 1.3% measured at mu 0.3-1; bound 2.5%
    for mu0 in (1.0, 0.7, 0.4, 0.25):
        for mu in (1.0, 0.8, 0.5, 0.3):
            ms = incidence.multiple_radiance(_sa(a), 1.0, 1.0, 0.0, mu0, mu)
            ss = incidence.single_radiance(_sa(a), 1.0, 1.0, 0.0, mu0, mu, 0.3)
            ref = a * _h_function(a, mu)[0] * _h_function(a, mu0)[0] / (4.0 * (mu + mu0))
            assert ms + ss == pytest.approx(ref, rel=0.025), (a, mu0, mu)


@pytest.mark.parametrize("a", [0.1, 0.8, 0.99, 0.9999])
def test_oblique_total_reflectance_matches_chandrasekhar(a):
    # the albedo of the half-space for a beam entering at mu0: 1 - H(mu0) sqrt(1 - a) (Chandrasekhar eq. IV.53);
    # multiple scattering from the table plus the single-scattering total; 0.6% is ~3x the total's noise
    for ui, mu0 in enumerate(incidence.MU_NODES):
        ms = incidence.multiple_moments(_sa(a), 1.0, 1.0, 0.0)[0, ui, 0]
        ss = incidence.single_total(a, 1.0, 0.0, mu0)
        ref = 1.0 - _h_function(a, mu0)[0] * math.sqrt(1.0 - a)
        assert ms + ss == pytest.approx(ref, rel=0.006), (a, mu0)


def test_single_scattering_closed_form_matches_the_walkers_tally():
    # the tables' once-scattered exits (a = 1, every index and cosine) against the closed form: the same light
    # by two routes; the tally's binomial noise at 1e5-2e5 packets is <= 0.3% of the mean: bound 4 sigma
    tab = incidence.table()
    n = {p["g"]: p["packets_per_mu"] for p in tab.provenance["per_g"]}
    for gi, g in enumerate(tab.g):
        for ei, eta in enumerate(tab.etas):
            for ui, mu in enumerate(tab.mu):
                ref = incidence.single_total(1.0, float(eta), float(g), float(mu))
                sigma = math.sqrt(ref * (1 - ref) / n[float(g)])
                assert abs(tab.single[gi, ei, ui] - ref) < 4 * sigma + 1e-4, (g, eta, mu)


@pytest.mark.parametrize("eta,g", [(1.0, 0.0), (1.4, 0.0), (1.3, 0.75), (2.0, 0.9)])
def test_normal_incidence_agrees_with_the_independent_normal_tables(eta, g):
    # the incidence table at mu_in = 1 and the radially resolved tables of exact.py are separate runs (other
    # seeds, 2e5/1e5 against 1.5e6 packets): totals of multiple scattering within 1.5% (noise and interpolation)
    for ap in (0.3, 0.9, 0.99):
        ms_inc = incidence.multiple_moments(_sa(ap), 1.0, eta, g)[0, 0, 0]
        ms_tab = exact.totals(_sa(ap), 1.0, eta, g)[0]
        assert ms_inc == pytest.approx(ms_tab, rel=0.015), (eta, g, ap)


def test_conservation_without_absorption():
    # a = 1, index-matched: every packet comes back, at every entering angle (the truncated histories are
    # closed by the tail): multiple + single = 1 within 0.5%
    for ui, mu0 in enumerate(incidence.MU_NODES):
        tot = incidence.multiple_moments(0.0, 1.0, 1.0, 0.0)[0, ui, 0] + incidence.single_total(1.0, 1.0, 0.0, mu0)
        assert tot == pytest.approx(1.0, abs=0.005), mu0


def test_oblique_walks_are_seeded_apart_from_normal_ones():
    a = simulate_halfspace(0.0, [1.0], 2000, grid=TableGrid(n_max_transport=64), seed=3, mu_in=1.0)
    b = simulate_halfspace(0.0, [1.0], 2000, grid=TableGrid(n_max_transport=64), seed=3, mu_in=0.5)
    assert a.single[0] != b.single[0]
    with pytest.raises(ValueError, match="mu_in"):
        simulate_halfspace(0.0, [1.0], 10, mu_in=0.0)
