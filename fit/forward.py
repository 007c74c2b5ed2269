"""Forward model of the measurement: what the camera sees of a beam-lit stack.

Units: r in mm, coefficients in mm^-1, angles in degrees where the name says
so (``*_deg``).  The measured quantity is that of
:class:`layerlux.acquire.RadialProfile`: Q(r) = pi L(r) / P_incident in mm^-2,
the radiance L towards the camera per unit beam power *incident* on the
sample, times pi.  Per-channel arrays are (3, n), channel first.

The physics (the radiance a point beam produces) is the profiles core's:
diffusion theory's radiance models live in
:mod:`layerlux.profiles.diffusion_radiance` (re-exported here).  This module
keeps the measurement around it: the beam, convolved with the point-source
response as a product with its Hankel transform B^(k) (closed form for its
piecewise-constant annuli), one inverse transform
(:class:`layerlux.profiles.hankel.HankelPlan`), and the average over each bin
with weight r dr (the annulus average that the pixel mean estimates).
"""

from __future__ import annotations


import numpy as np
import scipy.special

from layerlux.profiles.diffusion_radiance import (  # noqa: F401  (re-exported: the fit's radiance models)
    _FLOOR,
    RADIANCE_MODELS,
    SOURCES,
    dipole_fluence_hat,
    extended_source_hat,
    fresnel_moments,
    model_grid,
    multipole_fluence_hat,
    radiance,
    radiance_weights,
    surface_hat,
)
from layerlux.profiles.hankel import HankelPlan
from layerlux.profiles.layer import LayerStack
from layerlux.profiles.model import LAYER_MODELS, MODELS, models_used
from layerlux.profiles.model import radiance as model_radiance
from layerlux.profiles.model import radiance_peak

__all__ = [
    "RADIANCE_MODELS",
    "radiance_weights",
    "fresnel_moments",
    "dipole_fluence_hat",
    "extended_source_hat",
    "SOURCES",
    "multipole_fluence_hat",
    "surface_hat",
    "beam_hat",
    "ForwardModel",
    "radiance",
    "model_grid",
]

#: the exact model's beam convolution takes its far-field form (see ForwardModel._far_tail) beyond
#: TAIL_BEAM_RADII rms radii of the beam, from where it falls below TAIL_SWITCH of its peak: the two agree
#: within 0.1-0.4% at 10-30 rms radii (a 0.15 mm Gaussian beam on a plastic), while the transform's error
#: grows from ~0.3% at 1e-3 of the peak to 2-3% at 1e-4 and tens of % below 1e-5
TAIL_BEAM_RADII, TAIL_SWITCH = 20.0, 1e-3


def _beam_edges(r: np.ndarray) -> np.ndarray:
    """Edges of the annuli a binned beam is constant on: halfway between its radii, the first at 0."""
    edges = np.empty(r.size + 1)
    edges[0] = 0.0
    edges[1:-1] = 0.5 * (r[1:] + r[:-1])
    edges[-1] = r[-1] + (r[-1] - edges[-2]) if r.size > 1 else 2.0 * r[0]
    return edges


#: sub-annuli per ring of the reconstructed beam, and multiplicative passes of its reconstruction
BEAM_SUB, BEAM_PASSES = 16, 30


def ring_means_to_profile(edges_mm, means, *, sub: int = BEAM_SUB, passes: int = BEAM_PASSES):
    """A beam measured as ring means, as a continuous radial profile sampled on sub-annuli: (radii (n,), values
    (3, n), edges (n + 1,)), n = sub per ring.

    Taking each ring's mean as the beam's value all over the ring moves light
    outwards inside it (a Gaussian of 1/e^2 radius 0.15 mm falls to 0.61 of
    its peak across a first ring of 0.075 mm), which broadens the beam the
    model convolves with: the fitted plastic's model was 3% low in the first
    bin and 5% high at 0.2 mm at the true stack, against +2% / +1.3% with the
    true beam.  Here ln of the profile is piecewise linear in r^2 through a
    value at each ring's mean radius (a Gaussian is exactly that; extended to
    r = 0 along its first segment, flat beyond the last), its values found by
    multiplicative passes v <- v m / <v> until its ring means <v> are the
    measured m (rings at or below zero are held at 1e-12 of the peak and drawn
    as zero).
    """
    e = np.asarray(edges_mm, float)
    m = np.maximum(np.asarray(means, float), 0.0)
    n_ring = e.size - 1
    frac = (np.arange(sub) + 0.5) / sub
    fine_e = np.append((e[:-1, None] + np.diff(e)[:, None] * (np.arange(sub) / sub)[None, :]).ravel(), e[-1])
    fine_r = (e[:-1, None] + np.diff(e)[:, None] * frac[None, :]).ravel()
    area = np.pi * np.diff(fine_e**2)
    ring = np.repeat(np.arange(n_ring), sub)
    ring_area = np.bincount(ring, area, minlength=n_ring)
    # mean radius of each ring (area weighted): the nodes of the piecewise-linear profile
    nodes = np.bincount(ring, area * fine_r, minlength=n_ring) / ring_area
    u, un = fine_r**2, nodes**2

    def profile(vc):
        lv = np.log(vc)
        f = np.interp(u, un, lv)
        if vc.size > 1:  # below the first node: the first segment's line
            slope = (lv[1] - lv[0]) / (un[1] - un[0])
            f = np.where(u < un[0], lv[0] + slope * (u - un[0]), f)
        return np.exp(f)

    out = np.empty((m.shape[0], fine_r.size))
    for c in range(m.shape[0]):
        floor = 1e-12 * max(float(m[c].max()), 1e-300)
        vc = np.maximum(m[c], floor)
        for _ in range(passes):
            mean = np.bincount(ring, area * profile(vc), minlength=n_ring) / ring_area
            vc = np.maximum(vc * np.maximum(m[c], floor) / np.maximum(mean, 1e-300), floor)
        out[c] = np.where(profile(vc) > 2.0 * floor, profile(vc), 0.0)
    return fine_r, out, fine_e


def beam_hat(beam_r_mm, beam, k, edges_mm=None) -> np.ndarray:
    """Hankel transform B^(k) of a binned beam profile, normalised to B^(0) = 1, (3, nk).

    The beam (3, m) is taken as constant on annuli whose edges lie halfway
    between its radii (the first at 0), or on the annuli ``edges_mm`` (m + 1,)
    when given, and 2 pi int_a^b J0(k r) r dr = 2 pi [r J1(k r) / k]_a^b is
    exact on each.
    """
    r = np.asarray(beam_r_mm, dtype=float)
    b = np.asarray(beam, dtype=float)
    if r.ndim != 1 or r.size < 1 or b.shape != (3, r.size):
        raise ValueError(f"the beam must be (3, m) on m radii, got {b.shape} on {r.shape}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(b))):
        raise ValueError("the beam profile holds NaN or infinite values")
    if r.size > 1 and np.any(np.diff(r) <= 0):
        raise ValueError("beam_r_mm must be increasing")
    edges = _beam_edges(r) if edges_mm is None else np.asarray(edges_mm, float)
    k = np.asarray(k, dtype=float)
    kr = np.outer(edges, k)
    k_safe = np.where(k > 0, k, 1.0)[None, :]
    # r J1(k r) / k, whose k -> 0 limit is r^2 / 2
    prim = np.where(k[None, :] > 0, edges[:, None] * scipy.special.j1(kr) / k_safe, 0.5 * edges[:, None] ** 2)
    ring = 2.0 * np.pi * np.diff(prim, axis=0)  # (m, nk)
    area = np.pi * np.diff(edges**2)  # the k = 0 limit
    power = b @ area
    if not np.all(power > 0):
        raise ValueError(f"the beam profile must carry positive power in every channel, got {power.tolist()}")
    return (b @ ring) / power[:, None]


class ForwardModel:
    """A plan for predicting a profile's bins from a stack: Q averaged over each bin, (3, n_bins).

    Built once per fit (grid, Hankel plan, beam transform); :meth:`predict`
    is then a pure function of the stack.

    Parameters
    ----------
    r_lo_mm, r_hi_mm : (n,) float
        Bin edges, mm.
    beam_r_mm, beam : (m,), (3, m), optional
        The beam profile (any normalisation; it is renormalised to unit
        power).  None: a point beam.
    beam_edges_mm : (m + 1,), optional
        The rings the beam's values are means over (an acquired beam's bins):
        the beam is then rebuilt as a continuous profile with those ring means
        (:func:`ring_means_to_profile`) instead of being taken as constant on each ring.
    view_angle_deg : float
        Camera angle from the normal, degrees.
    aperture_deg : float
        Half-angle of the cone of exit directions a pixel averages (a camera on
        the normal only; 0 for a real camera, whose pupil subtends a degree or
        two; a synthetic capture's Monte Carlo exit bin, 15 degrees by default).
        Used by the exact model only.
    model : {"auto", "exact", "diffusion"}
        The profiles core's model (:func:`layerlux.profiles.models_used`):
        where it is exact (a half-space), Q(r) is
        :func:`layerlux.profiles.radiance` with its single scattering, and
        the light leaving exactly at the entry point
        (:func:`layerlux.profiles.radiance_peak`) is convolved with the beam as
        a delta function; elsewhere the diffusion radiance below.
    radiance_model : {"kp", "exitance", "lambertian"}
        Diffusion's radiance model (:mod:`layerlux.profiles.diffusion_radiance`).
    layer_model : {"auto", "diffusion", "thin"}
        Passed to the profiles core.
    source : {"point", "extended"}
        See :func:`surface_hat`.
    r_min_mm : float, optional
        Low end of the model grid; default 1e-4 mm, which resolves stacks with
        mean free paths down to 0.01 mm (sigma_t' up to 100 mm^-1) without a
        beam.  Choose 1e-3 of the smallest mean free path for denser media.
    packets : int, optional
        Monte Carlo packets per channel of the layered exact model (default
        :data:`layerlux.profiles.layered_mc.DEFAULT_PACKETS`).
    """

    def __init__(
        self,
        r_lo_mm,
        r_hi_mm,
        *,
        beam_r_mm=None,
        beam=None,
        view_angle_deg: float = 0.0,
        aperture_deg: float = 0.0,
        model: str = "auto",
        radiance_model: str = "exitance",
        layer_model: str = "auto",
        source: str = "point",
        r_min_mm: float | None = None,
        packets: int | None = None,
        beam_edges_mm=None,
    ):
        lo = np.asarray(r_lo_mm, dtype=float)
        hi = np.asarray(r_hi_mm, dtype=float)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.size < 1:
            raise ValueError(f"r_lo_mm and r_hi_mm must be 1-D of the same length, got {lo.shape} and {hi.shape}")
        if np.any(lo < 0) or np.any(hi <= lo) or not np.all(np.isfinite(hi)):
            raise ValueError("bins must have 0 <= r_lo_mm < r_hi_mm < inf")
        if radiance_model not in RADIANCE_MODELS:
            raise ValueError(f"radiance model must be one of {RADIANCE_MODELS}, got {radiance_model!r}")
        if layer_model not in LAYER_MODELS:
            raise ValueError(f"layer_model must be one of {LAYER_MODELS}, got {layer_model!r}")
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        self.model = model
        self.packets = packets
        #: the seeds whose layered Monte Carlo models are averaged (None: seed 0 alone); a fit changes them to
        #: measure the model's noise and to fit the mean of several
        self.seeds: tuple[int, ...] | None = None
        if not (0.0 <= aperture_deg < 90.0) or (aperture_deg > 0 and view_angle_deg != 0):
            raise ValueError(f"aperture_deg must be in [0, 90) degrees, and 0 for an oblique camera, got {aperture_deg!r}")
        self.aperture_deg = float(aperture_deg)
        self.source = source
        radiance_weights(1.3, view_angle_deg)  # validates the angle
        self.r_lo_mm, self.r_hi_mm = lo.copy(), hi.copy()
        self.view_angle_deg = float(view_angle_deg)
        self.radiance_model = radiance_model
        self.layer_model = layer_model
        self.r_mm = model_grid(float(hi.max()), r_min_mm=1e-4 if r_min_mm is None else r_min_mm)
        self.plan = HankelPlan(self.r_mm)
        self.k = self.plan.k
        b_edges = None
        if beam is not None and beam_edges_mm is not None:
            be = np.asarray(beam_edges_mm, float)
            if be.shape != (np.asarray(beam_r_mm).size + 1,) or np.any(np.diff(be) <= 0) or be[0] != 0.0:
                raise ValueError(f"beam_edges_mm must be the {np.asarray(beam_r_mm).size + 1} increasing ring edges "
                                 f"of the beam from 0, got {be.shape}")  # fmt: skip
            beam_r_mm, beam, b_edges = ring_means_to_profile(be, beam)
        self.beam_hat = None if beam is None else beam_hat(beam_r_mm, beam, self.k, b_edges)
        if beam is not None:
            # the beam's power on each of its annuli (as beam_hat takes them), per channel
            br = np.asarray(beam_r_mm, dtype=float)
            w = np.asarray(beam, dtype=float) * np.pi * np.diff((_beam_edges(br) if b_edges is None else b_edges) ** 2)[None, :]
            self._beam_r, self._beam_w = br, w / w.sum(axis=1, keepdims=True)
            self.beam_rms_mm = float(np.sqrt(np.max(self._beam_w @ br**2)))
        # cumulative energy int_0^r Q r' dr' by the trapezoid rule in ln r (Q r^2 d ln r),
        # plus the disc below the grid where Q is flat
        self._dln = self.plan.dln
        self._area = 0.5 * (hi**2 - lo**2)
        self.n_evaluations = 0

    def point_hat(self, stack: LayerStack) -> np.ndarray:
        """Q^(k) of a point beam on the plan's frequencies, (3, nk)."""
        w_phi, w_j = radiance_weights(stack.layers[0].eta, self.view_angle_deg, self.radiance_model)
        phi, j = surface_hat(stack, self.k, layer_model=self.layer_model, source=self.source)
        return w_phi * phi + w_j * j if w_phi else w_j * j

    def served_by(self, stack: LayerStack) -> str:
        """The profiles core's model for this stack (:func:`layerlux.profiles.models_used`), as the fit uses it.

        A layered stack is served by the reweighted Monte Carlo histories under
        "auto" as under "exact": new coefficients and thicknesses are a
        reweighting of the same histories, and a fresh simulation is paid only
        when a step outgrows them.
        """
        return models_used(stack, self.model)[0][0]

    def is_exact(self, stack: LayerStack) -> bool:
        """Whether the profiles core serves this stack with its exact model in this fit."""
        return self.served_by(stack).startswith("exact")

    def describe(self, stack: LayerStack) -> str:
        """Which physics made the prediction, for the fit's record."""
        used = self.served_by(stack)
        if used == "exact (tables)":
            return "exact (tables: tabulated Monte Carlo with single scattering)"
        if used.startswith("exact"):
            return "exact (Monte Carlo: reweighted histories, closed-form single scattering of the top layer)"
        return (f"diffusion ({self.radiance_model} radiance, {self.layer_model} layers, {self.source} source)"
                + (f"; {used}" if used != "diffusion" else ""))  # fmt: skip

    def profile_and_peak(self, stack: LayerStack, channels=None) -> tuple[np.ndarray, np.ndarray]:
        """(Q(r) on the model grid ``self.r_mm``, (3, N); the part left at r = 0, (3,)), beam included when given.

        With a beam the peak is convolved into Q (it returns zeros); without
        one it stays apart (int Q dA of a delta at r = 0).  ``channels``: only
        these are wanted (a part of a separable fit); a half-space from the
        tables then computes only them, and the rows of the others repeat the
        first wanted one.
        """
        used = self.served_by(stack)
        if used.startswith("exact"):
            ang = dict(view_deg=self.view_angle_deg, cone_deg=self.aperture_deg, model="exact")
            peak = radiance_peak(stack, **ang)
            chans = tuple(range(3)) if channels is None else tuple(sorted(channels))
            if len(chans) < 3 and used == "exact (tables)":
                from layerlux.profiles.model import _exact_layer, _tables_radiance

                _, layer, eta, _ = _exact_layer(stack, "exact", 0.02)
                Q = _tables_radiance(layer, eta, self.r_mm, self.view_angle_deg, self.aperture_deg, chans)
            else:
                chans = (0, 1, 2)
                seeds = (0,) if self.seeds is None or used != "exact (Monte Carlo)" else self.seeds
                Q = model_radiance(stack, self.r_mm, **ang, packets=self.packets, seed=seeds[0])
                for s in seeds[1:]:
                    Q = Q + model_radiance(stack, self.r_mm, **ang, packets=self.packets, seed=s)
                Q = Q / len(seeds)
            if self.beam_hat is None:
                Q, pk = np.maximum(Q, _FLOOR * np.max(Q, axis=-1, keepdims=True)), peak
            else:
                rows = list(chans)
                F = (self.plan.forward(Q) + peak[rows, None]) * self.beam_hat[rows]
                Q, pk = self._far_tail(Q, self.plan.inverse(F), chans), np.zeros(3)
            if len(chans) == 3:
                return Q, pk
            out = np.repeat(Q[:1], 3, axis=0)
            out[list(chans)] = Q
            return out, pk
        else:
            F = self.point_hat(stack)
            if self.beam_hat is not None:
                F = F * self.beam_hat
        Q = self.plan.inverse(F)
        # below ~1e-9 of the peak the inverse transform is at its error floor
        # (profiles.model._clip_negative): hold the model there, so that its log
        # has no cliffs where a fit explores parameters far from the data
        return np.maximum(Q, _FLOOR * np.max(Q, axis=-1, keepdims=True)), np.zeros(3)

    def _far_tail(self, Q: np.ndarray, Qc: np.ndarray, channels=(0, 1, 2)) -> np.ndarray:
        """The beam-convolved exact profile Qc with its far tail computed from the point-beam profile Q.

        The transform pair's result has a floor of about 1e-6 of the peak
        (its tail below that moves with the grid: 1.5% at 1e-5 of the peak,
        70% at 3.5e-6, between grids starting at 1e-4 and 2e-4 mm).  Far from
        a compact beam (r beyond TAIL_BEAM_RADII rms radii of it) the
        convolution of a profile with local log slope -s is
        Q(r) int B(b) I0(s b) dA(b) to O((b / r)^2) (the azimuthal mean of
        e^(s b cos phi)), so there, from where Qc falls below TAIL_SWITCH of
        its peak, that product is used.
        """
        from scipy.special import i0

        r = self.r_mm
        out = Qc.copy()
        for c in range(Q.shape[0]):
            top = float(np.max(Qc[c]))
            far = np.nonzero((r > TAIL_BEAM_RADII * self.beam_rms_mm) & (Qc[c] < TAIL_SWITCH * top) & (Q[c] > 0))[0]
            if far.size:
                j = int(far[0])
                with np.errstate(divide="ignore"):
                    slope = -np.gradient(np.log(np.maximum(Q[c, j:], 1e-300)), r[j:]) if r.size - j > 1 else np.zeros(1)
                # a slope beyond 50 / (the beam's outer radius) only occurs where Q has fallen to nothing
                s_cap = np.clip(np.nan_to_num(slope, nan=0.0, posinf=0.0), 0.0, 50.0 / float(self._beam_r[-1]))
                # the factor follows the slope, which bends slowly: computed on 64 of the radii, interpolated
                k = np.unique(np.linspace(0, s_cap.size - 1, min(64, s_cap.size)).astype(int))
                factor = np.interp(r[j:], r[j:][k], i0(np.outer(s_cap[k], self._beam_r)) @ self._beam_w[channels[c]])
                out[c, j:] = Q[c, j:] * factor
        return np.maximum(out, _FLOOR * np.max(out, axis=-1, keepdims=True))

    def profile(self, stack: LayerStack) -> np.ndarray:
        """Q(r) on the model grid ``self.r_mm`` (beam included when given), (3, N); without the r = 0 peak."""
        return self.profile_and_peak(stack)[0]

    def predict(self, stack: LayerStack, channels=None) -> np.ndarray:
        """Q averaged over each bin with weight r dr, (3, n_bins), mm^-2 per unit incident power.

        ``channels``: only these rows are wanted (:meth:`profile_and_peak`)."""
        self.n_evaluations += 1
        Q, peak = self.profile_and_peak(stack, channels)
        return self.bin_average(Q, peak)

    def bin_average(self, Q: np.ndarray, peak: np.ndarray | None = None) -> np.ndarray:
        r = self.r_mm
        g = Q * r**2
        cum = np.empty_like(Q)
        cum[:, 0] = 0.5 * Q[:, 0] * r[0] ** 2
        cum[:, 1:] = cum[:, :1] + np.cumsum(0.5 * self._dln * (g[:, 1:] + g[:, :-1]), axis=1)
        out = np.empty((Q.shape[0], self.r_lo_mm.size))
        for c in range(Q.shape[0]):
            # below the grid, the cumulative energy is that of a flat disc
            def at(x, c=c):
                inside = np.interp(x, r, cum[c])
                return np.where(x < r[0], 0.5 * Q[c, 0] * x**2, inside)

            out[c] = (at(self.r_hi_mm) - at(self.r_lo_mm)) / self._area
        if peak is not None and np.any(peak > 0):
            # a delta at r = 0 holding int Q dA = peak: int Q r dr = peak / (2 pi) for every bin from 0
            out += np.where(self.r_lo_mm <= 0.0, 1.0, 0.0)[None, :] * (peak[:, None] / (2.0 * np.pi)) / self._area
        return out


