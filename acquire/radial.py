"""Radial binning of a calibrated image round the incidence point, and `RadialProfile`.

Units: radii in mm on the sample plane, the profile in mm^-2 (per unit
incident power; see :mod:`layerlux.acquire.calibrate` for what it measures).
Per-bin colour arrays are (3, n), channel first, as in :mod:`layerlux.profiles`.

Bins.  Widths grow with radius, w(r) = clip(log_step * r, min_bin, max_bin)
(``min_bin``, ``max_bin`` in pixel pitches): one pixel wide at the centre,
log-spaced (constant w / r) in between, linear beyond, so that the steep core
is resolved and the faint tail averages many pixels.  Edges are whole
multiples of a quantum delta = min_bin / 4, so that one pass of
``np.bincount`` over fine bins of width delta, then a sum of fine bins into
the real ones (``np.add.reduceat``), gives every statistic.

Per bin and channel: the mean of the pixel values, the pixel count, the mean
radius of the pixels, and the standard error of the mean.  The standard error
comes from the scatter of the pixels about a straight line in r fitted within
the bin (the residual variance S_xx - S_xr^2 / S_rr over n - 2), so that the
profile's own slope across a wide bin is not mistaken for noise; it assumes
independent pixel noise (a demosaiced or compressed image correlates
neighbours, and then understates it).

Checks (warnings of :class:`layerlux.acquire.AcquireWarning`): isotropy,
by comparing 8 angular sectors (octants on the plane) of each bin with the
whole bin, and cut-off, by extrapolating the outermost bins' exponential
decay past the last radius and comparing that energy with the energy inside.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numba
import numpy as np

from layerlux.profiles.layer import ETA_RANGE, read_json_file, write_text_atomic

from .calibrate import PlaneMap

__all__ = ["PROFILE_FORMAT", "QUANTITY", "RELATIVE_NORMALISATION", "bin_edges", "Binned", "bin_image", "RadialProfile", "tail_fraction", "isotropy"]

PROFILE_FORMAT = "layerlux.profile/1"
#: what :attr:`RadialProfile.value` holds
QUANTITY = "pi_radiance_over_incident_power"
#: octants on the plane
SECTORS = 8
#: rows per chunk in :func:`bin_image` (bounds the temporaries to a few MB)
_CHUNK_ROWS = 128


def bin_edges(r_max_mm: float, pitch_mm: float, *, min_bin_px: float = 1.0, max_bin_px: float = 4.0, log_step: float = 0.08) -> tuple[np.ndarray, float]:
    """Bin edges (n + 1,) in mm from 0 to >= r_max_mm, and the quantum delta (mm).

    Widths w(r) = clip(log_step * r, min_bin_px * pitch, max_bin_px * pitch)
    (the central disc 1.5 min_bin_px wide), every edge rounded to a whole multiple of delta = min_bin_px * pitch / 4.
    """
    if not (r_max_mm > 0 and pitch_mm > 0):
        raise ValueError(f"r_max_mm and pitch_mm must be > 0 mm, got {r_max_mm}, {pitch_mm}")
    delta = min_bin_px * pitch_mm / 4.0
    lo, hi = 4, max(4, int(round(max_bin_px * pitch_mm / delta)))  # widths in quanta
    # the central disc is 1.5 bins wide, so that it holds ~7 pixels: enough for a variance
    edges = [0, 6]
    while edges[-1] * delta < r_max_mm:
        e = edges[-1]
        edges.append(e + int(min(max(round(log_step * e), lo), hi)))
    return np.asarray(edges, dtype=np.float64) * delta, delta


@dataclass(frozen=True)
class Binned:
    """Per-bin statistics of one image (already in its final units).

    Attributes
    ----------
    r_lo_mm, r_hi_mm, r_mm : (n,) float
        Bin edges and the mean radius of the pixels in each bin, mm.
    count : (n,) int
        Valid pixels per bin.
    clipped : (n,) int
        Invalid (clipped) pixels per bin.
    coverage : (n,) float
        Valid pixels' plane area over the annulus area (1 for a full annulus).
    mean, stderr : (3, n) float
    sector_count : (n, 8) int
    sector_mean : (3, n, 8) float
    """

    r_lo_mm: np.ndarray
    r_hi_mm: np.ndarray
    r_mm: np.ndarray
    count: np.ndarray
    clipped: np.ndarray
    coverage: np.ndarray
    mean: np.ndarray
    stderr: np.ndarray
    sector_count: np.ndarray
    sector_mean: np.ndarray

    def select(self, keep: np.ndarray) -> "Binned":
        return Binned(
            self.r_lo_mm[keep], self.r_hi_mm[keep], self.r_mm[keep], self.count[keep], self.clipped[keep], self.coverage[keep],
            self.mean[:, keep], self.stderr[:, keep], self.sector_count[keep], self.sector_mean[:, keep],
        )  # fmt: skip


def bin_image(
    rate: np.ndarray,
    valid: np.ndarray,
    plane: PlaneMap,
    centre_px: tuple[float, float],
    edges_mm: np.ndarray,
    delta_mm: float,
    *,
    scale: np.ndarray | float = 1.0,
    fast: bool = True,
) -> Binned:
    """Bin an image (H, W, 3) round ``centre_px`` into the bins ``edges_mm``.

    Invalid (clipped) pixels are left out.  ``scale`` (3,) multiplies the
    values (the radiometric calibration) after the sums.  Bins with no pixel
    have count 0 and mean NaN.  ``fast``: one pass of a numba kernel (24
    megapixels in well under a second, benchmarks/bench_acquire.py); False:
    the numpy reference (blocks of rows, bincount), which gives the same sums.
    """
    h, w, nc = rate.shape
    if nc != 3 or valid.shape != (h, w):
        raise ValueError(f"rate must be (H, W, 3) with valid (H, W), got {rate.shape} and {valid.shape}")
    edges_q = np.rint(np.asarray(edges_mm) / delta_mm).astype(np.int64)
    n_fine = int(edges_q[-1])
    S = SECTORS
    Xc, Yc = (float(v) for v in plane.to_plane(centre_px[0], centre_px[1]))
    Hm = np.ascontiguousarray(plane.H, dtype=np.float64)
    inv_delta = 1.0 / delta_mm
    rate = np.ascontiguousarray(rate, dtype=np.float32)
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    # the last slot of each sum takes pixels that are out of range or invalid
    sums = (_sums_kernel if fast else _sums_numpy)(rate, valid, Hm, Xc, Yc, inv_delta, n_fine)
    cnt, sr, srr, sx, sxx, sxr, n_bad = sums
    b = _reduce(edges_q, delta_mm, S, cnt[:-1], sr[:-1], srr[:-1], sx[:, :-1], sxx[:, :-1], sxr[:, :-1],
                plane, centre_px, np.broadcast_to(np.asarray(scale, float), (3,)))  # fmt: skip
    clipped = np.add.reduceat(n_bad[:-1], edges_q[:-1]).astype(np.int64)
    return Binned(b.r_lo_mm, b.r_hi_mm, b.r_mm, b.count, clipped, b.coverage, b.mean, b.stderr, b.sector_count, b.sector_mean)


def _sums_numpy(rate, valid, Hm, Xc, Yc, inv_delta, n_fine):
    """The sums per (fine bin, sector) in numpy, blocks of rows: the readable reference for the kernel."""
    h, w, _ = rate.shape
    S = SECTORS
    n_slots = n_fine * S + 1
    cnt = np.zeros(n_slots)
    n_bad = np.zeros(n_fine + 1)
    sr = np.zeros(n_slots)
    srr = np.zeros(n_slots)
    sx = np.zeros((3, n_slots))
    sxx = np.zeros((3, n_slots))
    sxr = np.zeros((3, n_slots))
    xs = np.arange(w, dtype=np.float64)
    # X = (h00 x + h01 y + h02) / (h20 x + h21 y + h22): per row, the x-parts are shared
    ax, bx, cx = Hm[0, 0] * xs, Hm[1, 0] * xs, Hm[2, 0] * xs
    for y0 in range(0, h, _CHUNK_ROWS):
        y1 = min(h, y0 + _CHUNK_ROWS)
        ys = np.arange(y0, y1, dtype=np.float64)[:, None]
        wd = cx[None, :] + (Hm[2, 1] * ys + Hm[2, 2])
        dX = (ax[None, :] + (Hm[0, 1] * ys + Hm[0, 2])) / wd - Xc
        dY = (bx[None, :] + (Hm[1, 1] * ys + Hm[1, 2])) / wd - Yc
        r = np.hypot(dX, dY)
        fine = (r * inv_delta).astype(np.int64)
        sector = (dX < 0) * 4 + (dY < 0) * 2 + (np.abs(dX) < np.abs(dY))
        idx = fine * S + sector
        out = fine >= n_fine
        invalid = ~valid[y0:y1]
        if invalid.any():
            n_bad += np.bincount(np.where(out | ~invalid, n_fine, fine).ravel(), minlength=n_fine + 1)
        idx[out | invalid] = n_slots - 1
        idx = idx.ravel()
        rr = r.ravel()
        cnt += np.bincount(idx, minlength=n_slots)
        sr += np.bincount(idx, rr, minlength=n_slots)
        srr += np.bincount(idx, rr * rr, minlength=n_slots)
        for c in range(3):
            x = rate[y0:y1, :, c].astype(np.float64).ravel()
            sx[c] += np.bincount(idx, x, minlength=n_slots)
            sxx[c] += np.bincount(idx, x * x, minlength=n_slots)
            sxr[c] += np.bincount(idx, x * rr, minlength=n_slots)
    return cnt, sr, srr, sx, sxx, sxr, n_bad


@numba.njit(cache=True)
def _sums_kernel(rate, valid, Hm, Xc, Yc, inv_delta, n_fine):
    """The same sums in one pass over the pixels (numba), for speed; see :func:`_sums_numpy`."""
    h, w, _ = rate.shape
    S = 8
    n_slots = n_fine * S + 1
    cnt = np.zeros(n_slots)
    sr = np.zeros(n_slots)
    srr = np.zeros(n_slots)
    sx = np.zeros((3, n_slots))
    sxx = np.zeros((3, n_slots))
    sxr = np.zeros((3, n_slots))
    n_bad = np.zeros(n_fine + 1)
    for y in range(h):
        for x in range(w):
            wd = Hm[2, 0] * x + Hm[2, 1] * y + Hm[2, 2]
            dX = (Hm[0, 0] * x + Hm[0, 1] * y + Hm[0, 2]) / wd - Xc
            dY = (Hm[1, 0] * x + Hm[1, 1] * y + Hm[1, 2]) / wd - Yc
            r = math.sqrt(dX * dX + dY * dY)
            fine = int(r * inv_delta)
            if fine >= n_fine:
                continue
            if not valid[y, x]:
                n_bad[fine] += 1.0
                continue
            sector = (4 if dX < 0 else 0) + (2 if dY < 0 else 0) + (1 if abs(dX) < abs(dY) else 0)
            k = fine * S + sector
            cnt[k] += 1.0
            sr[k] += r
            srr[k] += r * r
            for c in range(3):
                v = float(rate[y, x, c])
                sx[c, k] += v
                sxx[c, k] += v * v
                sxr[c, k] += v * r
    return cnt, sr, srr, sx, sxx, sxr, n_bad


def _reduce(edges_q, delta, S, cnt, sr, srr, sx, sxx, sxr, plane, centre_px, scale) -> Binned:
    n_fine = int(edges_q[-1])
    starts = edges_q[:-1]

    def per_sector(a):  # (..., n_fine * S) -> (..., n_bins, S)
        a = a.reshape(a.shape[:-1] + (n_fine, S))
        return np.add.reduceat(a, starts, axis=-2)

    n_s = per_sector(cnt)
    sx_s = per_sector(sx)
    n = n_s.sum(-1)
    r1, r2 = per_sector(sr).sum(-1), per_sector(srr).sum(-1)
    x1, x2, xr = sx_s.sum(-1), per_sector(sxx).sum(-1), per_sector(sxr).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = x1 / n
        r_mean = r1 / n
        s_rr = r2 - r1 * r1 / n
        s_xx = x2 - x1 * x1 / n
        s_xr = xr - x1 * r1 / n
        lin = np.where(s_rr > 0, s_xx - s_xr**2 / np.where(s_rr > 0, s_rr, 1.0), s_xx)
        dof = np.where((n >= 3) & (s_rr > 0), n - 2, n - 1)
        var = np.maximum(np.where(n >= 3, lin, s_xx), 0.0) / np.maximum(dof, 1)
        stderr = np.sqrt(var / n)
        sector_mean = sx_s / n_s
    r_lo, r_hi = edges_q[:-1] * delta, edges_q[1:] * delta
    area_px = float(plane.area_mm2(*centre_px))
    coverage = n * area_px / (math.pi * (r_hi**2 - r_lo**2))
    mid = 0.5 * (r_lo + r_hi)
    r_mean = np.where(n > 0, r_mean, mid)
    sc = scale[:, None]
    return Binned(r_lo, r_hi, r_mean, n.astype(np.int64), np.zeros(len(n), np.int64), coverage, mean * sc, stderr * sc,
                  n_s.astype(np.int64), sector_mean * sc[..., None])  # fmt: skip


def isotropy(b: Binned, *, min_snr: float = 20.0) -> dict:
    """Compare each octant with the whole bin over the bins measured to SNR >= ``min_snr``.

    Returns {"sectors": 8, "deviation": (3, 8) weighted mean of
    sector/bin - 1, "z": (3, 8) the same in standard errors, "max_deviation",
    "max_z", "n_bins"}.  A uniform spot gives deviations of order its noise.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = (b.sector_count >= 5).all(axis=1)[None, :] & (b.mean > min_snr * b.stderr)
        ratio = b.sector_mean / b.mean[..., None] - 1.0
        # the sector's share of the bin's scatter: stderr * sqrt(n / n_s), relative
        sig = (b.stderr / b.mean)[..., None] * np.sqrt(b.count[:, None] / np.maximum(b.sector_count, 1))[None]
        wgt = np.where(ok[..., None], 1.0 / sig**2, 0.0)
        wgt = np.where(np.isfinite(wgt), wgt, 0.0)
        tot = wgt.sum(axis=1)
        dev = np.where(tot > 0, (wgt * np.nan_to_num(ratio)).sum(axis=1) / np.where(tot > 0, tot, 1.0), 0.0)
        z = np.where(tot > 0, dev * np.sqrt(tot), 0.0)
    return {
        "sectors": SECTORS,
        "deviation": dev.tolist(),
        "z": z.tolist(),
        "max_deviation": float(np.max(np.abs(dev))),
        "max_z": float(np.max(np.abs(z))),
        "n_bins": int(ok.any(axis=0).sum()),
    }


def tail_fraction(r_lo, r_hi, value, stderr, *, n_tail: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Energy beyond the last bin over the energy inside, per channel, from an exponential tail.

    The tail is extrapolated only from a run of ``n_tail`` consecutive bins
    with Q > 2 stderr that reaches into the outermost ``n_tail`` bins: the
    profile is still measured at the edge of the field.  A weighted straight
    line of ln Q against r over that run gives Q ~ exp(-kappa r), and the
    energy beyond r_end is 2 pi Q(r_end) (r_end / kappa + 1 / kappa^2).

    Returns (fraction (3,), kappa (3,) mm^-1).  fraction is 0 where the
    profile sinks into the noise before the edge (nothing measurable is cut
    off; a lone noisy bin near the edge is not a tail), and NaN (unknown)
    where the run does not decay significantly (kappa less than two of its
    standard errors above 0): no extrapolation can say how much lies beyond.
    """
    r_c = 0.5 * (r_lo + r_hi)
    inside = np.sum(value * np.pi * (r_hi**2 - r_lo**2), axis=1)
    frac = np.zeros(3)
    kappa = np.zeros(3)
    n = len(r_c)
    r_end = float(r_hi[-1]) if n else 0.0
    for c in range(3):
        sig = value[c] > 2.0 * stderr[c]
        # the outermost run of n_tail significant bins in a row
        run_end = None
        count = 0
        for i in range(n):
            count = count + 1 if sig[i] else 0
            if count >= n_tail:
                run_end = i
        if run_end is None or run_end < n - n_tail:
            continue  # the profile is lost in the noise before the edge: nothing significant is cut off
        idx = np.arange(run_end - n_tail + 1, run_end + 1)
        y = np.log(value[c, idx])
        sw = value[c, idx] / stderr[c, idx]  # 1 / sigma of ln Q
        A = np.vstack([np.ones(len(idx)), r_c[idx]]).T * sw[:, None]
        coef, *_ = np.linalg.lstsq(A, y * sw, rcond=None)
        cov = np.linalg.pinv(A.T @ A)
        k, k_err = -coef[1], math.sqrt(max(cov[1, 1], 0.0))
        kappa[c] = k
        if not k > 2.0 * k_err:
            frac[c] = math.nan  # no significant decay: the light beyond cannot be estimated
            continue
        q_end = math.exp(coef[0] - k * r_end)
        frac[c] = 2.0 * math.pi * q_end * (r_end / k + 1.0 / k**2) / max(inside[c], 1e-300)
    return frac, kappa


# -- the profile, between acquire and fit -------------------------------------------------------------
#: how a relative profile (no white reference) is normalised; also written into its JSON units
RELATIVE_NORMALISATION = (
    "the camera signal (DN/s, flat-fielded) divided by one factor common to all bins and channels, "
    "chosen so that the mean over R, G, B of sum(value * annulus area) over the bins (total_in_range) is 1"
)


def _nan_to_none(v):
    if isinstance(v, list):
        return [_nan_to_none(x) for x in v]
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _ro(a, dtype=float, name: str = "array") -> np.ndarray:
    # C order always: a profile measured in memory and the same profile read back from its JSON
    # must be the same arrays, or sums over them round differently and a multi-modal fit can
    # land in another minimum (seen on the coated sample: Fortran-ordered arrays from the binning)
    try:
        raw = np.asarray(a)
        if raw.dtype.kind not in "iufb" and not (raw.dtype == object and raw.size == 0):
            raw = np.asarray(a, dtype=float)  # None (unknown) as NaN; strings refused here
        if raw.dtype.kind == "b" or raw.dtype.kind not in "iuf":
            raise TypeError
        arr = np.array(raw, dtype=dtype, order="C")
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be an array of numbers") from None
    arr.setflags(write=False)
    return arr


def _scalar(value, name: str, *, lo: float, hi: float = math.inf, nan_ok: bool = False) -> float:
    """A number field of a profile, in [lo, hi] (NaN allowed where it means "unknown")."""
    try:
        if isinstance(value, (bool, str, bytes)) or np.ndim(value) != 0:
            raise TypeError
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a number, got {str(value)[:40]!r}") from None
    if math.isnan(x) and nan_ok:
        return x
    if not (lo <= x <= hi):
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {x:g}")
    return x


@dataclass(frozen=True, eq=False)
class RadialProfile:
    """A measured radial profile with its error bars, calibration and provenance.

    What is stored.  ``value`` is Q(r) = pi L(r) / P_incident in mm^-2: the
    radiance L towards the camera (at ``view_angle_deg`` from the normal)
    averaged over each annulus, per unit beam power incident on the sample,
    times pi.  It equals the diffuse reflectance profile R_d(r) only for a
    Lambertian exitance; a model of the measurement is the model's radiance in
    that direction times pi, convolved with the beam (``beam``).  The
    calibration equation is in :mod:`layerlux.acquire.calibrate`.

    Absolute or relative.  With a white reference (``absolute`` True) Q is
    calibrated.  Without one (``absolute`` False) ``value`` is Q up to one
    unknown factor, common to all bins and channels: the camera's signal
    (DN/s, flat-fielded) normalised so that the mean over R, G, B of
    ``total_in_range`` (sum of value * annulus area over the bins) is 1
    (:data:`RELATIVE_NORMALISATION`).  The channels keep the camera's own
    colour balance; there is then no beam profile (``beam`` empty: a point
    beam to the fit) and ``beam_radius_mm`` is NaN (null in the JSON).

    Attributes
    ----------
    r_mm : (n,) float
        Mean radius of the pixels in each bin, mm.
    r_lo_mm, r_hi_mm : (n,) float
        Bin edges, mm.  Bins may be missing (a clipped core), so edges are
        stored per bin.
    value, stderr : (3, n) float
        Q(r) and its standard error, mm^-2.
    count : (n,) int
        Pixels averaged per bin.
    coverage : (n,) float
        Fraction of each annulus inside the frame and unclipped.
    beam_r_mm : (m,) float
    beam, beam_stderr : (3, m) float
        The beam's irradiance profile from the white reference, normalised to
        unit power (2 pi int r beam dr = 1), mm^-2.
    beam_radius_mm : (3,) float
        1/e^2 radius of the Gaussian with the beam's second moment, mm.
    view_angle_deg, incidence_angle_deg : float
    pixel_pitch_mm : float
        Plane pitch at the incidence point, mm.
    centre_px : (2,) float
        Incidence point (x, y), pixels.
    scale : (3,) float
        Calibration factor, mm^-2 per camera unit (DN/s).
    scale_rel_stderr : float
        Relative standard error of the calibration common to all bins (from
        the board fit: a pitch error p scales areas, hence Q, by 2p).  Not in
        ``stderr``, which is the per-bin statistical error.
    tail_fraction : (3,) float
        Extrapolated energy beyond the last bin over the energy inside
        (:func:`tail_fraction`): 0 where the profile ends in the noise inside
        the field, NaN (null in JSON) where it cannot be extrapolated.
    isotropy : dict
        See :func:`isotropy`.
    warnings : tuple of str
        Every warning raised while measuring.
    provenance : dict
        Capture name and files, board fit, synthetic ground truth if any.
    quantity : str
        Always "pi_radiance_over_incident_power".
    absolute : bool
        True when a white reference calibrated ``value`` (mm^-2 per unit
        incident power), False for a relative profile (see above).  Left
        None on construction it is inferred: True if the provenance records
        white-reference files, else False (a provenance without a
        ``white_files`` record: True if ``scale`` is finite).
    sample_eta : float or None
        The sample's refractive index from the capture, for the fit; None
        when the capture does not give it.
    """

    r_mm: np.ndarray
    r_lo_mm: np.ndarray
    r_hi_mm: np.ndarray
    value: np.ndarray
    stderr: np.ndarray
    count: np.ndarray
    coverage: np.ndarray
    beam_r_mm: np.ndarray
    beam: np.ndarray
    beam_stderr: np.ndarray
    beam_radius_mm: np.ndarray
    view_angle_deg: float = 0.0
    incidence_angle_deg: float = 0.0
    pixel_pitch_mm: float = float("nan")
    centre_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    scale: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    scale_rel_stderr: float = 0.0
    tail_fraction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    isotropy: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    provenance: dict = field(default_factory=dict)
    quantity: str = QUANTITY
    absolute: bool | None = None
    sample_eta: float | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.r_mm).shape
        if len(n) != 1 or n[0] < 1:
            raise ValueError(f"r_mm must be a non-empty 1-D array, got shape {n}")
        for name in ("r_mm", "r_lo_mm", "r_hi_mm", "coverage"):
            a = _ro(getattr(self, name), name=name)
            if a.shape != n or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite with shape {n}, got {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.r_lo_mm < 0) or np.any(self.r_hi_mm <= self.r_lo_mm) or np.any(np.diff(self.r_lo_mm) <= 0):
            raise ValueError("bins must have 0 <= r_lo_mm < r_hi_mm, increasing")
        outside = np.flatnonzero((self.r_mm < self.r_lo_mm) | (self.r_mm > self.r_hi_mm))
        if outside.size:
            i = int(outside[0])
            raise ValueError(f"r_mm must lie in its bin [r_lo_mm, r_hi_mm] (increasing with the bins): bin {i} has "
                             f"r_mm {self.r_mm[i]:g} outside [{self.r_lo_mm[i]:g}, {self.r_hi_mm[i]:g}]")  # fmt: skip
        if np.any(self.coverage < 0) or np.any(self.coverage > 1):
            raise ValueError("coverage must be a fraction in [0, 1] per bin")
        for name in ("value", "stderr"):
            a = _ro(getattr(self, name), name=name)
            if a.shape != (3,) + n or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite with shape (3, {n[0]}), got {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.stderr < 0):
            raise ValueError("stderr must be >= 0")
        c_float = _ro(self.count, float, name="count")
        if c_float.shape != n:
            raise ValueError(f"count must have shape {n}, got {c_float.shape}")
        if not np.all(np.isfinite(c_float)) or np.any(c_float < 0) or np.any(c_float != np.round(c_float)) \
                or np.any(c_float > 2**62):
            raise ValueError("count must hold whole numbers of pixels >= 0")
        c = _ro(c_float, np.int64, name="count")
        object.__setattr__(self, "count", c)
        m = np.asarray(self.beam_r_mm).shape
        object.__setattr__(self, "beam_r_mm", _ro(self.beam_r_mm, name="beam_r_mm"))
        for name in ("beam", "beam_stderr"):
            a = _ro(getattr(self, name), name=name)
            if a.shape != (3,) + m:
                raise ValueError(f"{name} must have shape (3, {m[0] if m else 0}), got {a.shape}")
            object.__setattr__(self, name, a)
        for name, shp in (("beam_radius_mm", (3,)), ("centre_px", (2,)), ("scale", (3,)), ("tail_fraction", (3,))):
            a = _ro(getattr(self, name), name=name)
            if a.shape != shp:
                raise ValueError(f"{name} must have shape {shp}, got {a.shape}")
            object.__setattr__(self, name, a)
        if self.quantity != QUANTITY:
            raise ValueError(f"quantity must be {QUANTITY!r}, got {self.quantity!r}")
        for name in ("view_angle_deg", "incidence_angle_deg"):
            object.__setattr__(self, name, _scalar(getattr(self, name), name, lo=0.0, hi=89.999))
        pitch = _scalar(self.pixel_pitch_mm, "pixel_pitch_mm", lo=1e-12, nan_ok=True)
        object.__setattr__(self, "pixel_pitch_mm", pitch)
        object.__setattr__(self, "scale_rel_stderr", _scalar(self.scale_rel_stderr, "scale_rel_stderr", lo=0.0, nan_ok=True))
        if isinstance(self.warnings, (str, bytes)) or not all(isinstance(w, str) for w in self.warnings):
            raise ValueError("warnings must be a list of strings")
        object.__setattr__(self, "warnings", tuple(self.warnings))
        if self.absolute is None:
            prov = self.provenance if isinstance(self.provenance, dict) else {}
            if "white_files" in prov:
                flag = prov["white_files"] is not None
            else:
                flag = bool(np.all(np.isfinite(self.scale)))
            object.__setattr__(self, "absolute", flag)
        elif not isinstance(self.absolute, (bool, np.bool_)):
            raise ValueError(f"absolute must be true or false, got {self.absolute!r}")
        object.__setattr__(self, "absolute", bool(self.absolute))
        if self.sample_eta is not None:
            object.__setattr__(self, "sample_eta", _scalar(self.sample_eta, "sample_eta", lo=ETA_RANGE[0], hi=ETA_RANGE[1]))

    @property
    def n_bins(self) -> int:
        return int(self.r_mm.shape[0])

    @property
    def annulus_area_mm2(self) -> np.ndarray:
        return np.pi * (self.r_hi_mm**2 - self.r_lo_mm**2)

    @property
    def total_in_range(self) -> np.ndarray:
        """sum Q * annulus area over the bins, (3,): the Lambertian-equivalent reflectance inside r_max."""
        return np.sum(self.value * self.annulus_area_mm2, axis=1)

    # -- serialisation -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON form; NaN entries of arrays (a relative profile's beam radius) become null."""
        d: dict[str, Any] = {"format": PROFILE_FORMAT, "quantity": self.quantity}
        if self.absolute:
            d["units"] = {
                "r": "mm on the sample plane",
                "value": "mm^-2: pi * radiance towards the camera / beam power incident on the sample",
                "beam": "mm^-2: beam irradiance / beam power",
                "scale": "mm^-2 per (DN/s)",
            }
        else:
            d["units"] = {
                "r": "mm on the sample plane",
                "value": f"relative (no white reference), mm^-2 up to an unknown factor: {RELATIVE_NORMALISATION}",
                "beam": "none (no white reference)",
                "scale": "mm^-2 per (DN/s): the normalisation factor, 1 / (mean over R, G, B of sum_bins S * annulus area)",
            }
        for f in fields(self):
            if f.name == "quantity":
                continue
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v = _nan_to_none(v.tolist()) if v.dtype.kind == "f" else v.tolist()
            elif isinstance(v, float) and math.isnan(v):
                v = None  # unknown scalars (a pitch or an angle never measured)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d

    @classmethod
    def from_dict(cls, d: Any) -> "RadialProfile":
        if not isinstance(d, dict):
            raise ValueError(f"profile must be a JSON object, got {type(d).__name__}")
        if d.get("format") != PROFILE_FORMAT:
            raise ValueError(f"format must be {PROFILE_FORMAT!r}, got {d.get('format')!r}")
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names - {"format", "units"}
        if unknown:
            raise ValueError(f"profile has unknown field(s) {sorted(unknown)}")
        required = ("r_mm", "r_lo_mm", "r_hi_mm", "value", "stderr", "count", "coverage", "beam_r_mm", "beam", "beam_stderr", "beam_radius_mm")
        for req in required:
            if req not in d:
                raise ValueError(f"profile.{req} is missing")
        kw = {k: v for k, v in d.items() if k in names}
        # unknown values are written as null: back to NaN (sample_eta keeps None: "not given")
        for k in ("beam_radius_mm", "centre_px", "scale", "tail_fraction"):
            if k in kw and isinstance(kw[k], list):
                kw[k] = [np.nan if x is None else x for x in kw[k]]
        for k in ("pixel_pitch_mm", "view_angle_deg", "incidence_angle_deg", "scale_rel_stderr"):
            if k in kw and kw[k] is None:
                kw[k] = float("nan")
        if "absolute" in kw and not isinstance(kw["absolute"], bool):
            raise ValueError(f"profile.absolute must be true or false, got {kw['absolute']!r}")
        for k in ("isotropy", "provenance"):
            if k in kw and not isinstance(kw[k], dict):
                raise ValueError(f"profile.{k} must be a JSON object")
        try:
            return cls(**kw)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"profile: {exc}") from None

    def to_json(self, path: str | os.PathLike | None = None) -> str:
        """Serialise (one top-level key per line); with ``path``, write atomically."""
        items = [f"{json.dumps(k)}: {json.dumps(v, allow_nan=False)}" for k, v in self.to_dict().items()]
        text = "{\n" + ",\n".join(items) + "\n}\n"
        if path is not None:
            write_text_atomic(path, text)
        return text

    @classmethod
    def from_json(cls, source: str | os.PathLike) -> "RadialProfile":
        path = Path(source)
        d = read_json_file(path, f"profile file {path}")
        try:
            return cls.from_dict(d)
        except ValueError as exc:
            raise ValueError(f"profile file {path}: {exc}") from None
