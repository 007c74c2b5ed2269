"""Reading images and turning them into linear radiance maps with a validity mask.

Images are (H, W, 3) arrays, channel last (R, G, B), as every image library
stores them; a pixel (x, y) is ``image[y, x]`` and its centre sits at integer
coordinates (OpenCV's convention).  Radiance maps are float32, in the camera's
linear units per second of exposure ("DN/s": (value - black level) /
exposure_s); the white reference turns them into physical units
(:mod:`layerlux.acquire.calibrate`).

Readable: OpenEXR (.exr, the OpenEXR package; channels R, G, B), Radiance
.hdr/.pic (OpenCV), NumPy .npy (an (H, W, 3) array, no pickles), and 8/16-bit
PNG, TIFF, JPEG, BMP (OpenCV, for brackets and the board).

Bracket merging
---------------
Each frame k with exposure t_k gives an estimate E_k = f^-1(z_k) / t_k of the
exposure rate from its value z_k, where f^-1 is the inverse camera response
(the identity less the black level for a linear camera).  The merged value is
the weighted mean sum_k w_k E_k / sum_k w_k with

* linear response: w_k = t_k for an unclipped value, else 0.  For shot-noise
  limited pixels var(E_k) ~ E / t_k, so t_k is the inverse-variance weight;
* 8-bit response curve: the hat weight of Debevec & Malik (1997, eq. 4),
  w(z) = min(z, 255 - z), times t_k, zero for z <= 2 or z >= 253.

A pixel clipped in every frame (in any channel) is marked invalid; one that
is dark in every frame takes the longest frame's value.

Dark frames and invalid pixels
------------------------------
An optional dark set (the lens capped, same camera settings) is subtracted
from every frame pixel by pixel before merging: the frame's own exposure's
dark frame, or the one nearest in exposure (a fixed pattern).  Pixels that
are NaN or infinite, or negative after dark subtraction by more than the
noise, are invalid in their frame, as clipped ones are (see
:func:`merge_bracket`).  The response curve
of an 8-bit camera is recovered, when asked ("debevec"), with OpenCV's
implementation of P. E. Debevec, J. Malik, "Recovering High Dynamic Range
Radiance Maps from Photographs", SIGGRAPH 1997.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .capture import Camera, ImageSet

__all__ = ["read_image", "read_gray", "read_dark", "linearize", "recover_response", "merge_bracket"]

#: 8-bit values at or beyond which a frame carries no information
_Z_LO, _Z_HI = 2, 253
#: the largest linear image value: a frame's sums and squares in float32 stay finite below it
MAX_IMAGE_VALUE = 1e15
#: a pixel this many robust sigmas below zero after dark subtraction is invalid, not noise
_NEG_SIGMA = 5.0


def read_image(path: str | Path) -> np.ndarray:
    """Read an RGB image as (H, W, 3), keeping its dtype (float32, uint8 or uint16).

    Raises ValueError, naming the file, if it is missing, unreadable, not
    three-channel or empty.  A .npy array must be (H, W, 3); an encoded
    image's (PNG, TIFF) alpha channel is dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"image file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".exr":
        img = _read_exr(path)
    elif suffix == ".npy":
        try:
            img = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            why = "it is empty" if path.stat().st_size == 0 else (str(exc).splitlines() or [type(exc).__name__])[0]
            raise ValueError(f"image file {path} is not a readable .npy array: {why}") from None
        if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3:
            shape = getattr(img, "shape", None)
            raise ValueError(f"image file {path} must hold an (H, W, 3) array, got shape {shape}")
    else:
        import cv2

        raw = np.fromfile(path, dtype=np.uint8)
        img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED) if raw.size else None
        if img is None:
            raise ValueError(f"image file {path} cannot be decoded as an image")
        if img.ndim == 3 and img.shape[2] in (3, 4):
            img = img[..., 2::-1]  # OpenCV's BGR(A) -> RGB
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"image file {path} must hold an RGB image (H, W, 3), got shape {img.shape}")
    img = img[..., :3]
    if img.shape[0] < 8 or img.shape[1] < 8:
        raise ValueError(f"image file {path} is too small ({img.shape[1]}x{img.shape[0]} pixels)")
    if img.dtype.kind == "f":
        img = img.astype(np.float32, copy=False)
        finite = np.abs(img[np.isfinite(img)])
        if finite.size and float(finite.max()) > MAX_IMAGE_VALUE:
            raise ValueError(f"image file {path} holds values up to {float(finite.max()):.3g}, beyond the "
                             f"{MAX_IMAGE_VALUE:g} that float32 sums over a frame can hold; scale the image down")  # fmt: skip
    elif img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"image file {path} must be float, uint8 or uint16, got {img.dtype}")
    return np.ascontiguousarray(img)


@contextmanager
def _library_output_captured():
    """Send what C libraries write to file descriptors 1 and 2 to a buffer instead of the terminal.

    OpenEXR prints lines of its own (on stdout and stderr) on a corrupt file
    before the binding raises; a user should see one error, ours, with the
    library's words in it.  Yields a list that holds the captured text once
    the block ends.
    """
    out: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    with tempfile.TemporaryFile() as tmp:
        for fd in saved:
            os.dup2(tmp.fileno(), fd)
        try:
            yield out
        finally:
            for fd, keep in saved.items():
                os.dup2(keep, fd)
                os.close(keep)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", "replace"))


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    said: list[str] = []
    try:
        with _library_output_captured() as said:
            with OpenEXR.File(str(path), separate_channels=True) as f:
                chans = {k: v.pixels for k, v in f.channels().items()}
    except Exception as exc:  # the binding raises RuntimeError, or others on a corrupt header
        lines = [ln.strip() for ln in "".join(said).splitlines() if ln.strip() and not ln.startswith("Warning:")]
        why = lines[0] if lines else (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"image file {path} is not a readable OpenEXR file: {why}") from None
    missing = [c for c in "RGB" if c not in chans]
    if missing:
        raise ValueError(f"image file {path} has channels {sorted(chans)}; an R, G, B image is needed")
    return np.stack([np.asarray(chans[c], dtype=np.float32) for c in "RGB"], axis=-1)


def read_gray(path: str | Path) -> np.ndarray:
    """Read any image as 8-bit grayscale (H, W) for marker detection."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"image file {path} does not exist")
    if path.suffix.lower() in (".exr", ".npy", ".hdr", ".pic"):
        img = read_image(path).astype(np.float64).mean(axis=2)
        hi = np.percentile(img, 99.5)
        if not hi > 0:
            raise ValueError(f"board image {path} is black")
        return np.clip(255.0 * img / hi, 0, 255).astype(np.uint8)
    raw = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(raw, cv2.IMREAD_GRAYSCALE) if raw.size else None
    if img is None:
        raise ValueError(f"image file {path} cannot be decoded as an image")
    if img.dtype != np.uint8:
        img = (img / 257).astype(np.uint8)
    return img


def _saturation(img: np.ndarray, camera: Camera) -> float | None:
    if camera.saturation_level is not None:
        return camera.saturation_level
    if img.dtype.kind == "u":
        return float(np.iinfo(img.dtype).max)
    return None


def _lut(camera: Camera, response: np.ndarray | None) -> np.ndarray | None:
    """(3, 256) relative exposure per 8-bit value, or None for a linear camera."""
    if isinstance(camera.response, np.ndarray):
        return np.asarray(camera.response, dtype=np.float64)
    if camera.response == "debevec":
        return response
    return None


def read_dark(images: ImageSet | None) -> tuple[tuple[np.ndarray, float], ...] | None:
    """Read a dark set once: ((image (H, W, 3), exposure_s), ...), or None without one."""
    if images is None:
        return None
    return tuple((read_image(f.path), f.exposure_s) for f in images.frames)


def linearize(
    images: ImageSet,
    camera: Camera,
    *,
    response: np.ndarray | None = None,
    where: str = "image",
    dark=None,
    with_clipped: bool = False,
):
    """The exposure rate (H, W, 3) float32 and the valid mask (H, W) of an image set.

    ``response``: the (3, 256) curve from :func:`recover_response`, needed
    when ``camera.response`` is "debevec" and the set has 8-bit frames.
    ``dark``: the dark frames from :func:`read_dark` (see :func:`merge_bracket`).
    ``with_clipped``: also return the mask of the saturated pixels (a
    subset of the invalid ones).  Raises ValueError for frames of different
    sizes or a set with no valid pixel.
    """
    frames = [read_image(f.path) for f in images.frames]
    times = [f.exposure_s for f in images.frames]
    return merge_bracket(frames, times, camera, response=response, where=where, dark=dark, with_clipped=with_clipped)


def _dark_for(t: float, dark) -> np.ndarray:
    """The dark frame for exposure ``t``: the one of that exposure, else the nearest in log exposure."""
    for img, td in dark:
        if math.isclose(td, t, rel_tol=1e-6):
            return img
    return min(dark, key=lambda d: abs(math.log(d[1] / t)))[0]


def _negative(diff: np.ndarray, quantum) -> np.ndarray:
    """(H, W): pixels below zero by more than the noise after dark subtraction, in any channel.

    The noise is the robust per-channel scatter of the subtracted image
    itself (:func:`~layerlux.acquire.centre.noise_sigma`, on a subset of
    rows); the tolerance is ``_NEG_SIGMA`` of it plus one quantisation step.
    """
    from .centre import noise_sigma

    step = max(1, diff.shape[0] // 512)
    tol = np.array([_NEG_SIGMA * noise_sigma(np.nan_to_num(diff[::step, :, c])) for c in range(3)], np.float32)
    return np.any(diff < -(tol + quantum), axis=-1)


def merge_bracket(
    frames: list[np.ndarray],
    times: list[float],
    camera: Camera,
    *,
    response: np.ndarray | None = None,
    where: str = "image",
    dark=None,
    with_clipped: bool = False,
):
    """Merge (H, W, 3) frames taken with exposure ``times`` (s) into one rate map.

    See the module notes for the weights.  One frame is simply linearised.

    ``dark``: a sequence of (dark frame (H, W, 3), exposure_s), raw frames
    taken with the lens capped (the black level included).  Each frame has
    the dark frame of its own exposure subtracted pixel by pixel, or, where
    the set has none of that exposure, the one nearest in exposure (the dark
    is then taken to be a fixed pattern that does not grow with exposure).
    For a linear camera (value - dark) replaces (value - black_level), i.e.
    the scalar black level is subtracted from both and their difference, the
    dark's fixed pattern, on top; through a response table the subtraction
    is done on the linearised values, f^-1(z) - f^-1(z_dark).

    Invalid pixels get weight 0 in their frame: saturated ones (any channel
    at or above the saturation level, in the frame or its dark), non-finite
    ones (NaN, inf), and ones that are negative after dark subtraction by
    more than the noise (``_NEG_SIGMA`` robust sigmas plus a quantisation
    step).  A pixel invalid in every frame is invalid.  Warns
    (:class:`~layerlux.acquire.AcquireWarning`) when non-finite pixels are
    found, or more than 0.1 % of the pixels are negative after dark
    subtraction (a dark that does not match).

    Returns (rate (H, W, 3) float32 in DN/s, valid (H, W) bool), and with
    ``with_clipped`` also clipped (H, W) bool: the pixels saturated in every
    frame (a subset of ~valid; the others are invalid for another reason).
    """
    import warnings

    from .calibrate import AcquireWarning

    shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"{where}: the frames differ in size: {sorted(shapes)}")
    if dark is not None:
        dshapes = {d.shape for d, _ in dark}
        if dshapes != shapes:
            raise ValueError(f"{where}: the dark frames {sorted(dshapes)} differ in size from the frames {sorted(shapes)}")
    lut = None
    if any(f.dtype == np.uint8 for f in frames):
        lut = _lut(camera, response)
        if isinstance(camera.response, str) and camera.response == "debevec" and lut is None:
            raise ValueError(f"{where}: camera.response 'debevec' needs a recovered response curve")
    h, w, _ = frames[0].shape
    num = np.zeros((h, w, 3), np.float32)
    den = np.zeros((h, w, 3), np.float32)
    clipped_all = np.ones((h, w), bool)
    unusable_all = np.ones((h, w), bool)
    longest = int(np.argmax(times))
    fallback = fallback_bad = None
    n_nonfinite = n_negative = 0
    for k, (img, t) in enumerate(zip(frames, times)):
        d = _dark_for(t, dark) if dark is not None else None
        bad = np.zeros((h, w), bool)
        if img.dtype.kind == "f":
            fin = np.isfinite(img).all(axis=-1)
            if not fin.all():
                n_nonfinite += int(np.count_nonzero(~fin))
                bad |= ~fin
                img = np.where(fin[..., None], img, np.float32(0.0))
        if d is not None and d.dtype.kind == "f":
            dfin = np.isfinite(d).all(axis=-1)
            if not dfin.all():
                bad |= ~dfin
                d = np.where(dfin[..., None], d, np.float32(0.0))
        if img.dtype == np.uint8 and lut is not None:
            z = img
            lin = np.stack([lut[c][z[..., c]] for c in range(3)], axis=-1).astype(np.float32)
            if d is not None:
                if d.dtype != np.uint8:
                    raise ValueError(f"{where}: 8-bit frames through a response curve need 8-bit dark frames, got {d.dtype}")
                lin_d = np.stack([lut[c][d[..., c]] for c in range(3)], axis=-1).astype(np.float32)
                lin = lin - lin_d
                # one 8-bit step at the dark's value: the quantisation of the subtraction
                dz = np.minimum(d.astype(np.int64) + 1, 255)
                q = np.stack([lut[c][dz[..., c]] for c in range(3)], axis=-1).astype(np.float32) - lin_d
                neg = _negative(lin, q)
                bad |= neg | np.any(d >= _Z_HI, axis=-1)
                n_negative += int(np.count_nonzero(neg))
            est = lin / np.float32(t)
            zf = z.astype(np.float32)
            wgt = np.minimum(zf, 255.0 - zf) * np.float32(t)
            wgt[(z <= _Z_LO) | (z >= _Z_HI)] = 0.0
            clipped = np.any(z >= _Z_HI, axis=-1)
        else:
            sat = _saturation(img, camera)
            x = img.astype(np.float32)
            if d is not None:
                diff = x - d.astype(np.float32)
                # one step of the stored values: a DN for integer images; for float images the
                # rounding of a half-float file (an EXR's usual type; 2^-10 of the value), which
                # a frame with no light differs from its dark frame by and nothing more
                quantum = np.float32(1.0) if img.dtype.kind == "u" else np.abs(d).astype(np.float32) * np.float32(2.0**-10)
                neg = _negative(diff, quantum)
                bad |= neg
                n_negative += int(np.count_nonzero(neg))
                if sat is not None:
                    bad |= np.any(d.astype(np.float32) >= np.float32(sat), axis=-1)
            else:
                diff = x - camera.black_level.astype(np.float32)
            est = diff / np.float32(t)
            if sat is None:
                clipped = np.zeros((h, w), bool)
            else:
                clipped = np.any(x >= np.float32(sat), axis=-1)
            wgt = np.broadcast_to(np.where(clipped, 0.0, t).astype(np.float32)[..., None], (h, w, 3))
        if bad.any():
            wgt = np.where(bad[..., None], np.float32(0.0), wgt)
        num += wgt * est
        den += wgt
        clipped_all &= clipped
        unusable_all &= clipped | bad
        if k == longest:
            fallback, fallback_bad = est, bad
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(den > 0, num / np.maximum(den, 1e-30), fallback).astype(np.float32)
    if len(frames) == 1:
        valid = ~(clipped | bad)  # a single frame: any clipped channel makes the pixel unusable
    else:
        # a pixel dark in every frame takes the longest frame's value: unless that one is invalid
        valid = ~unusable_all & ~(np.all(den <= 0, axis=-1) & fallback_bad)
    if n_nonfinite:
        warnings.warn(f"{where}: {n_nonfinite} pixels hold NaN or infinite values; they are masked", AcquireWarning, stacklevel=3)
    if n_negative > 1e-3 * h * w * len(frames):
        warnings.warn(
            f"{where}: {n_negative} pixels are negative after dark subtraction by more than the noise "
            f"({100 * n_negative / (h * w * len(frames)):.2f} %); they are masked. Does the dark frame match "
            "(same camera settings, temperature)?",
            AcquireWarning,
            stacklevel=3,
        )
    if not valid.any():
        if clipped_all.all():
            raise ValueError(f"{where} is saturated everywhere: every pixel is clipped in every frame")
        raise ValueError(f"{where} has no valid pixel: each is clipped, non-finite or negative after dark subtraction")
    rate[~valid] = 0.0
    if with_clipped:
        return rate, valid, clipped_all & ~valid
    return rate, valid


def recover_response(images: ImageSet, *, samples: int = 70, lambda_: float = 10.0) -> np.ndarray:
    """Recover an 8-bit camera's response from a bracket (Debevec & Malik 1997).

    Returns (3, 256) float64: the relative exposure that produces each value,
    per channel, normalised to 1 at value 128 (the scale cancels against the
    white reference, which must use the same camera).  Uses OpenCV's
    ``createCalibrateDebevec`` on a regular grid of ``samples`` pixels (not
    random, so the result is reproducible).
    """
    import cv2

    frames = [read_image(f.path) for f in images.frames]
    if len(frames) < 2 or any(f.dtype != np.uint8 for f in frames):
        raise ValueError("camera.response 'debevec' needs an 8-bit bracket of at least 2 frames for the sample")
    times = np.array([f.exposure_s for f in images.frames], dtype=np.float32)
    cal = cv2.createCalibrateDebevec(samples, float(lambda_), False)
    resp = cal.process([np.ascontiguousarray(f[..., ::-1]) for f in frames], times)  # BGR in, (256, 1, 3) out
    curve = np.asarray(resp, dtype=np.float64).reshape(256, 3)[:, ::-1].T.copy()
    curve = np.maximum.accumulate(curve, axis=1)  # enforce monotonic
    return curve / curve[:, 128:129]
