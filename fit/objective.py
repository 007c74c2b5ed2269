"""The fit's objective: weighted least squares on log Q with the profile's error bars.

Units: Q in mm^-2 (per unit incident power, :class:`layerlux.acquire.RadialProfile`),
radii in mm.  Per-bin arrays are (3, n), channel first.

For every valid bin i of channel c the normalised residual is

    rho_ci = (ln(s_c M_ci(theta)) - ln Q_ci) / sigma_ci,    sigma_ci = stderr_ci / Q_ci,

the first-order standard error of ln Q; the cost is sum rho^2 (chi-square).
(The global stage searches a softened version: a 10% floor on sigma, see
:class:`Objective`, and the Cauchy loss sum ln(1 + rho^2),
:meth:`Objective.robust_cost`.)
Least squares on the logarithm weighs the faint tail and the bright core by
their relative errors, which is what the profile's decades of dynamic range
need, and makes an unknown factor s a plain offset.  That offset is therefore
not searched for: at any theta the best ln s is the weighted mean of
ln Q - ln M (per channel, or over all channels for one shared factor),
clipped to its bounds ("variable projection"; Golub & Pereyra, SIAM J. Numer.
Anal. 10, 413, 1973).  For an absolute profile s = 1.

Valid bins (:func:`select_bins`): finite, Q > 0, a standard error > 0, a
signal-to-noise ratio Q / stderr of at least ``min_snr`` (below it ln Q is
biased and its error far from Gaussian), at least one pixel, and inside the
optional radial window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from layerlux.acquire.radial import RadialProfile

from .forward import ForwardModel
from .params import Parameterisation

__all__ = ["select_bins", "Objective", "MIN_SNR", "GLOBAL_LOG_FLOOR"]

from .choices import MIN_SNR  # noqa: E402  (re-exported: the default lowest signal-to-noise ratio of a fitted bin)
#: relative error floor of the softened objective of the global stage (see Objective)
GLOBAL_LOG_FLOOR = 0.1
#: floor of the model before taking its log (a model that predicts no light at all)
_TINY = 1e-300


def select_bins(profile: RadialProfile, *, min_snr: float = MIN_SNR, r_min_mm: float | None = None,
                r_max_mm: float | None = None) -> np.ndarray:  # fmt: skip
    """Mask (3, n) of the bins that are fitted (see the module notes)."""
    if not (min_snr >= 0 and math.isfinite(min_snr)):
        raise ValueError(f"min_snr must be a number >= 0, got {min_snr!r}")
    v, e = np.asarray(profile.value, float), np.asarray(profile.stderr, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.isfinite(v) & np.isfinite(e) & (v > 0) & (e > 0) & (v >= min_snr * e)
    ok &= (np.asarray(profile.count) > 0)[None, :]
    r = np.asarray(profile.r_mm, float)
    if r_min_mm is not None:
        ok &= (r >= r_min_mm)[None, :]
    if r_max_mm is not None:
        ok &= (r <= r_max_mm)[None, :]
    return ok


@dataclass
class Objective:
    """chi^2(theta) of a parameterised stack against a profile's selected bins.

    Parameters
    ----------
    forward : ForwardModel
        Built on the profile's bins and beam.
    param : Parameterisation
    profile : RadialProfile
    mask : (3, n) bool
        The bins that count (:func:`select_bins`).
    channels : tuple of int
        Only these channels' residuals count (a part of a separable fit).
    log_floor : float
        Added in quadrature to every bin's sigma_ln (0: the profile's own
        error bars).  The global stage uses a floor of
        :data:`GLOBAL_LOG_FLOOR`: with error bars of 0.1% the basin is a
        razor-thin valley a global search can miss, and no diffusion model is
        better than about 10% anyway; the local stage and everything reported
        use the error bars alone.
    model_sigma : (3, n) float, optional
        The forward model's own noise per bin, in ln Q (a Monte Carlo model's),
        added in quadrature to the profile's.
    """

    forward: ForwardModel
    param: Parameterisation
    profile: RadialProfile
    mask: np.ndarray
    channels: tuple[int, ...] = (0, 1, 2)
    log_floor: float = 0.0
    model_sigma: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = np.asarray(self.profile.value, float)
        e = np.asarray(self.profile.stderr, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.log_q = np.where(self.mask, np.log(np.where(self.mask, v, 1.0)), 0.0)
            self.sigma = np.where(self.mask, np.hypot(e / np.where(self.mask, v, 1.0), self.log_floor), np.inf)
        if self.model_sigma is not None:
            self.sigma = np.where(self.mask, np.hypot(self.sigma, np.asarray(self.model_sigma, float)), np.inf)
        self.weight = np.where(self.mask, 1.0 / self.sigma**2, 0.0)
        sel = np.zeros(3, bool)
        sel[list(self.channels)] = True
        self._use = self.mask & sel[:, None]
        lo, hi = self.param.scale_bounds
        self._log_scale_bounds = (math.log(lo), math.log(hi))
        self.n_evaluations = 0

    @property
    def n_data(self) -> int:
        return int(self._use.sum())

    def model(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """(M (3, n) the absolute model of every bin, ln s (3,) the best log-scale)."""
        stack = self.param.stack(theta)
        # a part of a separable fit needs only its own channels (the others' rows are not used)
        M = self.forward.predict(stack, channels=self.channels if len(self.channels) < 3 else None)
        self.n_evaluations += 1
        return M, self.log_scale(M)

    def log_scale(self, M: np.ndarray) -> np.ndarray:
        mode = self.param.scale_mode
        if mode is None:
            return np.zeros(3)
        d = np.where(self._use, self.log_q - np.log(np.maximum(M, _TINY)), 0.0)
        w = np.where(self._use, self.weight, 0.0)
        lo, hi = self._log_scale_bounds
        if mode == "shared":
            sw = w.sum()
            s = float((w * d).sum() / sw) if sw > 0 else 0.0
            return np.full(3, min(max(s, lo), hi))
        sw = w.sum(axis=1)
        s = np.divide((w * d).sum(axis=1), sw, out=np.zeros(3), where=sw > 0)
        return np.clip(s, lo, hi)

    def residuals_from(self, M: np.ndarray, log_s: np.ndarray) -> np.ndarray:
        """rho (3, n): normalised residuals, 0 outside the bins that count."""
        lm = np.log(np.maximum(M, _TINY)) + log_s[:, None]
        return np.where(self._use, (lm - self.log_q) / np.where(self._use, self.sigma, 1.0), 0.0)

    def residuals(self, theta) -> np.ndarray:
        """rho of the counted bins, flattened (n_data,)."""
        M, ls = self.model(theta)
        return self.residuals_from(M, ls)[self._use]

    def cost(self, theta) -> float:
        """chi^2 = sum rho^2."""
        M, ls = self.model(theta)
        r = self.residuals_from(M, ls)
        c = float(np.sum(r * r))
        return c if math.isfinite(c) else 1e300

    def robust_cost(self, theta) -> float:
        """sum ln(1 + rho^2): the Cauchy loss, which a few wildly misfitted bins cannot dominate.

        For the global stage: near the beam, where diffusion fails, bins can be
        off by a factor of ten, and under chi^2 they pull a global search to a
        degenerate solution (tiny mean free path, no absorption) that fits
        them at the expense of everything else.
        """
        M, ls = self.model(theta)
        r = self.residuals_from(M, ls)
        c = float(np.sum(np.log1p(r * r)))
        return c if math.isfinite(c) else 1e300
