"""nlopt drivers: a global stage to find the basin, then a local refinement.

The optimiser sees the unit cube [0, 1]^n (:class:`layerlux.fit.params.Parameterisation`).

Global stage (``global_algorithm``):

* ``"crs2"`` -- controlled random search with local mutation, GN_CRS2_LM
  (Kaelo & Ali, J. Optim. Theory Appl. 130, 253, 2006); seeded through
  ``nlopt.srand`` so that a fit is reproducible;
* ``"mlsl"`` -- multi-level single linkage on a low-discrepancy sequence,
  GN_MLSL_LDS, with BOBYQA as its local searches (Kan & Timmer, Math.
  Program. 39, 27, 1987);
* ``"direct"`` -- DIRECT-L, GN_DIRECT_L (Gablonsky & Kelley, J. Global
  Optim. 21, 27, 2001), deterministic;
* ``"none"`` -- start the local stage at the template's values.

Local stage (``local_algorithm``): ``"bobyqa"`` (LN_BOBYQA, Powell's bounded
quadratic models, derivative free; the default), ``"sbplx"`` (LN_SBPLX), or the
gradient methods ``"lbfgs"`` (LD_LBFGS) and ``"slsqp"`` (LD_SLSQP) with
central finite-difference gradients.

``"lm"`` is Levenberg-Marquardt on the residual vector (not nlopt's; Marquardt,
J. SIAM 11, 431, 1963): forward-difference Jacobians, the damped Gauss-Newton
step (J^T J + lambda diag(J^T J)) d = -J^T r clipped to the box, lambda
divided by 3 on a step that lowers chi^2 and multiplied by 4 on one that
does not.  A least-squares cost near its optimum is nearly quadratic in
the step, which Gauss-Newton uses and a derivative-free method must
discover: it needs a few Jacobians (n + 1 evaluations each) where BOBYQA
spends hundreds of evaluations in 9 dimensions, which matters where an
evaluation is a Monte Carlo reweighting.

The local stage starts from the best point the global stage saw
and is restarted from its own result (up to ``restarts`` times) while that
lowers the cost by more than ``restart_tol`` relative: BOBYQA's trust region
can shrink and stop early in a long curved valley, such as the one between a
thin layer's thickness and its coefficients.  The best points are tracked
here, not taken from nlopt, so a stage that ends by an exception such as
``RoundoffLimited`` still hands on its best point).  Its nlopt return code
decides convergence: SUCCESS, STOPVAL, FTOL and XTOL count as converged,
MAXEVAL and MAXTIME do not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import nlopt
import numpy as np

__all__ = ["GLOBAL_ALGORITHMS", "LOCAL_ALGORITHMS", "Stage", "minimise"]

from .choices import GLOBAL_ALGORITHMS, LOCAL_ALGORITHMS  # noqa: E402  (re-exported)
_CONVERGED = {nlopt.SUCCESS: "converged", nlopt.STOPVAL_REACHED: "reached the target cost",
              nlopt.FTOL_REACHED: "converged (cost tolerance)", nlopt.XTOL_REACHED: "converged (parameter tolerance)"}  # fmt: skip
_STOPPED = {nlopt.MAXEVAL_REACHED: "used its evaluation budget without converging",
            nlopt.MAXTIME_REACHED: "ran out of time without converging"}  # fmt: skip
#: central-difference step for the gradient methods, in unit-cube coordinates
_FD_STEP = 1e-6


@dataclass(frozen=True)
class Stage:
    """What one optimisation stage did."""

    algorithm: str
    evaluations: int
    cost: float
    converged: bool
    message: str

    def to_dict(self) -> dict:
        return {"algorithm": self.algorithm, "evaluations": self.evaluations, "cost": _finite(self.cost),
                "converged": self.converged, "message": self.message}  # fmt: skip


def _finite(x: float):
    return float(x) if math.isfinite(x) else None


class _Tracked:
    """Wraps the cost for nlopt: counts evaluations, remembers the best point, adds FD gradients."""

    def __init__(self, fun: Callable[[np.ndarray], float]):
        self.fun = fun
        self.n = 0
        self.best_x: np.ndarray | None = None
        self.best_f = math.inf

    def __call__(self, x, grad):
        x = np.asarray(x, dtype=float)
        f = self._eval(x)
        if grad.size > 0:
            for i in range(x.size):
                h = _FD_STEP
                xp, xm = x.copy(), x.copy()
                xp[i] = min(x[i] + h, 1.0)
                xm[i] = max(x[i] - h, 0.0)
                grad[i] = (self._eval(xp) - self._eval(xm)) / (xp[i] - xm[i])
        return f

    def _eval(self, x):
        f = float(self.fun(x))
        if not math.isfinite(f):
            f = 1e300
        self.n += 1
        if f < self.best_f:
            self.best_f = f
            self.best_x = x.copy()
        return f


def _run(opt, tracked: _Tracked, x0: np.ndarray) -> tuple[int | None, str]:
    """Run nlopt; returns (return code or None, exception text or '')."""
    try:
        opt.optimize(x0)
        return opt.last_optimize_result(), ""
    except nlopt.RoundoffLimited:
        return None, "stopped by round-off (no further progress possible)"
    except (RuntimeError, ValueError) as exc:  # nlopt.Failure and invalid arguments
        return -1, f"nlopt failed: {exc}"


def minimise(
    fun: Callable[[np.ndarray], float],
    u0: np.ndarray,
    *,
    global_algorithm: str = "mlsl",
    local_algorithm: str = "bobyqa",
    global_evaluations: int | None = None,
    local_evaluations: int | None = None,
    xtol: float = 1e-6,
    ftol: float = 1e-9,
    seed: int = 0,
    restarts: int = 6,
    restart_tol: float = 1e-6,
    refine_below: float | None = None,
    global_fun: Callable[[np.ndarray], float] | None = None,
    local_stage: bool = True,
    initial_step: float | None = None,
    residual_fun: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, float, list[Stage]]:
    """Minimise ``fun`` over the unit cube from ``u0``; returns (u, cost, stages).

    ``global_fun``: the cost the global stage minimises, if not ``fun``
    itself (a softened version that makes the basin easier to find; the
    local stage and every reported cost use ``fun``).

    ``local_stage`` False: the global stage only (its best point and cost).

    ``initial_step``: the local stage's first trust region in unit-cube
    coordinates (default 0.05, a twentieth of the box; smaller to polish a
    point already near the optimum).

    ``refine_below``: skip the local stage when the global stage's best cost
    is not below it (a second search that found nothing better than a known
    optimum).

    Budgets default to max(60, 30 (n + 1)) evaluations for the global stage
    (with the softened objective, 60 for a 2-D half-space part finds the same
    optimum as 180 on the Monte Carlo captures) and 400 (n + 1) for the local
    one.
    """
    if global_algorithm not in GLOBAL_ALGORITHMS:
        raise ValueError(f"global algorithm must be one of {sorted(GLOBAL_ALGORITHMS)}, got {global_algorithm!r}")
    if local_algorithm not in LOCAL_ALGORITHMS:
        raise ValueError(f"local algorithm must be one of {sorted(LOCAL_ALGORITHMS)}, got {local_algorithm!r}")
    u0 = np.clip(np.asarray(u0, dtype=float), 0.0, 1.0)
    n = u0.size
    stages: list[Stage] = []
    if n == 0:
        f = float(fun(u0))
        return u0, f, [Stage("none", 1, f, True, "nothing to optimise (only the scale is free)")]
    g_evals = global_evaluations if global_evaluations is not None else max(60, 30 * (n + 1))
    l_evals = local_evaluations if local_evaluations is not None else 400 * (n + 1)
    start = u0
    best_f = math.inf
    gname = GLOBAL_ALGORITHMS[global_algorithm]
    if gname is not None and g_evals > 0:
        nlopt.srand(int(seed))
        opt = nlopt.opt(getattr(nlopt, gname), n)
        opt.set_lower_bounds(np.zeros(n))
        opt.set_upper_bounds(np.ones(n))
        tracked = _Tracked(fun if global_fun is None else global_fun)
        opt.set_min_objective(tracked)
        opt.set_maxeval(int(g_evals))
        if gname == "GN_MLSL_LDS":
            loc = nlopt.opt(nlopt.LN_BOBYQA, n)
            loc.set_xtol_rel(1e-3)
            loc.set_maxeval(40 * (n + 1))
            opt.set_local_optimizer(loc)
        code, text = _run(opt, tracked, u0)
        if tracked.best_x is not None:
            start = tracked.best_x
            best_f = tracked.best_f if global_fun is None else float(fun(start))
        # a global stage ends on its budget by design; that is not a failure
        stages.append(Stage(gname, tracked.n, best_f, True, text or "budget used (global search)"))
        if (refine_below is not None and not best_f < refine_below) or not local_stage:
            return np.asarray(start, dtype=float), float(best_f), stages
    lname = LOCAL_ALGORITHMS[local_algorithm]
    if lname == "LM":
        if residual_fun is None:
            raise ValueError("local algorithm 'lm' needs the residuals (residual_fun)")
        u, f, n_lm, converged, msg = levenberg_marquardt(residual_fun, start, max_evaluations=l_evals, xtol=xtol,
                                                        ftol=max(ftol, LM_FTOL))  # fmt: skip
        if math.isfinite(best_f) and best_f < f:
            u, f = start, best_f
        stages.append(Stage(lname, n_lm, f, converged, msg))
        return np.asarray(u, dtype=float), float(f), stages
    u, f = start, best_f
    total = 0
    converged, msg = False, ""
    for attempt in range(1 + restarts):
        opt = nlopt.opt(getattr(nlopt, lname), n)
        opt.set_lower_bounds(np.zeros(n))
        opt.set_upper_bounds(np.ones(n))
        tracked = _Tracked(fun)
        opt.set_min_objective(tracked)
        opt.set_maxeval(int(l_evals))
        opt.set_xtol_rel(xtol)
        opt.set_ftol_rel(ftol)
        # BOBYQA's first trust region: a twentieth of the box
        opt.set_initial_step(np.full(n, 0.05 if initial_step is None else float(initial_step)))
        code, text = _run(opt, tracked, u)
        total += tracked.n
        prev = f
        if tracked.best_x is not None and tracked.best_f <= f:
            u, f = tracked.best_x, tracked.best_f
        if code is None:
            converged, msg = True, text
        elif code in _CONVERGED:
            converged, msg = True, _CONVERGED[code]
        elif code in _STOPPED:
            converged, msg = False, f"{lname} {_STOPPED[code]} ({tracked.n} evaluations)"
            break
        else:
            converged, msg = False, text or f"{lname} returned nlopt code {code}"
            break
        # a trust-region method can stop early in a long curved valley: start it
        # again from where it stopped until a restart no longer helps
        if not (math.isfinite(prev) and prev - f > restart_tol * max(abs(f), 1.0)):
            break
    if attempt:
        msg += f" after {attempt} restart{'s' if attempt > 1 else ''}"
    stages.append(Stage(lname, total, f, converged, msg))
    return np.asarray(u, dtype=float), float(f), stages


#: Levenberg-Marquardt: forward-difference step in unit-cube coordinates, first damping, at most this many
#: rejected steps in a row
LM_STEP, LM_LAMBDA0, LM_MAX_REJECT = 1e-6, 1e-3, 12
#: a residual this large (or non-finite) means its point was refused: a step there is rejected, and a Jacobian
#: that needs it ends the stage (a layered Monte Carlo fit's pinned histories reach no further; fit/driver.py)
LM_REFUSED = 1e150
#: Levenberg-Marquardt stops on a step that lowers chi^2 by less than this, relative (2e-4 on a chi^2 of 200: far
#: below the change of 1 that moves a parameter by its error bar).  1e-4 stopped the demo's coated fit at chi^2
#: 4838 (a damped step's small gain says little of the distance to the optimum); 1e-6 reaches the basin
LM_FTOL = 1e-6


def levenberg_marquardt(residual_fun: Callable[[np.ndarray], np.ndarray], u0: np.ndarray, *,
                        max_evaluations: int = 1000, xtol: float = 1e-6,
                        ftol: float = 1e-9) -> tuple[np.ndarray, float, int, bool, str]:  # fmt: skip
    """Minimise sum r(u)^2 over the unit cube from u0 (see the module notes); returns (u, chi^2, evaluations,
    converged, message).

    Coordinates pinned at a bound by the gradient are held there (a projected
    step); converged when a step lowers chi^2 by less than ``ftol`` relative or
    moves no coordinate by more than ``xtol``.
    """
    n = int(np.asarray(u0).size)
    evals = [0]

    def res(u):
        evals[0] += 1
        r = np.asarray(residual_fun(u), float)
        return np.where(np.isfinite(r), r, LM_REFUSED)

    u = np.clip(np.asarray(u0, float), 0.0, 1.0)
    r = res(u)
    if np.any(np.abs(r) >= LM_REFUSED):
        return u, math.inf, evals[0], False, "lm: the start is a refused point (non-finite residuals)"
    f = float(r @ r)
    lam = LM_LAMBDA0
    while evals[0] + n + 1 <= max_evaluations:
        J = np.empty((r.size, n))
        for k in range(n):
            h = LM_STEP if u[k] + LM_STEP <= 1.0 else -LM_STEP
            up = u.copy()
            up[k] += h
            rp = res(up)
            if np.any(np.abs(rp) >= LM_REFUSED) and 0.0 <= u[k] - h <= 1.0:
                h = -h  # the residuals refused a point (outside the caller's trust region): the other side
                up[k] = u[k] + h
                rp = res(up)
            if np.any(np.abs(rp) >= LM_REFUSED):
                return u, f, evals[0], True, "converged (stopped at the edge of the model's trust region)"
            J[:, k] = (rp - r) / h
        g = J.T @ r
        A = J.T @ J
        # a coordinate at a bound whose gradient pushes it outwards stays there
        free = ~(((u <= 0.0) & (g > 0)) | ((u >= 1.0) & (g < 0)))
        if not np.any(free):
            return u, f, evals[0], True, "converged (every coordinate held at a bound)"
        Af = A[np.ix_(free, free)]
        D = np.diag(np.maximum(np.diag(Af), 1e-300))
        rejected = 0
        while True:
            try:
                d = np.zeros(n)
                d[free] = np.linalg.solve(Af + lam * D, -g[free])
            except np.linalg.LinAlgError:
                lam *= 4.0
                rejected += 1
                if rejected > LM_MAX_REJECT:
                    return u, f, evals[0], False, "lm: the normal equations are singular"
                continue
            if not np.all(np.isfinite(d)):
                lam *= 4.0
                rejected += 1
                if rejected > LM_MAX_REJECT:
                    return u, f, evals[0], False, "lm: the normal equations are singular"
                continue
            u_new = np.clip(u + d, 0.0, 1.0)
            step = float(np.max(np.abs(u_new - u)))
            if step <= xtol:
                return u, f, evals[0], True, "converged (parameter tolerance)"
            r_new = res(u_new)
            f_new = math.inf if np.any(np.abs(r_new) >= LM_REFUSED) else float(r_new @ r_new)
            if f_new < f:
                gain = (f - f_new) / max(f, 1e-300)
                u, r, f = u_new, r_new, f_new
                lam = max(lam / 3.0, 1e-12)
                if gain <= ftol:
                    return u, f, evals[0], True, "converged (cost tolerance)"
                break
            lam *= 4.0
            rejected += 1
            if rejected > LM_MAX_REJECT or evals[0] >= max_evaluations:
                return u, f, evals[0], True, "converged (no step lowers chi^2)"
    return u, f, evals[0], False, f"lm used its evaluation budget without converging ({evals[0]} evaluations)"
