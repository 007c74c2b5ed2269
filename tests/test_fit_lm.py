"""The fit's Levenberg-Marquardt local stage (fit/optimize.py) on problems with known minima."""

import math

import numpy as np
import pytest

from layerlux.fit.optimize import levenberg_marquardt, minimise


def test_rosenbrock_as_residuals_reaches_its_minimum():
    # r = (10 (y - x^2), 1 - x) on x, y = 4 u - 2: chi^2 = 0 at (1, 1), i.e. u = (0.75, 0.75), along a curved valley
    def res(u):
        x, y = 4 * u - 2
        return np.array([10.0 * (y - x * x), 1.0 - x])

    u, f, n, ok, msg = levenberg_marquardt(res, np.array([0.2, 0.9]), max_evaluations=2000, xtol=1e-12, ftol=1e-15)
    assert ok, msg
    assert np.allclose(u, [0.75, 0.75], atol=1e-6) and f < 1e-12
    assert n < 400  # Gauss-Newton: a few dozen Jacobians, not a derivative-free search


def test_a_minimum_outside_the_box_ends_on_its_bound():
    # an exponential decay A exp(-k t) with k's best value (3) beyond the box's top (k = 2 u, u <= 1)
    t = np.linspace(0, 2, 30)
    data = 2.0 * np.exp(-3.0 * t)

    def res(u):
        return 1.0 * u[0] * np.exp(-2.0 * u[1] * t) * 4 - data

    u, f, n, ok, msg = levenberg_marquardt(res, np.array([0.3, 0.3]), max_evaluations=500)
    assert ok, msg
    assert u[1] == 1.0  # held at the bound, not past it
    # with k at its bound, the amplitude is the best one for k = 2: sum(d e) / sum(e e)
    e = 4 * np.exp(-2.0 * t)
    assert u[0] == pytest.approx(float(data @ e / (e @ e)), rel=1e-4)


def test_refused_points_end_the_stage_at_the_edge_of_the_trust_region():
    # a parabola with its minimum at u = (0.8, 0.5), whose residuals refuse every point with u0 > 0.6 (as the
    # layered Monte Carlo fit does where its pinned histories reach no further): steps there are rejected, the
    # stage ends inside the region, at its edge, well below its start's cost, with no NaN and no overflow (the
    # other coordinate need not be at its best: at the wall LM's steps shrink until it stops; a fit's next round
    # recentres there)
    def res(u):
        if u[0] > 0.6:
            return np.full(2, np.inf)
        return np.array([u[0] - 0.8, 3.0 * (u[1] - 0.5)])

    u0 = np.array([0.2, 0.1])
    u, f, n, ok, msg = levenberg_marquardt(res, u0, max_evaluations=500)
    assert np.all(np.isfinite(u)) and 0.55 <= u[0] <= 0.6
    assert f < 0.25 * float(res(u0) @ res(u0)) and ok, msg
    # a start that is itself refused ends at once, unconverged
    u, f, n, ok, msg = levenberg_marquardt(res, np.array([0.7, 0.5]))
    assert not ok and f == math.inf and "refused" in msg


def test_minimise_takes_lm_and_needs_the_residuals():
    def res(u):
        return np.array([u[0] - 0.3, 2.0 * (u[1] - 0.6)])

    u, f, st = minimise(lambda u: float(np.sum(res(u) ** 2)), np.array([0.9, 0.1]), global_algorithm="none",
                        local_algorithm="lm", residual_fun=res)  # fmt: skip
    assert np.allclose(u, [0.3, 0.6], atol=1e-6) and st[-1].algorithm == "LM" and st[-1].converged
    with pytest.raises(ValueError, match="needs the residuals"):
        minimise(lambda u: 0.0, np.array([0.5]), global_algorithm="none", local_algorithm="lm")
    assert math.isfinite(f)
