"""Zeroth-order Hankel transforms of radial profiles on a logarithmic grid.

Convention (the 2-D Fourier transform of a radial function, k the angular
spatial frequency in rad/mm, r in mm):

    forward   F(k) = 2 pi int_0^inf f(r) J0(k r) r dr
    inverse   f(r) = 1/(2 pi) int_0^inf F(k) J0(k r) k dk

A :class:`HankelPlan` is built once for a log-spaced radial grid
r_n = r_0 e^{alpha n}; its frequency grid is k_m = c / r_{N-1-m} (so that
k_m r_n = c e^{alpha (n + m - N + 1)}) with c from :func:`scipy.fft.fhtoffset`,
and it then transforms batches of profiles (any leading axes) both ways.

Methods
-------
``"qfht"`` (default)
    Siegman's quasi-fast Hankel transform (Opt. Lett. 1, 13, 1977; the seed
    paper's eq. 5-6): with x = ln r, k F(k) = int (r f)(x) j(x + y) dx is a
    cross-correlation evaluated by FFT.  Two refinements:

    * product integration instead of point sampling: r f(r) is interpolated
      linearly in x = ln r between the nodes and the kernel is integrated
      exactly against each node's hat function, using
      Ji0(x) = int_0^x J0 (scipy.special.itj0y0) on sub-cells.  Siegman's
      point-sampled kernel 2 pi alpha kappa J0(kappa) aliases as soon as k r is
      large enough for J0 to oscillate faster than the grid; the integrated
      kernel does not.  ``kernel="cell"`` (r f constant on each log cell,
      j_s = 2 pi [Ji0(kappa_s e^{alpha/2}) - Ji0(kappa_s e^{-alpha/2})]) and
      ``kernel="sampled"`` (Siegman's original) are kept for comparison; the
      linear rule lowers the error floor at large k by about 400x over the
      cell rule (measured on a Gaussian), which is what a forward-inverse
      round trip needs;
    * the lower-end correction of Sheng & Siegman (Phys. Rev. A 21, 599, 1980):
      the disc below the first node, where f is taken as f(r_0), adds
      2 pi f(r_0) r_lo J1(k r_lo) / k.

``"fftlog"``
    Hamilton's FFTLog (MNRAS 312, 257, 2000) through :func:`scipy.fft.fht`,
    which treats (r f) as periodic in ln r.

``benchmarks/hankel_accuracy.py`` measures both on analytic pairs and on a
forward-inverse round trip; QFHT is the default because it is the more
accurate of the two there (figures in that script's output and the README).

:func:`quadrature_transform` is the slow, direct-quadrature reference kept for
tests.
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import scipy.fft
import scipy.special

__all__ = ["HankelPlan", "log_grid", "quadrature_transform", "quadrature_nodes"]

METHODS = ("qfht", "fftlog")
KERNELS = ("linear", "cell", "sampled")


def log_grid(r_min: float, r_max: float, n: int) -> np.ndarray:
    """n radii spaced logarithmically from r_min to r_max (mm)."""
    if not (r_min > 0 and r_max > r_min and np.isfinite(r_max)):
        raise ValueError(f"log_grid needs 0 < r_min < r_max < inf, got r_min={r_min!r}, r_max={r_max!r}")
    if n < 8:
        raise ValueError(f"n must be >= 8, got {n}")
    return np.exp(np.linspace(np.log(r_min), np.log(r_max), n))


def _kappa(n: int, dln: float, log_c: float) -> np.ndarray:
    """log of kappa_s = k_m r_n for s = n + m = 0 .. 2n-2."""
    return log_c + dln * (np.arange(2 * n - 1) - (n - 1))


def _hat_integrals(log_kappa: np.ndarray, dln: float, lo: float, hi: float, sub: int = 16) -> np.ndarray:
    """2 pi int_{lo}^{hi} (1 - |u|/dln) J0(kappa e^u) kappa e^u du for each kappa.

    The hat weight is taken as constant on ``sub`` sub-cells per dln, each of
    which is integrated exactly (Ji0 differences), so there is no aliasing
    however fast J0 oscillates; the hat's own approximation error is
    O((dln/sub)^2).
    """
    m = max(1, int(round(sub * (hi - lo) / dln)))
    edges = np.linspace(lo, hi, m + 1)
    lam = 1.0 - np.abs(0.5 * (edges[1:] + edges[:-1])) / dln
    Ji = scipy.special.itj0y0(np.exp(log_kappa[:, None] + edges[None, :]).ravel())[0]
    Ji = Ji.reshape(log_kappa.size, m + 1)
    return 2.0 * np.pi * (np.diff(Ji, axis=1) @ lam)


@lru_cache(maxsize=32)
def _qfht_kernel(n: int, dln: float, log_c: float, kernel: str):
    """(rfft of the correlation kernel j_s zero-padded to 2n, left-half-hat
    kernel of node 0 or None, radius factor of the lower-end disc)."""
    log_kappa = _kappa(n, dln, log_c)
    left = None
    if kernel == "linear":
        j = _hat_integrals(log_kappa, dln, -dln, dln)
        # node 0 has only the right half of its hat: below r_0 the disc term
        # takes over (its left half is subtracted again in _qfht)
        left = _hat_integrals(log_kappa[:n], dln, -dln, 0.0)
        disc = 1.0
    elif kernel == "cell":
        hi = scipy.special.itj0y0(np.exp(log_kappa + 0.5 * dln))[0]
        lo = scipy.special.itj0y0(np.exp(log_kappa - 0.5 * dln))[0]
        j = 2.0 * np.pi * (hi - lo)
        disc = np.exp(-0.5 * dln)
    else:  # Siegman's point-sampled kernel 2 pi alpha kappa J0(kappa)
        kappa = np.exp(log_kappa)
        j = 2.0 * np.pi * dln * kappa * scipy.special.j0(kappa)
        disc = np.exp(-0.5 * dln)
    jp = np.zeros(2 * n)
    jp[: 2 * n - 1] = j
    out = np.fft.rfft(jp)
    out.setflags(write=False)
    if left is not None:
        left.setflags(write=False)
    return out, left, disc


class HankelPlan:
    """A reusable Hankel transform between a log radial grid and its k grid.

    Parameters
    ----------
    r_mm : (n,) float
        Strictly log-spaced radii, mm (see :func:`log_grid`).
    method : {"qfht", "fftlog"}
        See the module docstring.
    kernel : {"linear", "cell", "sampled"}
        QFHT product-integration rule: r f(r) linear between nodes in ln r
        (default), constant on each log cell, or Siegman's (1977) point-sampled
        kernel.

    Attributes
    ----------
    r_mm : (n,) float
    k : (n,) float
        Angular spatial frequencies, rad/mm.
    dln : float
        Logarithmic step alpha.
    """

    def __init__(self, r_mm, *, method: str = "qfht", kernel: str = "linear"):
        r = np.asarray(r_mm, dtype=float)
        if r.ndim != 1 or r.size < 8:
            raise ValueError(f"r_mm must be a 1-D grid of at least 8 radii, got shape {r.shape}")
        if not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError("r_mm must hold finite radii > 0 mm (a log grid cannot include r = 0)")
        steps = np.diff(np.log(r))
        dln = float(np.mean(steps))
        if not (dln > 0) or np.max(np.abs(steps - dln)) > 1e-6 * dln + 1e-12:
            raise ValueError("r_mm must be strictly increasing and logarithmically spaced (use log_grid)")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        if dln > 0.1:
            warnings.warn(
                f"log step {dln:.3f} is coarse; the transform is accurate to about dln^2 (use dln <= 0.05)",
                RuntimeWarning,
                stacklevel=2,
            )
        self.method = method
        self.kernel = kernel
        self.n = r.size
        self.dln = dln
        self.r_mm = r.copy()
        self.r_mm.setflags(write=False)
        # Offset with low ringing for FFTLog; used by both methods so that they
        # share one k grid and are interchangeable.
        self.offset = float(scipy.fft.fhtoffset(dln, mu=0.0, initial=0.0, bias=0.0))
        self.k = np.exp(self.offset) / r[::-1]
        self.k.setflags(write=False)
        if method == "qfht":
            # the key to 12 digits: grids with the same step made from different r_min agree to ~1e-16
            self._jhat, self._left, self._disc = _qfht_kernel(self.n, float(f"{dln:.12g}"), float(f"{self.offset:.12g}"),
                                                              kernel)  # fmt: skip

    def __repr__(self) -> str:
        return (
            f"HankelPlan(n={self.n}, r=[{self.r_mm[0]:.3g}, {self.r_mm[-1]:.3g}] mm, "
            f"dln={self.dln:.4f}, method={self.method!r})"
        )

    # -- core: T[v](y_m) = 2 pi int v(x) J0(x y) x dx on grid x -> grid y ----------
    def _qfht(self, x: np.ndarray, y: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = self.n
        vh = v * x  # x v(x): the function of ln x that is correlated with the kernel
        pad = np.zeros(v.shape[:-1] + (2 * n,))
        pad[..., :n] = vh
        g = np.fft.irfft(np.conj(np.fft.rfft(pad, axis=-1)) * self._jhat, n=2 * n, axis=-1)[..., :n]
        if self._left is not None:
            g = g - vh[..., :1] * self._left
        out = g / y
        # Sheng & Siegman lower-end correction: the disc below the first cell,
        # where v is taken as v(x_0).
        x_lo = x[0] * self._disc
        out = out + 2.0 * np.pi * v[..., :1] * x_lo * scipy.special.j1(y * x_lo) / y
        return out

    def forward(self, f) -> np.ndarray:
        """F(k) on ``self.k`` from f(r) on ``self.r_mm`` (last axis)."""
        f = self._check(f, "f")
        if self.method == "qfht":
            return self._qfht(self.r_mm, self.k, f)
        a = f * self.r_mm
        return 2.0 * np.pi * scipy.fft.fht(a, self.dln, 0.0, offset=self.offset) / self.k

    def inverse(self, F) -> np.ndarray:
        """f(r) on ``self.r_mm`` from F(k) on ``self.k`` (last axis)."""
        F = self._check(F, "F")
        if self.method == "qfht":
            return self._qfht(self.k, self.r_mm, F) / (2.0 * np.pi) ** 2
        A = F * self.k
        return scipy.fft.ifht(A, self.dln, 0.0, offset=self.offset) / (2.0 * np.pi * self.r_mm)

    def _check(self, v, name: str) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        if v.shape[-1:] != (self.n,):
            raise ValueError(f"{name} must have last axis of length {self.n} (the plan's grid), got shape {v.shape}")
        return v


# -- slow reference -------------------------------------------------------------------
def quadrature_nodes(x_max: float, *, x_min: float, max_step: float, order: int = 8):
    """Composite Gauss-Legendre nodes and weights on [0, x_max].

    Panels are geometric from ``x_min`` (one panel [0, x_min]) and never wider
    than ``max_step``, so that both a peak near zero and an oscillating kernel
    out to x_max are resolved.
    """
    edges = [0.0, x_min]
    while edges[-1] < x_max:
        edges.append(min(edges[-1] + min(edges[-1] * 0.25, max_step), x_max))
    edges = np.asarray(edges)
    t, w = np.polynomial.legendre.leggauss(order)
    a, b = edges[:-1, None], edges[1:, None]
    nodes = (0.5 * (b - a) * t + 0.5 * (b + a)).ravel()
    weights = (0.5 * (b - a) * w).ravel()
    return nodes, weights


def quadrature_transform(x_nodes, weights, values, y, *, chunk: int = 256) -> np.ndarray:
    """Direct quadrature 2 pi sum_i w_i v(x_i) J0(x_i y) x_i, for every y.

    ``values`` (..., n_nodes) on ``x_nodes``; returns (..., len(y)).  The
    inverse transform is this divided by (2 pi)^2 with the roles of r and k
    swapped.  O(n_nodes * len(y)): a reference, not a fast path.
    """
    x = np.asarray(x_nodes, dtype=float)
    v = np.asarray(values, dtype=float) * (2.0 * np.pi * np.asarray(weights) * x)
    y = np.asarray(y, dtype=float)
    out = np.empty(v.shape[:-1] + (y.size,))
    for s in range(0, y.size, chunk):
        J = scipy.special.j0(np.outer(x, y[s : s + chunk]))
        out[..., s : s + chunk] = v @ J
    return out
