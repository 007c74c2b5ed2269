"""The capture description: which photos make one measurement, and how they were taken.

A capture is a JSON file with the format tag ``layerlux.capture/1`` (schema in
``acquire/README.md``).  It names, relative to its own folder,

* ``sample``: the photo(s) of the beam-lit sample (one linear HDR image, or an
  exposure bracket to be merged);
* ``white`` (optional): the same beam on a white Lambertian standard of known
  reflectance, same camera and pose (the radiometric calibration and the beam
  profile).  Without it the profile is *relative*: known up to one unknown
  factor (see :mod:`layerlux.acquire.pipeline` for its normalisation);
* ``flat`` (optional): a uniformly lit white field, for vignetting;
* ``dark`` (optional): dark frame(s), the lens capped, subtracted pixel by
  pixel from every frame before merging (see :mod:`layerlux.acquire.hdr`);
* the scale, exactly one of ``board`` (a ChArUco board lying in the sample
  plane, same pose: scale and perspective) or ``pixel_pitch_mm`` (mm per
  pixel on the sample plane: a pure scale, mild perspective not corrected);
* ``sample_eta`` (optional): the sample's refractive index, passed through to
  the profile for the fit;
* ``camera``: the response ("linear", "debevec" or a 256-entry table), black
  level and saturation level, in the images' own digital numbers (DN);
* ``geometry``: view and incidence angles (metadata for the fit stage);
* ``analysis`` (optional): overrides of the radial binning and the centre;
* ``synthetic`` (optional): provenance of a generated capture (free-form).

Units: lengths in mm (``*_mm``), exposure times in s (``exposure_s``), angles
in degrees (``*_deg``).  Per-channel numbers are one value or a list of three
(R, G, B).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from layerlux.profiles.layer import ETA_RANGE, read_json_file, write_text_atomic

__all__ = [
    "CAPTURE_FORMAT",
    "Frame",
    "ImageSet",
    "WhiteReference",
    "Board",
    "Camera",
    "Geometry",
    "Analysis",
    "Capture",
    "ARUCO_DICTIONARIES",
]

CAPTURE_FORMAT = "layerlux.capture/1"

#: the ArUco dictionaries a board may use (names as in cv2.aruco)
ARUCO_DICTIONARIES = tuple(
    f"DICT_{b}X{b}_{n}" for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)
) + ("DICT_ARUCO_ORIGINAL",)

#: file suffixes that can be read (see :func:`layerlux.acquire.hdr.read_image`)
IMAGE_SUFFIXES = (".exr", ".hdr", ".pic", ".npy", ".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")


# -- small validators: every message names the field and what it may be ---------------------------
def _obj(d: Any, where: str, known: set[str], required: tuple[str, ...] = ()) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a JSON object, got {type(d).__name__}")
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"{where} has unknown field(s) {sorted(unknown)}; expected some of {sorted(known)}")
    for req in required:
        if req not in d:
            raise ValueError(f"{where}.{req} is missing")
    return d


#: the coarsest pixel pitch on the sample, mm: a profile of a few mm needs many pixels across it
MAX_PITCH_MM = 10.0
#: the finest, mm: 10 nm a pixel, far below what an optical camera resolves
MIN_PITCH_MM = 1e-5


def _num(v: Any, where: str, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None, unit: str = "") -> float:
    try:
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(float(v))
    except OverflowError:  # an integer beyond any float
        ok = False
    if not ok:
        rng = _range_text(lo, lo_open, hi)
        text = repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..."
        raise ValueError(f"{where} must be a number{rng}{unit}, got {text}")
    x = float(v)
    if (lo is not None and (x <= lo if lo_open else x < lo)) or (hi is not None and x > hi):
        raise ValueError(f"{where} must be{_range_text(lo, lo_open, hi)}{unit}, got {v!r}")
    return x


def _range_text(lo, lo_open, hi) -> str:
    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f" <= {hi:g}"
    return ""


def _rgb(v: Any, where: str, *, lo: float | None = None, lo_open: bool = False, hi: float | None = None) -> np.ndarray:
    if isinstance(v, list):
        if len(v) != 3:
            raise ValueError(f"{where} must be a number or a list of 3 numbers (R, G, B), got a list of {len(v)}")
        arr = np.array([_num(x, f"{where}[{i}]", lo=lo, lo_open=lo_open, hi=hi) for i, x in enumerate(v)])
    else:
        arr = np.full(3, _num(v, where, lo=lo, lo_open=lo_open, hi=hi))
    arr.setflags(write=False)
    return arr


def _str(v: Any, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError(f"{where} must be a non-empty string, got {v!r}")
    return v


def _int(v: Any, where: str, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ValueError(f"{where} must be an integer >= {lo}, got {v!r}")
    return v


@dataclass(frozen=True)
class _Root:
    """Where a capture's image paths are resolved, and whether they may lie outside it."""

    folder: Path
    allow_outside: bool = False


def _path(v: Any, where: str, root: _Root, check: bool) -> Path:
    """An image path of the capture: relative to the capture's folder, and inside it
    (symbolic links resolved first) unless the capture was read with allow_outside."""
    text = _str(v, where)
    p = Path(text)
    if not p.is_absolute():
        p = root.folder / p
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"{where} must name an image file ({', '.join(IMAGE_SUFFIXES)}), got {v!r}")
    if not root.allow_outside:
        inside = root.folder.resolve()
        real = p.resolve()
        if not real.is_relative_to(inside):
            how = f" (a symbolic link to {str(real)!r})" if p.is_symlink() else ""
            raise ValueError(f"{where} {text!r} lies outside the capture's folder {str(inside)!r}{how}; "
                             "keep a capture's images beside it (or pass --allow-outside)")  # fmt: skip
    if check and not p.is_file():
        raise ValueError(f"{where}: image file {p} does not exist")
    return p


# -- the parts of a capture -----------------------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    """One image file and its exposure time (s)."""

    path: Path
    exposure_s: float = 1.0


@dataclass(frozen=True)
class ImageSet:
    """One linear HDR frame, or an exposure bracket (several frames, merged)."""

    frames: tuple[Frame, ...]

    @property
    def is_bracket(self) -> bool:
        return len(self.frames) > 1

    @classmethod
    def from_dict(cls, d: Any, where: str, base: _Root, check: bool, extra: set[str] = frozenset()) -> "ImageSet":
        d = _obj(d, where, {"file", "exposure_s", "bracket"} | set(extra))
        if ("file" in d) == ("bracket" in d):
            raise ValueError(f"{where} must have exactly one of 'file' (one HDR image) or 'bracket' (a list of frames)")
        if "file" in d:
            t = _num(d.get("exposure_s", 1.0), f"{where}.exposure_s", lo=0.0, lo_open=True, unit=" s")
            return cls((Frame(_path(d["file"], f"{where}.file", base, check), t),))
        br = d["bracket"]
        if "exposure_s" in d:
            raise ValueError(f"{where}.exposure_s belongs in each bracket entry, not beside 'bracket'")
        if not isinstance(br, list) or len(br) < 2:
            raise ValueError(f"{where}.bracket must be a list of at least 2 frames, got {br!r}")
        frames = []
        for i, fr in enumerate(br):
            w = f"{where}.bracket[{i}]"
            fr = _obj(fr, w, {"file", "exposure_s"}, ("file", "exposure_s"))
            frames.append(
                Frame(_path(fr["file"], f"{w}.file", base, check), _num(fr["exposure_s"], f"{w}.exposure_s", lo=0.0, lo_open=True, unit=" s"))
            )
        times = [f.exposure_s for f in frames]
        if len(set(times)) != len(times):
            raise ValueError(f"{where}.bracket has repeated exposure_s values {times}; each frame needs its own")
        return cls(tuple(sorted(frames, key=lambda f: f.exposure_s)))

    def to_dict(self, base: Path | None) -> dict:
        def rel(p: Path) -> str:
            return os.path.relpath(p, base) if base is not None else str(p)

        if not self.is_bracket:
            return {"file": rel(self.frames[0].path), "exposure_s": self.frames[0].exposure_s}
        return {"bracket": [{"file": rel(f.path), "exposure_s": f.exposure_s} for f in self.frames]}


@dataclass(frozen=True)
class WhiteReference:
    """The beam on a white Lambertian standard.

    ``reflectance`` (3,) is the standard's hemispherical reflectance rho;
    ``power_ratio`` is P_white / P_sample, the beam power on the standard
    relative to that on the sample (e.g. 0.01 for an ND 2 filter in the beam
    for the white shot only).
    """

    images: ImageSet
    reflectance: np.ndarray
    power_ratio: float = 1.0


@dataclass(frozen=True)
class Board:
    """A ChArUco board (OpenCV's layout) lying in the sample plane."""

    path: Path
    squares_x: int
    squares_y: int
    square_mm: float
    marker_mm: float
    dictionary: str = "DICT_5X5_100"

    @classmethod
    def from_dict(cls, d: Any, base: _Root, check: bool) -> "Board":
        w = "capture.board"
        d = _obj(d, w, {"file", "squares_x", "squares_y", "square_mm", "marker_mm", "dictionary"},
                 ("file", "squares_x", "squares_y", "square_mm", "marker_mm"))  # fmt: skip
        sx, sy = _int(d["squares_x"], f"{w}.squares_x", 3), _int(d["squares_y"], f"{w}.squares_y", 3)
        sq = _num(d["square_mm"], f"{w}.square_mm", lo=0.0, lo_open=True, hi=1000.0, unit=" mm")
        mk = _num(d["marker_mm"], f"{w}.marker_mm", lo=0.0, lo_open=True, unit=" mm")
        if mk >= sq:
            raise ValueError(f"{w}.marker_mm must be smaller than square_mm ({sq:g} mm), got {mk:g}")
        dic = _str(d.get("dictionary", "DICT_5X5_100"), f"{w}.dictionary")
        if dic not in ARUCO_DICTIONARIES:
            raise ValueError(f"{w}.dictionary must be one of {', '.join(ARUCO_DICTIONARIES)}; got {dic!r}")
        return cls(_path(d["file"], f"{w}.file", base, check), sx, sy, sq, mk, dic)


@dataclass(frozen=True)
class Camera:
    """How the image values relate to radiance.

    ``response``: "linear" (value - black_level is proportional to exposure),
    "debevec" (8-bit brackets: the response is recovered from the sample
    bracket by Debevec & Malik's method), or a (3, 256) table giving the
    relative exposure of each 8-bit value per channel.  Float images (EXR,
    .hdr, float .npy) are always taken as linear.  ``black_level`` (3,) and
    ``saturation_level`` are in the raw image values; a pixel at or above the
    saturation level in any channel is clipped.  ``saturation_level`` None
    means: the integer type's maximum, and no clipping for float images.
    """

    response: str | np.ndarray = "linear"
    black_level: np.ndarray = field(default_factory=lambda: np.zeros(3))
    saturation_level: float | None = None

    @classmethod
    def from_dict(cls, d: Any) -> "Camera":
        w = "capture.camera"
        d = _obj(d, w, {"response", "black_level", "saturation_level"})
        resp = d.get("response", "linear")
        if isinstance(resp, list):
            table = resp if (len(resp) == 3 and all(isinstance(x, list) for x in resp)) else [resp] * 3
            rows = []
            for c, row in enumerate(table):
                if not isinstance(row, list) or len(row) != 256:
                    raise ValueError(f"{w}.response as a table must be 256 numbers (or 3 lists of 256), got {type(row).__name__} of length {len(row) if isinstance(row, list) else '-'}")
                rows.append([_num(x, f"{w}.response[{c}][{i}]", lo=0.0) for i, x in enumerate(row)])
            arr = np.array(rows)
            if np.any(np.diff(arr, axis=1) < 0):
                raise ValueError(f"{w}.response table must be non-decreasing in the 8-bit value")
            arr.setflags(write=False)
            resp = arr
        elif resp not in ("linear", "debevec"):
            raise ValueError(f"{w}.response must be 'linear', 'debevec' or a table of 256 numbers, got {resp!r}")
        black = _rgb(d.get("black_level", 0.0), f"{w}.black_level")
        sat = d.get("saturation_level")
        if sat is not None:
            # image values are float32 at most (EXR, .npy) or 8/16-bit integers
            sat = _num(sat, f"{w}.saturation_level", lo=0.0, lo_open=True, hi=float(np.finfo(np.float32).max))
            if np.any(black >= sat):
                raise ValueError(f"{w}.black_level must be below saturation_level ({sat:g}), got {black.tolist()}")
        return cls(resp, black, sat)

    def to_dict(self) -> dict:
        resp = self.response if isinstance(self.response, str) else np.asarray(self.response).tolist()
        return {"response": resp, "black_level": self.black_level.tolist(), "saturation_level": self.saturation_level}


@dataclass(frozen=True)
class Geometry:
    """Camera and beam directions, degrees from the sample normal (metadata for the fit)."""

    view_angle_deg: float = 0.0
    incidence_angle_deg: float = 0.0


@dataclass(frozen=True)
class Analysis:
    """Optional overrides of the acquisition's defaults.

    ``r_max_mm``: outer radius of the profile (default: as far as the frame
    covers at least ``min_coverage`` of each annulus).  ``centre_px``: the
    incidence point (x, y) in pixels, skipping the automatic search.  Bin
    widths grow as ``log_step`` * r, clamped to [``min_bin_px``,
    ``max_bin_px``] pixel pitches (see :func:`layerlux.acquire.radial.bin_edges`).
    """

    r_max_mm: float | None = None
    centre_px: tuple[float, float] | None = None
    min_bin_px: float = 1.0
    max_bin_px: float = 4.0
    log_step: float = 0.08
    min_coverage: float = 0.25

    @classmethod
    def from_dict(cls, d: Any) -> "Analysis":
        w = "capture.analysis"
        d = _obj(d, w, {"r_max_mm", "centre_px", "min_bin_px", "max_bin_px", "log_step", "min_coverage"})
        r_max = d.get("r_max_mm")
        if r_max is not None:
            r_max = _num(r_max, f"{w}.r_max_mm", lo=0.0, lo_open=True, unit=" mm")
        c = d.get("centre_px")
        if c is not None:
            if not isinstance(c, list) or len(c) != 2:
                raise ValueError(f"{w}.centre_px must be a list [x, y] of pixel coordinates, got {c!r}")
            c = (_num(c[0], f"{w}.centre_px[0]"), _num(c[1], f"{w}.centre_px[1]"))
        lo = _num(d.get("min_bin_px", 1.0), f"{w}.min_bin_px", lo=0.25, hi=100.0)
        hi = _num(d.get("max_bin_px", 4.0), f"{w}.max_bin_px", lo=lo, hi=1000.0)
        step = _num(d.get("log_step", 0.08), f"{w}.log_step", lo=0.0, lo_open=True, hi=1.0)
        cov = _num(d.get("min_coverage", 0.25), f"{w}.min_coverage", lo=0.0, lo_open=True, hi=1.0)
        return cls(r_max, c, lo, hi, step, cov)

    def to_dict(self) -> dict:
        return {
            "r_max_mm": self.r_max_mm,
            "centre_px": None if self.centre_px is None else list(self.centre_px),
            "min_bin_px": self.min_bin_px,
            "max_bin_px": self.max_bin_px,
            "log_step": self.log_step,
            "min_coverage": self.min_coverage,
        }


#: the message for a capture that gives both or neither of the two ways to set the scale
_SCALE_FIELDS = (
    "capture must give exactly one of 'board' (a ChArUco board image in the sample plane) "
    "or 'pixel_pitch_mm' (mm per pixel on the sample plane)"
)


@dataclass(frozen=True)
class Capture:
    """One measurement: sample, optional white reference, flat field and dark, the scale, camera.

    The scale comes from exactly one of ``board`` (a ChArUco board: pitch and
    a homography for mild perspective) or ``pixel_pitch_mm`` (a pure scale,
    mm per pixel on the sample plane; perspective is then not corrected).
    ``white`` None: the profile is relative (scale unknown).  ``dark``: dark
    frame(s), subtracted pixel by pixel from every frame.  ``sample_eta``:
    the sample's refractive index, passed through to the profile.

    Build it with :meth:`from_json` (paths are resolved against the JSON
    file's folder and checked to exist) or :meth:`from_dict`.
    """

    sample: ImageSet
    white: WhiteReference | None
    board: Board | None
    camera: Camera = field(default_factory=Camera)
    flat: ImageSet | None = None
    geometry: Geometry = field(default_factory=Geometry)
    analysis: Analysis = field(default_factory=Analysis)
    name: str | None = None
    synthetic: dict | None = None
    source: Path | None = None
    dark: ImageSet | None = None
    pixel_pitch_mm: float | None = None
    sample_eta: float | None = None

    def __post_init__(self) -> None:
        if (self.board is None) == (self.pixel_pitch_mm is None):
            raise ValueError(f"{_SCALE_FIELDS}; got {'both' if self.board is not None else 'neither'}")

    @property
    def absolute(self) -> bool:
        """Whether the capture can give an absolute profile (it has a white reference)."""
        return self.white is not None

    @classmethod
    def from_dict(cls, d: Any, base_dir: str | os.PathLike = ".", *, check_files: bool = True, source: Path | None = None,
                  allow_outside: bool = False) -> "Capture":  # fmt: skip
        base = _Root(Path(base_dir), allow_outside)
        known = {"format", "name", "sample", "white", "flat", "dark", "board", "pixel_pitch_mm", "sample_eta",
                 "camera", "geometry", "analysis", "synthetic"}  # fmt: skip
        d = _obj(d, "capture", known, ("format", "sample"))
        if d["format"] != CAPTURE_FORMAT:
            raise ValueError(f"capture.format must be {CAPTURE_FORMAT!r}, got {d['format']!r}")
        has_board, has_pitch = d.get("board") is not None, d.get("pixel_pitch_mm") is not None
        if has_board == has_pitch:
            raise ValueError(f"{_SCALE_FIELDS}; got {'both' if has_board else 'neither'}")
        name = d.get("name")
        if name is not None:
            name = _str(name, "capture.name")
        sample = ImageSet.from_dict(d["sample"], "capture.sample", base, check_files)
        white = None
        if d.get("white") is not None:
            wd = d["white"]
            white_set = ImageSet.from_dict(wd, "capture.white", base, check_files, extra={"reflectance", "power_ratio"})
            if "reflectance" not in wd:
                raise ValueError("capture.white.reflectance is missing (the white standard's reflectance, e.g. 0.99)")
            rho = _rgb(wd["reflectance"], "capture.white.reflectance", lo=0.0, lo_open=True, hi=1.0)
            ratio = _num(wd.get("power_ratio", 1.0), "capture.white.power_ratio", lo=0.0, lo_open=True)
            white = WhiteReference(white_set, rho, ratio)
        flat = None
        if d.get("flat") is not None:
            flat = ImageSet.from_dict(d["flat"], "capture.flat", base, check_files)
        dark = None
        if d.get("dark") is not None:
            dd = d["dark"]
            if isinstance(dd, dict) and "file" in dd and "exposure_s" not in dd:
                # one dark frame without its own exposure: the sample's (its shortest, for a bracket)
                dd = dict(dd, exposure_s=sample.frames[0].exposure_s)
            dark = ImageSet.from_dict(dd, "capture.dark", base, check_files)
            if dark.is_bracket:
                want = sorted(f.exposure_s for f in sample.frames)
                got = sorted(f.exposure_s for f in dark.frames)
                if not (len(got) == len(want) and all(math.isclose(a, b, rel_tol=1e-6) for a, b in zip(got, want))):
                    raise ValueError(
                        f"capture.dark.bracket must have the sample's exposures {want} s (one dark frame per "
                        f"exposure), got {got} s; or give one dark frame as 'file' with its own exposure_s"
                    )
        board = Board.from_dict(d["board"], base, check_files) if has_board else None
        pitch = _num(d["pixel_pitch_mm"], "capture.pixel_pitch_mm", lo=MIN_PITCH_MM, hi=MAX_PITCH_MM, unit=" mm") if has_pitch else None
        eta = d.get("sample_eta")
        if eta is not None:
            eta = _num(eta, "capture.sample_eta", lo=ETA_RANGE[0], hi=ETA_RANGE[1])
        camera = Camera.from_dict(d.get("camera", {}))
        gd = _obj(d.get("geometry", {}), "capture.geometry", {"view_angle_deg", "incidence_angle_deg"})
        geometry = Geometry(
            _num(gd.get("view_angle_deg", 0.0), "capture.geometry.view_angle_deg", lo=0.0, hi=89.0, unit=" degrees"),
            _num(gd.get("incidence_angle_deg", 0.0), "capture.geometry.incidence_angle_deg", lo=0.0, hi=89.0, unit=" degrees"),
        )
        analysis = Analysis.from_dict(d.get("analysis", {}))
        syn = d.get("synthetic")
        if syn is not None and not isinstance(syn, dict):
            raise ValueError(f"capture.synthetic must be a JSON object, got {type(syn).__name__}")
        return cls(sample, white, board, camera, flat, geometry, analysis, name, syn, source, dark, pitch, eta)

    @classmethod
    def from_json(cls, path: str | os.PathLike, *, check_files: bool = True, allow_outside: bool = False) -> "Capture":
        """Read a capture file; its image paths are relative to its folder and must lie inside
        it (symbolic links resolved) unless ``allow_outside``."""
        path = Path(path)
        d = read_json_file(path, f"capture file {path}")
        try:
            return cls.from_dict(d, path.parent, check_files=check_files, source=path, allow_outside=allow_outside)
        except ValueError as exc:
            raise ValueError(f"capture file {path}: {exc}") from None

    def to_dict(self, base_dir: str | os.PathLike | None = None) -> dict:
        """The JSON form; paths relative to ``base_dir`` when given."""
        base = Path(base_dir) if base_dir is not None else None
        rel = (lambda p: os.path.relpath(p, base)) if base is not None else str
        d: dict[str, Any] = {"format": CAPTURE_FORMAT}
        if self.name is not None:
            d["name"] = self.name
        d["sample"] = self.sample.to_dict(base)
        if self.white is not None:
            white = self.white.images.to_dict(base)
            white["reflectance"] = self.white.reflectance.tolist()
            white["power_ratio"] = self.white.power_ratio
            d["white"] = white
        if self.flat is not None:
            d["flat"] = self.flat.to_dict(base)
        if self.dark is not None:
            d["dark"] = self.dark.to_dict(base)
        b = self.board
        if b is not None:
            d["board"] = {"file": rel(b.path), "squares_x": b.squares_x, "squares_y": b.squares_y,
                          "square_mm": b.square_mm, "marker_mm": b.marker_mm, "dictionary": b.dictionary}  # fmt: skip
        else:
            d["pixel_pitch_mm"] = self.pixel_pitch_mm
        if self.sample_eta is not None:
            d["sample_eta"] = self.sample_eta
        d["camera"] = self.camera.to_dict()
        d["geometry"] = {"view_angle_deg": self.geometry.view_angle_deg, "incidence_angle_deg": self.geometry.incidence_angle_deg}
        d["analysis"] = self.analysis.to_dict()
        if self.synthetic is not None:
            d["synthetic"] = self.synthetic
        return d

    def to_json(self, path: str | os.PathLike) -> str:
        """Write atomically; image paths are stored relative to the file's folder."""
        path = Path(path)
        text = json.dumps(self.to_dict(path.parent), indent=2, allow_nan=False) + "\n"
        write_text_atomic(path, text)
        return text
