"""Dipole (Jensen et al. 2001) against its closed-form total and transform."""

import numpy as np
import pytest

from layerlux.profiles import Layer, dipole
from layerlux.profiles.hankel import HankelPlan, log_grid


def _energy(layer, eta):
    # 2 pi int r R dr = 2 pi int r^2 R d(ln r) on a fine log grid; the profile is
    # flat below 1e-6 mfp (a disc pi r0^2 R(0) is added) and below e^-60 of its
    # peak beyond 60 diffusion lengths.
    mfp = float(layer.mfp[0])
    s = float(layer.sigma_tr[0])
    r_hi = 60.0 / s if s > 0 else 1e6 * mfp
    r = log_grid(1e-6 * mfp, r_hi, 40000)
    R = dipole.reflectance(r, layer, eta=eta)[0]
    g = r**2 * R
    x = np.log(r)
    return 2 * np.pi * (np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(x)) + 0.5 * r[0] ** 2 * R[0])


@pytest.mark.parametrize("albedo", [0.01, 0.1, 0.5, 0.9, 0.99, 0.999, 0.9999])
@pytest.mark.parametrize("eta", [1.0, 1.3, 1.5])
def test_integral_equals_closed_form_total(albedo, eta):
    # an analytic identity (Jensen et al. 2001, eq. 5 and its integral): 2 pi int r R_d dr equals Jensen's
    # closed-form Rd.  rtol 1e-4 as the issue asks; the quadrature above is
    # good to ~1e-7 (40000 log steps of 3e-4).
    sigma_t = 2.0
    layer = Layer(sigma_t * (1 - albedo), sigma_t * albedo, eta, np.inf)
    closed = dipole.total_reflectance(layer, eta=eta)[0]
    assert _energy(layer, eta) == pytest.approx(closed, rel=1e-4)
    # and the transform at k = 0 is the same number, exactly
    assert dipole.reflectance_hat([0.0], layer, eta=eta)[0, 0] == pytest.approx(closed, rel=1e-12)


def test_closed_form_transform_inverts_to_profile():
    # an identity: the inverse Hankel transform of the dipole's closed-form F(k) reproduces
    # the profile.  By the fast QFHT this is limited by the transform's own
    # error (~1e-5 of the peak with a 4096-point grid).
    layer = Layer([0.0021, 0.0041, 0.0071], [2.19, 2.62, 3.0], 1.5, np.inf)
    r = log_grid(1e-4, 1e3, 4096)
    plan = HankelPlan(r)
    back = plan.inverse(dipole.reflectance_hat(plan.k, layer))
    exact = dipole.reflectance(r, layer)
    core = r < 10.0
    assert np.max(np.abs(back - exact)[:, core] / exact[:, core]) < 1e-4


def test_non_absorbing_half_space_reflects_everything():
    layer = Layer(0.0, 1.0, 1.3, np.inf)
    assert dipole.total_reflectance(layer)[0] == pytest.approx(1.0, abs=1e-15)
