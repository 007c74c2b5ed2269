"""Appearance parameters: a designer's colour and translucency distance <-> sigma_a, sigma_s'.

A designer thinks of a translucent layer as "this colour, this translucent";
the transport needs sigma_a and sigma_s' per channel.  For a half-space both
appearance quantities are exact functions of the coefficients, so the map is
inverted exactly (per channel, by root finding on the model itself), not
fitted empirically as Christensen & Burley's approximation is:

colour
    The total diffuse reflectance of the layer as a half-space, per unit power
    *entering* its surface, under a normally incident narrow beam: exactly
    :func:`layerlux.profiles.total_reflectance` (single and multiple
    scattering; the specular glint of the surface is not part of it).  For a
    half-space it depends only on the reduced albedo a' = sigma_s' /
    (sigma_a + sigma_s'), the index and g, and rises monotonically with a'
    from 0 to its value at a' = 1 (about 0.9999 under the exact model: the
    tables' truncation).
distance, one of :data:`DISTANCES`
    ``"mfp"``: the transport mean free path 1 / (sigma_a + sigma_s'), mm;
    ``"spread"``: the median exit radius, mm, the radius of the disc around
    the beam through which half of that diffuse reflectance leaves.  Both
    scale every length of a half-space together (its profile is a function of
    r / mfp and a'), so once the colour fixes a' the distance fixes the scale.

Units: mm and mm^-1; colours linear (the sRGB curve of IEC 61966-2-1 in
:func:`srgb_to_linear`).  Arrays are (3,), R G B.

How it is computed: per (index, g, model) the colour R(a') is tabulated once
(97 model evaluations, about 35 ms under the exact model) on a grid in
u = sqrt(1 - a'), where R is nearly linear near a' = 1, and interpolated by a
cubic spline for the starting point; Newton steps on
:func:`~layerlux.profiles.total_reflectance` itself then polish a' until the
colour is within :data:`COLOUR_TOLERANCE`.  The spread in mfp depends on a'
alone and is measured on the model's own profile at unit mfp (the exact
model's profile carries the tables' noise, about 0.3 % in the median at
g = 0.8, which no smooth tabulation could follow), so the round trip is exact
by construction and :mod:`tests.test_appearance` checks the spread against an
independent Monte Carlo instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .layer import MAX_COEFFICIENT, MIN_SIGMA_S_PRIME, Layer, LayerStack

__all__ = [
    "DISTANCES",
    "APPEARANCE_MODELS",
    "COLOUR_TOLERANCE",
    "Appearance",
    "coefficients",
    "appearance",
    "layer_from_appearance",
    "colour_range",
    "srgb_to_linear",
    "linear_to_srgb",
    "parse_colour",
]

#: the translucency distances a designer may give (see the module notes)
DISTANCES = ("mfp", "spread")
#: "exact": the tabulated Monte Carlo half-space (eta in [1, 2], g in [0, 0.95]);
#: "diffusion": the dipole (any index and g); "auto": exact where its tables reach, else diffusion
APPEARANCE_MODELS = ("exact", "diffusion", "auto")
#: the colour's round trip, absolute (a colour is in [0, 1]; 1e-3 is the issue's bound, the polish reaches 1e-7)
COLOUR_TOLERANCE = 1e-7
#: the fraction of the diffuse reflectance inside the spread radius
SPREAD_FRACTION = 0.5
#: radii (in mfp) on which the spread is found: 24 per decade from 1e-4 to _SPREAD_REACH (the cumulative is
#: interpolated by a monotone cubic in ln r: within 2e-5 of a 60-per-decade grid from 1e-5, over eta 1-2, g 0-0.9)
_SPREAD_REACH = 100.0
_SPREAD_GRID = np.geomspace(1e-4, _SPREAD_REACH, 145)


def srgb_to_linear(c) -> np.ndarray:
    """IEC 61966-2-1 decoding of sRGB values in [0, 1]."""
    c = np.asarray(c, dtype=float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x) -> np.ndarray:
    """IEC 61966-2-1 encoding of linear values in [0, 1]."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def parse_colour(text: str, name: str = "colour") -> tuple[np.ndarray, bool]:
    """(values (3,), is_srgb) from "0.8,0.3,0.2" (linear unless told) or "#cc4d33" (always sRGB)."""
    if not isinstance(text, str):
        raise ValueError(f"{name} must be text such as 0.8,0.3,0.2 or #cc4d33, got {text!r}")
    s = text.strip()
    if s.startswith("#"):
        h = s[1:]
        if len(h) != 6 or any(ch not in "0123456789abcdefABCDEF" for ch in h):
            raise ValueError(f"{name} must be #rrggbb with six hex digits, got {text!r}")
        return np.array([int(h[i : i + 2], 16) / 255.0 for i in (0, 2, 4)]), True
    parts = [p.strip() for p in s.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{name} must be 1 or 3 numbers separated by commas, or #rrggbb, got {text!r}") from None
    if len(vals) not in (1, 3) or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} must be 1 or 3 finite numbers separated by commas, or #rrggbb, got {text!r}")
    return np.array(vals * 3 if len(vals) == 1 else vals), False


# -- validation ----------------------------------------------------------------------
def _three(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a number or 3 finite numbers (R, G, B), got {value!r}")
    return v


def _check_model(model: str) -> None:
    if model not in APPEARANCE_MODELS:
        raise ValueError(f"model must be one of {', '.join(APPEARANCE_MODELS)}; got {model!r}")


def _check_distance(distance: str) -> None:
    if distance not in DISTANCES:
        raise ValueError(f"distance must be one of {', '.join(DISTANCES)}; got {distance!r}")


def _resolve_model(model: str, eta: float, g: float) -> str:
    """"exact" or "diffusion" for this index and g (a clear error where the exact tables do not reach)."""
    from . import exact

    _check_model(model)
    inside = exact.in_range(eta, g)
    if model == "auto":
        return "exact" if inside else "diffusion"
    if model == "exact" and not inside:
        (e0, e1), (g0, g1) = exact._ranges()
        raise ValueError(f"the exact model's tables hold eta in [{e0:g}, {e1:g}] and g in [{g0:g}, {g1:g}], "
                         f"got eta {eta:g}, g {g:g}; use model 'diffusion' or 'auto'")  # fmt: skip
    return model


# -- the model at unit mean free path ------------------------------------------------
def _halfspace(ap: np.ndarray, eta: float, g: float) -> LayerStack:
    """Half-spaces of reduced albedo ap (3,) at unit transport mean free path."""
    ap = np.clip(ap, MIN_SIGMA_S_PRIME, 1.0)
    return LayerStack((Layer(1.0 - ap, ap, eta, math.inf, g),))


def _colour_of(ap: np.ndarray, eta: float, g: float, model: str) -> np.ndarray:
    from .model import total_reflectance

    return total_reflectance(_halfspace(ap, eta, g), model=model)


def _spread_of(ap: np.ndarray, eta: float, g: float, model: str, total: np.ndarray | None = None) -> np.ndarray:
    """Median exit radius in mfp for 3 reduced albedos, from the model's own profile.

    The median is always a few mfp (about 0.2 at a' -> 0, about 3 at a' = 1,
    where R(r) falls like r^-3 and the light beyond r goes like 1 / r), so the
    profile is needed out to :data:`_SPREAD_REACH` only; the whole is the
    model's total reflectance (which the profile's integral matches to 1e-4).
    """
    from scipy.interpolate import PchipInterpolator

    from .model import reflectance, total_reflectance

    stack = _halfspace(ap, eta, g)
    if total is None:
        total = total_reflectance(stack, model=model)
    r = _SPREAD_GRID
    R = reflectance(stack, r, model=model)
    w = 2.0 * np.pi * r**2 * R
    cum = np.concatenate([np.zeros((3, 1)), np.cumsum(0.5 * (w[:, 1:] + w[:, :-1]) * np.diff(np.log(r)), axis=1)], 1)
    cum += np.pi * r[0] ** 2 * R[:, :1]  # the disc inside the grid's first radius
    out = np.empty(3)
    lr = np.log(r)
    for c in range(3):
        half = SPREAD_FRACTION * float(total[c])
        k = int(np.searchsorted(cum[c], half))
        if k >= r.size:  # not expected (the median is below 9 mfp for eta 1-2); never extrapolate silently
            raise ValueError(f"the median exit radius lies beyond {_SPREAD_REACH:g} mean free paths "
                             f"(reduced albedo {ap[c]:.6g}, eta {eta:g}, g {g:g})")  # fmt: skip
        k = max(k, 2)
        # the monotone cubic through the four points around the crossing, solved for ln r
        j = slice(max(k - 2, 0), min(k + 2, r.size))
        roots = PchipInterpolator(lr[j], cum[c, j]).solve(half, extrapolate=False)
        roots = roots[(roots >= lr[k - 1]) & (roots <= lr[k])]
        out[c] = math.exp(float(roots[0]) if roots.size else lr[k])
    return out


def _evaluate(fn, ap: np.ndarray, eta: float, g: float, model: str) -> np.ndarray:
    """fn on any number of albedos, three at a time (the channels of one layer)."""
    out = np.empty(ap.size)
    for i in range(0, ap.size, 3):
        chunk = ap[i : i + 3]
        pad = np.concatenate([chunk, np.repeat(chunk[-1:], 3 - chunk.size)])
        out[i : i + chunk.size] = fn(pad, eta, g, model)[: chunk.size]
    return out


@dataclass(frozen=True)
class _ColourCurve:
    """The colour R of a half-space against u = sqrt(1 - a'), for one (eta, g, model)."""

    spline: object  # CubicSpline of R(u)
    fine_u: np.ndarray  # a fine grid of u and R on it, for the starting point of the inversion
    fine_R: np.ndarray
    colour_max: float  # R at a' = 1
    colour_min: float  # R at the smallest a' a layer may have


def _quiet(fn, *args):
    import warnings

    from .model import ProfileValidityWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ProfileValidityWarning)  # the multipole's negative lobes (diffusion only)
        return fn(*args)


@lru_cache(maxsize=64)
def _colour_curve(eta: float, g: float, model: str) -> _ColourCurve:
    """97 nodes on [0, 1], denser at both ends (about 35 ms under the exact model)."""
    from scipy.interpolate import CubicSpline

    u = 0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, 97))
    R = _quiet(_evaluate, _colour_of, 1.0 - u**2, eta, g, model)
    spline = CubicSpline(u, R)
    fine = np.linspace(0.0, 1.0, 2049)
    low = float(_quiet(_colour_of, np.full(3, MIN_SIGMA_S_PRIME), eta, g, model)[0])
    return _ColourCurve(spline, fine, spline(fine), float(R[0]), low)


def colour_range(eta: float, g: float = 0.0, *, model: str = "exact") -> tuple[float, float]:
    """(darkest, brightest) colour a half-space of this index and g can have (linear, per entering power)."""
    m = _resolve_model(model, float(eta), float(g))
    c = _colour_curve(float(eta), float(g), m)
    return c.colour_min, c.colour_max


def _albedo_for(colour: np.ndarray, eta: float, g: float, model: str) -> tuple[np.ndarray, np.ndarray]:
    """(a', its colour): the reduced albedo per channel whose total reflectance is ``colour`` (spline start,
    Newton polish on the model), and the model's colour there (within COLOUR_TOLERANCE of ``colour``)."""
    c = _colour_curve(eta, g, model)
    # R decreases with u: invert on the fine grid, then Newton in u on the model itself
    u = np.interp(-colour, -c.fine_R, c.fine_u)
    for _ in range(8):
        R = _colour_of(1.0 - u**2, eta, g, model)
        err = R - colour
        if np.all(np.abs(err) <= COLOUR_TOLERANCE):
            break
        slope = c.spline(u, 1)
        slope = np.where(np.abs(slope) > 1e-12, slope, -1e-12)
        u = np.clip(u - err / slope, 0.0, 1.0)
    return 1.0 - u**2, R


def coefficients(colour, distance_mm, *, eta: float, g: float = 0.0, distance: str = "mfp",
                 model: str = "exact") -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(sigma_a, sigma_s') in mm^-1, (3,) each, of the half-space with this appearance.

    ``colour``: linear total diffuse reflectance per channel (one number or
    three), inside :func:`colour_range`; ``distance_mm``: the ``distance``
    (:data:`DISTANCES`) per channel, > 0 mm.
    """
    from .layer import ETA_RANGE, _real

    _check_distance(distance)
    eta = _real(eta, "eta")
    if not ETA_RANGE[0] <= eta <= ETA_RANGE[1]:
        raise ValueError(f"eta must be a refractive index in [{ETA_RANGE[0]:g}, {ETA_RANGE[1]:g}], got {eta!r}")
    g = _real(g, "g")
    if not -1.0 < g < 1.0:
        raise ValueError(f"g must be in (-1, 1), got {g!r}")
    m = _resolve_model(model, eta, g)
    col = _three(colour, "colour")
    d = _three(distance_mm, f"{distance} distance (mm)")
    if np.any(d <= 0):
        raise ValueError(f"{distance} distance must be > 0 mm in every channel, got {d.tolist()}")
    c = _colour_curve(eta, g, m)
    for k in range(3):
        if not c.colour_min <= col[k] <= c.colour_max:
            raise ValueError(
                f"colour[{'rgb'[k]}] must be in [{c.colour_min:.3g}, {c.colour_max:.6f}] for eta {eta:g}, g {g:g} "
                f"(the darkest and brightest a half-space can be under the {m} model), got {col[k]:g}"
            )
    ap, colour_of_ap = _albedo_for(col, eta, g, m)
    if distance == "mfp":
        mfp = d
    else:  # the spread in mfp depends on a' alone: measured on the model's profile at unit mfp
        mfp = d / _quiet(_spread_of, ap, eta, g, m, colour_of_ap)
    sigma_t = 1.0 / mfp
    sa, ssp = (1.0 - ap) * sigma_t, ap * sigma_t
    for name, v in (("sigma_a", sa), ("sigma_s_prime", ssp)):
        if np.any(v > MAX_COEFFICIENT):
            raise ValueError(f"{distance} distance {d.min():g} mm is too short: it needs {name} "
                             f"{v.max():.3g} mm^-1, above the limit {MAX_COEFFICIENT:g}")  # fmt: skip
    if np.any(ssp < MIN_SIGMA_S_PRIME):
        raise ValueError(f"{distance} distance {d.max():g} mm is too long for this colour: it needs sigma_s_prime "
                         f"{ssp.min():.3g} mm^-1, below the limit {MIN_SIGMA_S_PRIME:g}")  # fmt: skip
    return sa, ssp


@dataclass(frozen=True)
class Appearance:
    """What a layer looks like as a half-space: ``colour`` (3,), linear; ``mfp_mm`` and ``spread_mm`` (3,);
    ``model``, the model that computed them."""

    colour: np.ndarray
    mfp_mm: np.ndarray
    spread_mm: np.ndarray
    model: str

    def to_dict(self) -> dict:
        return {
            "colour_linear": self.colour.tolist(),
            "colour_srgb": linear_to_srgb(self.colour).tolist(),
            "mfp_mm": self.mfp_mm.tolist(),
            "spread_mm": self.spread_mm.tolist(),
            "model": self.model,
        }


def appearance(layer: Layer, *, model: str = "exact", spread: bool = True) -> Appearance:
    """The appearance of ``layer`` as a half-space (its thickness ignored): the forward map.

    Both come from the model itself (the spread from its profile, as the
    inversion measures it).  About 1 ms, plus a few ms for the spread
    (``spread=False`` leaves it NaN).
    """
    if not isinstance(layer, Layer):
        raise ValueError(f"layer must be a Layer, got {type(layer).__name__}")
    m = _resolve_model(model, layer.eta, layer.g)
    ap = layer.albedo_prime
    mfp = layer.mfp
    colour = _quiet(_colour_of, ap, layer.eta, layer.g, m)
    # the spread costs a profile (a few ms); without it, NaN
    s = _quiet(_spread_of, ap, layer.eta, layer.g, m, colour) if spread else np.full(3, np.nan)
    return Appearance(np.asarray(colour, float), mfp, s * mfp, m)


def layer_from_appearance(colour, distance_mm, *, eta: float, g: float = 0.0, distance: str = "mfp",
                          model: str = "exact", thickness: float = math.inf, name: str | None = None) -> Layer:  # fmt: skip
    """A :class:`Layer` with the coefficients of :func:`coefficients`."""
    sa, ssp = coefficients(colour, distance_mm, eta=eta, g=g, distance=distance, model=model)
    return Layer(sa, ssp, eta, thickness, g, name)
