"""The acquire stage end to end: a :class:`Capture` in, a :class:`RadialProfile` out.

Units: mm on the sample plane, the profile in mm^-2 per unit incident power
(Q = pi L / P; the calibration equation is in :mod:`layerlux.acquire.calibrate`).

Steps, in order (each a pure function of its own module):

1. linearise the sample, the white reference and the flat field (each frame
   less its dark frame when the capture has one; merging brackets; an 8-bit
   camera's response is recovered from the sample bracket when
   ``camera.response`` is "debevec") -- :mod:`~layerlux.acquire.hdr`;
2. divide by the flat field (any normalisation: it cancels in Q);
3. detect the ChArUco board and fit the pixel -> plane homography, or take
   the capture's ``pixel_pitch_mm`` as a pure scale --
   :mod:`~layerlux.acquire.calibrate`;
4. find the incidence point in the sample and the beam centre in the white
   reference -- :mod:`~layerlux.acquire.centre`;
5. integrate the white reference round the beam for the calibration factor,
   and bin it into the beam profile;
6. bin the sample round its centre -- :mod:`~layerlux.acquire.radial` -- and
   check isotropy and cut-off.

Without a white reference steps 4 (its half) and 5 are skipped and the
profile is relative (``absolute`` False): the binned signal S (DN/s) is
divided by N = mean over R, G, B of sum_i S_i * pi (r_hi,i^2 - r_lo,i^2) over
the kept bins, so that the mean ``total_in_range`` is 1 (dimensionless; see
:data:`~layerlux.acquire.radial.RELATIVE_NORMALISATION`).  One factor for
all channels keeps the camera's colour balance; the bins' relative errors
are unchanged; N depends on the measured range (``r_max_mm``, dropped
bins), so two relative profiles compare only up to a factor.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from layerlux import __version__

from . import hdr
from .calibrate import AcquireWarning, PlaneMap, pitch_map, plane_map, white_scale
from .capture import Capture
from .centre import find_centre
from .radial import RELATIVE_NORMALISATION, RadialProfile, bin_edges, bin_image, isotropy, tail_fraction

__all__ = ["measure", "measure_with_image", "Measurement", "Progress"]

Progress = Callable[[float], Any]

#: flat-field values below this fraction of its median mark a pixel invalid
_FLAT_MIN = 0.05
#: fewest pixels in a bin for its variance to mean anything
_MIN_COUNT = 5
#: a bin may hold this fraction of clipped pixels (isolated hot pixels) and still be used
_CLIP_TOLERANCE = 0.005
#: warn when the extrapolated energy beyond the last bin exceeds this fraction
_TAIL_WARN = 0.01
#: warn when a sector differs from its bins by more than this (and by > _ISO_Z sigma)
_ISO_DEV, _ISO_Z = 0.05, 5.0
#: the white reference is integrated out to this many times its 99 % energy radius
_WHITE_R99 = 3.0


def _white_background(wb, r_in: float) -> np.ndarray:
    """(3,) the white reference's level far from the beam, DN/s: the count-weighted mean of its bins
    beyond 70 % of the frame radius where that differs from zero by more than 5 of its standard
    errors (a beam's own light is gone long before: its 99 % radius is a fraction of a mm); else 0."""
    outer = (wb.r_lo_mm >= 0.7 * r_in) & (wb.count > 0)
    bg = np.zeros(3)
    if np.count_nonzero(outer) < 3:
        return bg
    n = wb.count[outer].astype(float)
    for c in range(3):
        vals = wb.mean[c, outer]
        level = float(np.sum(n * vals) / np.sum(n))
        # the scatter of the outer bins about that level, as the error of their mean
        err = float(np.sqrt(np.sum(n * (vals - level) ** 2) / np.sum(n) / max(len(vals) - 1, 1)))
        err = max(err, float(np.sqrt(np.sum((n * wb.stderr[c, outer]) ** 2)) / np.sum(n)))
        if abs(level) > 5.0 * err:
            bg[c] = level
    return bg


def _frame_radius_mm(plane: PlaneMap, shape, centre, *, inner: bool) -> float:
    """Distance on the plane from the centre to the nearest (inner) or farthest frame point, mm."""
    h, w = shape
    t = np.linspace(0.0, 1.0, 257)
    xs = np.concatenate([t * (w - 1), np.full_like(t, w - 1), t * (w - 1), np.zeros_like(t)])
    ys = np.concatenate([np.zeros_like(t), t * (h - 1), np.full_like(t, h - 1), t * (h - 1)])
    X, Y = plane.to_plane(xs, ys)
    Xc, Yc = plane.to_plane(*centre)
    d = np.hypot(X - Xc, Y - Yc)
    return float(d.min() if inner else d.max())


@dataclass(frozen=True, eq=False)
class Measurement:
    """A profile with the image it was measured from (for the diagnostic figure).

    ``image`` (H, W, 3) float32: the sample's exposure rate in DN/s, dark-
    subtracted and flat-fielded; ``valid`` (H, W) bool; ``plane``: the pixel
    -> plane map the profile was binned with.
    """

    profile: RadialProfile
    image: np.ndarray
    valid: np.ndarray
    plane: PlaneMap


def appearance_rel_stderr(noise: dict, r_lo_mm: np.ndarray, r_hi_mm: np.ndarray) -> np.ndarray:
    """Relative error (3, n) that a synthetic capture's Monte Carlo appearance puts into radial bins [lo, hi).

    ``noise``: ``{"r_edges_mm": [...], "rel_stderr": [[...] x 3]}`` on the
    Monte Carlo's uniform bins, as :func:`layerlux.acquire.synthetic.write_capture`
    records it.  The picture's expected radiance carries that noise, the same
    in every frame, so averaging pixels does not reduce it below the Monte
    Carlo bin's own: a bin of area A holding Monte Carlo bins of area a gets
    rel x sqrt(min(1, a / A)) (the packets it gathers).  The beam's smoothing
    of the appearance lowers it further and is left out (conservative).
    """
    try:
        e = np.asarray(noise["r_edges_mm"], dtype=float)
        rel = np.asarray(noise["rel_stderr"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ValueError("capture.synthetic.appearance_noise must hold r_edges_mm and rel_stderr (3 lists)") from None
    if e.ndim != 1 or e.size < 2 or rel.shape != (3, e.size - 1) or np.any(np.diff(e) <= 0):
        raise ValueError(f"capture.synthetic.appearance_noise: rel_stderr must be (3, {max(e.size - 1, 0)}) on increasing edges")
    rel = np.where(np.isfinite(rel) & (rel >= 0), rel, 1.0)
    centres = 0.5 * (e[1:] + e[:-1])
    mc_area = np.pi * (e[1:] ** 2 - e[:-1] ** 2)
    mid = 0.5 * (np.asarray(r_lo_mm) + np.asarray(r_hi_mm))
    area = np.pi * (np.asarray(r_hi_mm) ** 2 - np.asarray(r_lo_mm) ** 2)
    i = np.clip(np.searchsorted(e, mid, side="right") - 1, 0, centres.size - 1)
    out = np.stack([np.interp(mid, centres, rel[c]) for c in range(3)])
    return out * np.sqrt(np.minimum(1.0, mc_area[i] / area))[None, :]


def measure(capture: Capture, *, progress: Progress | None = None) -> RadialProfile:
    """Measure the radial profile Q(r) of a capture (see the module notes for the steps).

    Raises ValueError, naming the file and the problem, for input that
    cannot be measured: a missing or unreadable image, the wrong channels, a
    black or fully clipped image, no spot or a spot off the frame, no board.
    Warns (:class:`AcquireWarning`) for usable but suspect input; every
    warning's text is also kept in ``profile.warnings``.  Without a white
    reference the profile is relative (``absolute`` False, see the module
    notes).
    """
    return measure_with_image(capture, progress=progress).profile


def measure_with_image(capture: Capture, *, progress: Progress | None = None) -> Measurement:
    """:func:`measure`, keeping the sample image and the plane map beside the profile."""
    if not isinstance(capture, Capture):
        raise ValueError(f"capture must be a Capture, got {type(capture).__name__}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = _measure(capture, progress or (lambda f: None))
    texts = tuple(str(w.message) for w in caught if issubclass(w.category, AcquireWarning))
    for w in caught:  # hand every warning on to the caller's filters
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return Measurement(_replace(m.profile, warnings=texts), m.image, m.valid, m.plane)


def _replace(p: RadialProfile, **kw) -> RadialProfile:
    from dataclasses import replace

    return replace(p, **kw)


def _measure(cap: Capture, progress: Progress) -> Measurement:
    n_steps = 7.0
    step = [0]

    def done():
        step[0] += 1
        progress(step[0] / n_steps)

    response = None
    if isinstance(cap.camera.response, str) and cap.camera.response == "debevec":
        response = hdr.recover_response(cap.sample)
    dark = hdr.read_dark(cap.dark)
    lin = dict(camera=cap.camera, response=response, dark=dark, with_clipped=True)
    sample, s_valid, s_clip = hdr.linearize(cap.sample, where="sample", **lin)
    if not float(sample[s_valid].max()) > 0:
        raise ValueError("the sample image is black: no pixel rises above the black level")
    shapes = {"sample": sample.shape[:2]}
    if dark is not None:
        shapes["dark"] = dark[0][0].shape[:2]
    white = w_valid = w_clip = w_flat_bad = None
    if cap.white is not None:
        white, w_valid, w_clip = hdr.linearize(cap.white.images, where="white reference", **lin)
        if not float(white[w_valid].max()) > 0:
            raise ValueError("the white reference image is black: no pixel rises above the black level")
        shapes["white reference"] = white.shape[:2]
    _same_size(shapes)
    done()
    if cap.flat is not None:
        flat, f_valid, _ = hdr.linearize(cap.flat, where="flat field", **lin)
        shapes["flat field"] = flat.shape[:2]
        _same_size(shapes)
        med = np.median(flat[f_valid], axis=0)
        if not np.all(med > 0):
            raise ValueError(f"the flat field is black (median {med.tolist()} DN/s)")
        norm = flat / med.astype(np.float32)
        good = f_valid & np.all(norm > _FLAT_MIN, axis=-1)
        norm[~good] = 1.0
        sample = sample / norm
        s_valid &= good
        if white is not None:
            white = white / norm
            w_flat_bad = w_valid & ~good  # usable in the white, lost to the flat field
            w_valid &= good
    if cap.board is not None:
        gray = hdr.read_gray(cap.board.path)
        shapes["board"] = gray.shape
        _same_size(shapes)
        done()
        plane = plane_map(gray, cap.board)
    else:
        done()
        plane = pitch_map(cap.pixel_pitch_mm)
    done()

    if cap.analysis.centre_px is not None:
        cx, cy = cap.analysis.centre_px
        h, w = s_valid.shape
        if not (0 <= cx <= w - 1 and 0 <= cy <= h - 1):
            raise ValueError(f"capture.analysis.centre_px ({cx}, {cy}) is outside the {w}x{h} frame")
        centre = None
        centre_xy = (float(cx), float(cy))
    else:
        centre = find_centre(sample, s_valid, plane, where="sample", clipped=s_clip)
        centre_xy = (centre.x_px, centre.y_px)
    w_xy = None
    if white is not None:
        w_centre = find_centre(white, w_valid, plane, where="white reference", clipped=w_clip)
        w_xy = (w_centre.x_px, w_centre.y_px)
    done()

    pitch = float(plane.pitch_mm(*centre_xy))
    an = cap.analysis
    radius = None
    if white is not None:
        # white reference: energy radius, calibration sum, beam profile
        r_in = _frame_radius_mm(plane, w_valid.shape, w_xy, inner=True)
        edges, delta = bin_edges(r_in, pitch, min_bin_px=1.0, max_bin_px=2.0, log_step=an.log_step)
        edges = edges[edges <= r_in + 1e-12]
        if len(edges) < 4:
            raise ValueError(f"the white reference's beam is within {r_in:.3g} mm of the frame edge")
        wb = bin_image(white, np.ones_like(w_valid), plane, w_xy, edges, delta)  # clipped pixels checked below
        bg = _white_background(wb, r_in)
        if np.any(bg != 0):
            # a level the white's frame holds everywhere (a black level off, read noise clipped at zero in an
            # 8-bit frame, stray light) would be counted, over the whole disc, as beam power
            in_disc = np.nansum(wb.mean * np.pi * (wb.r_hi_mm**2 - wb.r_lo_mm**2), axis=1)
            share = bg * math.pi * r_in**2 / np.maximum(in_disc, 1e-300)
            warnings.warn(
                "the white reference has a background level outside the beam (" + ", ".join(f"{v:.3g}" for v in bg)
                + " DN/s, R, G, B; about " + ", ".join(f"{100 * f:.0f}" for f in share) + " % of its light within "
                f"{r_in:.3g} mm); subtracted before the calibration: check its black level or dark frame",
                AcquireWarning,
                stacklevel=2,
            )
            white = white - bg.astype(white.dtype)[None, None, :]
            wb = bin_image(white, np.ones_like(w_valid), plane, w_xy, edges, delta)
        energy = np.nansum(wb.mean * np.pi * (wb.r_hi_mm**2 - wb.r_lo_mm**2), axis=0)
        cum = np.cumsum(energy)
        k99 = int(np.searchsorted(cum, 0.99 * cum[-1]))
        radius = min(_WHITE_R99 * float(wb.r_hi_mm[min(k99, len(cum) - 1)]), r_in)
        scale, w_total, beam_radius = white_scale(white, w_valid, plane, w_xy, cap.white.reflectance, cap.white.power_ratio, radius_mm=radius,
                                                   flat_bad=w_flat_bad)  # fmt: skip
        keep = (wb.r_hi_mm <= radius + 1e-12) & (wb.count > 0)
        wb = wb.select(keep)
        beam_r, beam = wb.r_mm, wb.mean / w_total[:, None]
        beam_err = wb.stderr / w_total[:, None]
    else:
        scale = np.ones(3)  # DN/s for now: the normalisation follows the binning
        beam_r, beam, beam_err = np.zeros(0), np.zeros((3, 0)), np.zeros((3, 0))
        beam_radius = np.full(3, np.nan)
    done()

    # the sample
    r_far = _frame_radius_mm(plane, s_valid.shape, centre_xy, inner=False)
    r_max = min(an.r_max_mm, r_far) if an.r_max_mm is not None else r_far
    edges, delta = bin_edges(r_max, pitch, min_bin_px=an.min_bin_px, max_bin_px=an.max_bin_px, log_step=an.log_step)
    b = bin_image(sample, s_valid, plane, centre_xy, edges, delta, scale=scale)
    done()
    keep = _usable_bins(b.count, b.coverage, b.r_hi_mm, an.min_coverage, r_max)
    # a bin with clipped pixels keeps only those that noise pushed below the clip: biased low
    keep &= b.clipped <= _CLIP_TOLERANCE * (b.count + b.clipped)
    if keep.sum() < 3:
        raise ValueError(f"the sample gives fewer than 3 usable radial bins (r_max {r_max:.3g} mm, {int(keep.sum())} bins)")
    b = b.select(keep)
    value, stderr = b.mean, b.stderr
    if white is None:
        # relative: one factor for all bins and channels, mean total_in_range = 1 (module notes)
        norm = float(np.mean(np.sum(b.mean * np.pi * (b.r_hi_mm**2 - b.r_lo_mm**2), axis=1)))
        if not (math.isfinite(norm) and norm > 0):
            raise ValueError(f"the sample's profile sums to {norm:.3g} DN/s mm^2 over the bins: nothing to normalise")
        scale = np.full(3, 1.0 / norm)
        value, stderr = b.mean / norm, b.stderr / norm
    appearance_noise = cap.synthetic.get("appearance_noise") if isinstance(cap.synthetic, dict) else None
    if appearance_noise is not None:
        stderr = np.hypot(stderr, value * appearance_rel_stderr(appearance_noise, b.r_lo_mm, b.r_hi_mm))
    iso = isotropy(b)
    if iso["max_deviation"] > _ISO_DEV and iso["max_z"] > _ISO_Z:
        warnings.warn(
            f"the spot is not isotropic: an octant differs from the annulus mean by {100 * iso['max_deviation']:.1f} % "
            f"({iso['max_z']:.1f} sigma); check the flat field, the surface's flatness and the beam's incidence",
            AcquireWarning,
            stacklevel=2,
        )
    tail, kappa = tail_fraction(b.r_lo_mm, b.r_hi_mm, b.mean, b.stderr)
    unknown = [c for c, t in zip("RGB", tail) if not math.isfinite(t)]
    if unknown:
        warnings.warn(
            f"the profile does not decay measurably at its edge r = {b.r_hi_mm[-1]:.3g} mm in {', '.join(unknown)}: "
            "how much light lies beyond cannot be estimated; widen the field of view or check the background",
            AcquireWarning,
            stacklevel=2,
        )
    if np.any(np.nan_to_num(tail) > _TAIL_WARN):
        warnings.warn(
            f"the profile is cut off at r = {b.r_hi_mm[-1]:.3g} mm while still significant: about "
            + ", ".join(f"{100 * t:.1f} %" if math.isfinite(t) else "unknown" for t in tail)
            + " (R, G, B) of the light inside lies beyond (exponential extrapolation); widen the field of view",
            AcquireWarning,
            stacklevel=2,
        )
    done()

    prov: dict[str, Any] = {
        "layerlux_version": __version__,
        "capture": str(cap.source) if cap.source is not None else None,
        "name": cap.name,
        "sample_files": [f.path.name for f in cap.sample.frames],
        "white_files": None if cap.white is None else [f.path.name for f in cap.white.images.frames],
        "flat_files": None if cap.flat is None else [f.path.name for f in cap.flat.frames],
        "dark_files": None if cap.dark is None else [f.path.name for f in cap.dark.frames],
        "board_file": None if cap.board is None else cap.board.path.name,
        "board": None if cap.board is None else plane.to_dict(),
        "scale_from": "board" if cap.board is not None else "pixel_pitch_mm",
        "plane": plane.to_dict(),
        "white_reflectance": None if cap.white is None else cap.white.reflectance.tolist(),
        "white_power_ratio": None if cap.white is None else cap.white.power_ratio,
        "white_integration_radius_mm": radius,
        "white_centre_px": None if w_xy is None else list(w_xy),
        "centre": centre.to_dict() if centre is not None else {"x_px": centre_xy[0], "y_px": centre_xy[1], "given": True},
        "response": cap.camera.response if isinstance(cap.camera.response, str) else "table",
        "clipped_px": int(np.count_nonzero(s_clip)),
        "invalid_px": int(np.count_nonzero(~s_valid & ~s_clip)),
        "tail_decay_per_mm": kappa.tolist(),
        "bin_quantum_mm": delta,
    }
    if cap.white is None:
        prov["normalisation"] = RELATIVE_NORMALISATION
        prov["normalisation_dn_per_s_mm2"] = norm
    if cap.synthetic is not None:
        prov["synthetic"] = cap.synthetic
    if appearance_noise is not None:
        prov["stderr_includes"] = "the synthetic appearance's own Monte Carlo noise (capture.synthetic.appearance_noise)"
    profile = RadialProfile(
        r_mm=b.r_mm,
        r_lo_mm=b.r_lo_mm,
        r_hi_mm=b.r_hi_mm,
        value=value,
        stderr=stderr,
        count=b.count,
        coverage=np.minimum(b.coverage, 1.0),
        beam_r_mm=beam_r,
        beam=beam,
        beam_stderr=beam_err,
        beam_radius_mm=beam_radius,
        view_angle_deg=cap.geometry.view_angle_deg,
        incidence_angle_deg=cap.geometry.incidence_angle_deg,
        pixel_pitch_mm=pitch,
        centre_px=np.array(centre_xy),
        scale=scale,
        scale_rel_stderr=2.0 * plane.pitch_rel_stderr,
        tail_fraction=tail,
        isotropy=iso,
        provenance=prov,
        absolute=cap.white is not None,
        sample_eta=cap.sample_eta,
    )
    return Measurement(profile, sample, s_valid, plane)


def _same_size(shapes: dict) -> None:
    if len(set(shapes.values())) > 1:
        desc = ", ".join(f"{k} {v[1]}x{v[0]}" for k, v in shapes.items())
        raise ValueError(f"the capture's images differ in size: {desc}")


def _usable_bins(count, coverage, r_hi, min_coverage, r_max) -> np.ndarray:
    """Bins with pixels, inside r_max, up to the first (past the core) whose coverage falls short."""
    ok = (count >= _MIN_COUNT) & (r_hi <= r_max * (1 + 1e-12) + 1e-12)
    keep = np.zeros_like(ok)
    seen = False
    for i in range(len(ok)):
        if ok[i] and coverage[i] >= min_coverage:
            keep[i] = True
            seen = True
        elif seen and coverage[i] < min_coverage and count[i] > 0:
            break  # the frame edge: stop, even if a corner adds a few pixels further out
    return keep
