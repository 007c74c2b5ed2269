"""`fit_profile`: from a measured RadialProfile and a template stack to a FitResult.

Units: mm, mm^-1; the profile's Q in mm^-2 per unit incident power.

Steps:

1. choose the free parameters (default: sigma_a and sigma_s' per channel of
   a semi-infinite layer) and their bounds (:mod:`layerlux.fit.params`), check
   that the template's values lie inside them;
2. select the bins that are fitted (:func:`layerlux.fit.objective.select_bins`)
   and check there are enough;
3. build the forward model on the profile's bins and beam
   (:class:`layerlux.fit.forward.ForwardModel`);
4. split the coordinates into independent parts: channels that share no free
   parameter (nor a shared scale) are fitted one at a time, which keeps the
   global stage low-dimensional (a semi-infinite RGB fit is three 2-D fits);
5. run the global and local stages on each part (:mod:`layerlux.fit.optimize`);
   then (5b) drop the bins within ``r_min_mfp`` transport mean free paths of
   the beam, as the fit puts them, and refine locally until that window
   settles;
   A template the layered Monte Carlo serves goes another way (5c): short
   rounds from several coat thicknesses (:func:`_thickness_starts`), rounds
   on histories centred at the best point so far, each kept only where fresh
   histories at its end confirm it (:func:`_centred_rounds`), and the same
   rounds on the mean of :data:`MC_SEEDS` seeds' models;
6. the Jacobian at the optimum gives the uncertainties and correlations
   (:mod:`layerlux.fit.result`); for a layered Monte Carlo fit they also hold
   what the model's own noise moves the optimum by (:func:`_seed_covariance`);
   warn about unconstrained parameters and parameters at a bound.

Bad input raises ValueError naming the problem; a fit that does not
converge returns ``success=False`` with the reason.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from layerlux.acquire.radial import RadialProfile
from layerlux.profiles.layer import Layer, LayerStack
from layerlux.profiles.layered_mc import FewEffective

from .choices import MC_PACKETS_RANGE
from .forward import RADIANCE_MODELS, SOURCES, ForwardModel
from .objective import GLOBAL_LOG_FLOOR, MIN_SNR, Objective, select_bins
from .optimize import GLOBAL_ALGORITHMS, LM_REFUSED, LOCAL_ALGORITHMS, minimise
from .params import CHANNELS, Parameterisation, parse_free
from .result import UNCONSTRAINED_ETA_SIGMA, UNCONSTRAINED_LOG_SIGMA, FitResult, FitWarning, covariance

__all__ = ["fit_profile", "default_template", "is_absolute", "capture_aperture_deg", "JACOBIAN_STEP"]

#: central-difference step of the Jacobian in the coordinates theta (log or eta)
JACOBIAN_STEP = 1e-4
#: a coordinate this close to a bound (in unit-cube terms) is "at the bound"
_AT_BOUND = 1e-4
#: the fit is statistically acceptable when chi^2 is below the (1 - CHI2_P_MIN) point of the chi^2
#: distribution with its degrees of freedom, i.e. its p-value is at least CHI2_P_MIN
CHI2_P_MIN = 1e-3
#: at most this many passes of fit and mean-free-path window
_WINDOW_PASSES = 4


#: the default global stage of a stack the layered Monte Carlo serves.  An nlopt global search's trials lie far
#: from one another, so nearly every one is a fresh simulation (0.3-10 s per channel, more where a trial's walks
#: are long: a base of sigma_a 1e-5 mm^-1 takes ~2500 events a packet); CRS2 at 3e4 packets did not finish the
#: demo's coated sample in 15 minutes.  A local stage from a generic template (coat 0.5 mm, 0.01 / 1 mm^-1,
#: base 0.1 / 1) reached the truth's basin there (BOBYQA on an earlier state of the model: coat sigma_s' +1.9%,
#: thickness +2.4%, 368 evaluations); diffusion's optimum as the start led to another basin (reduced chi^2 74).
#: Without a global stage the result depends on the start (benchmarks/reports/fit_layered_exact.md): a 0.15-mfp
#: coat (0.05 mm) fitted from 0.5 mm ended at 0.38 mm in another basin.  The default is therefore a multi-start
#: over the one coordinate that selects the basin, the coat's thickness (its optical depth):
LAYERED_GLOBAL = "starts"
#: ... which starts the top free thickness at these multiples of the template's (clipped to its bounds), runs a
#: short round (STARTS_JACOBIANS Levenberg-Marquardt Jacobians) from each, and goes on from the lowest chi^2
LAYERED_STARTS = (0.25, 1.0, 4.0)
STARTS_JACOBIANS = 6
#: a start explores: its histories are reweighted down to this relative effective sample size without a
#: trust region (under MC_PINNED_ESS a start's short round stayed near its start, and the comparison between
#: starts was between near-template points); its end is then judged on histories simulated afresh there.
#: On the four captures of benchmarks/fit_layered_exact.py: 16 of 27 well-determined parameters within 2 sigma,
#: thickness -54 / +16 / -39 / +3% (starts under the trust region: 5 of 27, -80 / +280 / +18 / +1%)
STARTS_PINNED_ESS = 0.05
#: the rise of chi^2 within which another start's end counts as just as good: a 3-sigma move of one coordinate
AMBIGUOUS_DCHI2 = 9.0
#: the tag of a start's stages (their budget is short by design: they do not count towards "converged")
_START_TAG = " (start: thickness x"
#: ... and its local stage: Levenberg-Marquardt (a few Jacobians where BOBYQA took 2435 evaluations in 9 dimensions)
LAYERED_LOCAL = "lm"
#: rounds of a layered Monte Carlo fit's local stage (see _centred_rounds), the relative effective sample size
#: down to which a round reweights its pinned histories (beyond it a point is outside the round's trust region:
#: at 0.05 a fit found the reweighting's errors, reduced chi^2 0.58 on its histories and 4.9 on fresh ones at the
#: same point), the move in every coordinate below which rounds stop, and the first trust region of the rounds
#: after the first (unit-cube coordinates; the first round's is 0.05)
MC_ROUNDS, MC_PINNED_ESS, MC_ROUND_TOL, MC_ROUND_STEP = 8, 0.3, 0.01, 0.005
#: rejections in a row that end the rounds: a round's end is kept only where histories simulated afresh there give
#: a lower chi^2 than the best point's.  Without that test the rounds walked away from the optimum: case 1 of
#: benchmarks/fit_layered_exact.py started at the truth (coat thickness fixed) ended at chi^2 765 for the truth's
#: 155, each round fitting the last one's noise (rounds' reweighted chi^2 251, 375, 501, 850, 1264, ...)
MC_REJECTS = 2
#: the relative effective sample size down to which a round's end and the best point are compared on the same
#: (the end's) histories; below it, each on its own fresh histories
PAIRED_ESS = 0.5
#: the tag of a rejected round's stages (its end's fresh chi^2 against the best point's)
_REJECTED_MARK = " rejected: "
_REJECTED_TAG = _REJECTED_MARK + "fresh chi^2 {c:.1f} >= the best point's {best:.1f} on the same histories"
#: independent Monte Carlo seeds of a layered fit (see _centred_rounds): its last rounds fit the mean of their
#: models, and what the mean's noise moves the result by is in the error bars (_seed_covariance).  One
#: seed's noise moves a fit far beyond its chi^2 error bars: on a coat of 0.9 transport mean free paths
#: (benchmarks/fit_layered_exact.py, case 1), seed 0 fitted its thickness 5.8% low, seed 5 60% low, each with a
#: 3% error bar, because the histories' noise is smooth along r (a fit follows it) and is shared by the data bins
#: one Monte Carlo bin feeds (so it is not the independent per-bin noise chi^2 assumes)
MC_SEEDS = 4
#: rounds on the mean of the seeds at most (each simulates the seeds afresh at its start).  A fit's end is judged on
#: histories simulated afresh there: the reweighted model a round ends on can be far from them (a coat of 0.9 mfp,
#: benchmarks/fit_layered_exact.py case 1: reduced chi^2 1.14 on the round's histories, data-only chi^2 1165 on 270
#: bins from four seeds simulated at the same point, the truth's 185), and an optimiser finds such points
MC_ENSEMBLE_ROUNDS = 3
#: a centring of a layered fit's histories simulates each channel at its own coefficients: outside a pinned block
#: the cache serves a channel from another channel's run reweighted down to layered_mc.MIN_ESS (0.3), so a round's
#: "fresh" model was partly a reweighting (benchmarks/fit_layered_exact.py case 1 at the truth: blue served by the red
#: run at a relative effective sample size of 0.52)
CENTRE_ESS = 0.999
#: half-width, in bins, of the running mean that smooths the measured model variance along r
MODEL_NOISE_HALF_WIDTH = 3

#: the index a fit without a template assumes when the profile has no sample_eta (warned and recorded)
ASSUMED_ETA = 1.4


def default_template(eta: float = ASSUMED_ETA) -> LayerStack:
    """A semi-infinite layer to start from: sigma_a 0.01, sigma_s' 1 mm^-1, index ``eta``."""
    return LayerStack((Layer(0.01, 1.0, eta, math.inf, name="sample"),), name="fit")


def capture_aperture_deg(profile: RadialProfile) -> float:
    """The exit cone a capture's pixels averaged: a synthetic capture's Monte Carlo bin [0, theta] records theta
    (``provenance.synthetic.exit_angle_bin_deg``); a real camera's pupil, a degree or two, counts as 0."""
    syn = (getattr(profile, "provenance", None) or {}).get("synthetic") or {}
    b = syn.get("exit_angle_bin_deg") if isinstance(syn, dict) else None
    if isinstance(b, list) and len(b) == 2 and b[0] == 0 and isinstance(b[1], (int, float)) and 0 < b[1] < 90:
        return float(b[1]) if float(profile.view_angle_deg) == 0.0 else 0.0
    return 0.0


def is_absolute(profile: RadialProfile) -> bool:
    """Whether a profile is calibrated: its ``absolute`` flag when it has one, else a finite ``scale``."""
    flag = getattr(profile, "absolute", None)
    if flag is not None:
        return bool(flag)
    return bool(np.all(np.isfinite(np.asarray(profile.scale, float))))


def _components(param: Parameterisation, channels_used: set[int]) -> list[tuple[list[int], tuple[int, ...]]]:
    """Independent parts: (coordinate indices, channels) that share nothing with the others."""
    chans = param.coord_channels()
    if param.scale_mode == "shared":
        return [(list(range(param.n)), tuple(sorted(channels_used)))]
    parent = {c: c for c in (0, 1, 2)}

    def find(c):
        while parent[c] != c:
            parent[c] = parent[parent[c]]
            c = parent[c]
        return c

    for s in chans:
        s = sorted(s)
        for c in s[1:]:
            parent[find(c)] = find(s[0])
    groups: dict[int, set[int]] = {}
    for c in (0, 1, 2):
        groups.setdefault(find(c), set()).add(c)
    out = []
    for g in groups.values():
        idx = [k for k, s in enumerate(chans) if s <= g]
        ch = tuple(sorted(g & channels_used))
        if idx or (param.scale_mode == "rgb" and ch):
            out.append((idx, ch))
    return out


def fit_profile(
    profile: RadialProfile,
    template: LayerStack | None = None,
    *,
    free=None,
    bounds: dict | None = None,
    absolute: bool | None = None,
    scale: str = "shared",
    model: str = "auto",
    radiance_model: str = "exitance",
    layer_model: str = "diffusion",
    source: str = "point",
    global_algorithm: str | None = None,
    local_algorithm: str | None = None,
    global_evaluations: int | None = None,
    local_evaluations: int | None = None,
    min_snr: float = MIN_SNR,
    r_min_mm: float | None = None,
    r_max_mm: float | None = None,
    seed: int = 0,
    mc_seeds: int | None = None,
    mc_packets: int | None = None,
    input_path: str | None = None,
    decouple: bool = True,
    r_min_mfp: float | None | str = "auto",
    aperture_deg: float | None = None,
    progress=None,
) -> FitResult:
    """Fit the free parameters of ``template`` to ``profile``.

    Parameters
    ----------
    profile : RadialProfile
        The measurement (Q = pi L / P in mm^-2, its error bars, the beam).
    template : LayerStack, optional
        Fixed values and start point; default :func:`default_template` with
        the profile's ``sample_eta`` (1.4 when it has none).
    free : sequence of str, optional
        Free parameters (syntax in :mod:`layerlux.fit.params`).  Default,
        without a template only: ``["sigma_a", "sigma_s_prime"]``.
    bounds : dict, optional
        Physical bounds per parameter, e.g. ``{"0.thickness": (0.05, 2)}``.
    absolute : bool, optional
        Whether the profile is calibrated; default :func:`is_absolute`.  A
        relative profile gets a free scale (one for all channels, or one per
        channel with ``scale="rgb"``).
    scale : {"shared", "rgb"}
        The free scale's form for a relative profile.
    model : {"auto", "exact", "diffusion"}
        The profiles core's model (:class:`layerlux.fit.forward.ForwardModel`):
        "auto" is exact for a half-space template (the tabulated Monte Carlo
        with single scattering), diffusion otherwise.
    radiance_model : {"kp", "exitance", "lambertian"}
        Diffusion's radiance model, where diffusion serves (:mod:`layerlux.profiles.diffusion_radiance`).
    layer_model : {"diffusion", "auto", "thin"}
        The profiles core's model of finite layers.  The fit's default is the
        multipole ("diffusion"), not the core's own default ("auto", which
        blends in the two-flux thin-layer model below 10 mean free paths):
        the two-flux model gets a layer's totals right but gives its light a
        Gaussian radial spread of width d/2, and a fit reads thickness from
        the radial shape; on Monte Carlo captures of layers 1-3 mean free
        paths thick the multipole's thicknesses are within 5-25%, the
        blend's off by 100-250% (benchmarks/reports/fit_accuracy.md, sec. 4).
    source : {"point", "extended"}
        The diffusion source of a half-space top layer: the core's point
        dipole, or the beam-integrated source of
        :func:`layerlux.fit.forward.extended_source_hat`.
    global_algorithm, local_algorithm : str
        See :mod:`layerlux.fit.optimize`.  The defaults are "mlsl" and
        "bobyqa", except for a stack the layered Monte Carlo serves: "starts"
        (short rounds from :data:`LAYERED_STARTS` multiples of the top free
        thickness; the rest from the template) and "lm" (:data:`LAYERED_GLOBAL`,
        :data:`LAYERED_LOCAL`); "none" starts the local stage at the template.
    global_evaluations, local_evaluations : int, optional
        Budgets per independent part (defaults there).
    min_snr, r_min_mm, r_max_mm : float
        Bin selection (:func:`layerlux.fit.objective.select_bins`).
    seed : int
        Seeds the stochastic global stages.
    mc_seeds : int, optional
        Independent Monte Carlo seeds of a fit the layered Monte Carlo serves
        (default :data:`MC_SEEDS`; 1: one seed, faster, with error bars that
        miss what the model's noise does): the last round fits the mean of
        their models, and the fitted values' sensitivity to the noise left in
        that mean is part of the error bars.
    mc_packets : int, optional
        Packets per channel of each layered Monte Carlo simulation (default
        :data:`layerlux.profiles.layered_mc.DEFAULT_PACKETS`); fewer is faster
        and noisier (the noise, measured, is in the error bars).
    input_path : str, optional
        The input file, recorded in the provenance.
    decouple : bool
        Fit channels that share no parameter separately (step 4); False fits
        all coordinates at once (for comparison).
    r_min_mfp : float, None or "auto"
        Leave out the bins closer to the beam than this many transport mean
        free paths 1 / sigma_t' of the top layer (per channel), where
        diffusion does not hold (step 5b: the window follows the fit, refined
        by local passes until it no longer moves).  None or 0 keeps them;
        "auto" (the default) is 1 under diffusion and None under the exact
        model, which holds at the beam too.
    aperture_deg : float, optional
        Half-angle of the cone of exit directions each pixel averaged (camera
        on the normal).  Default :func:`capture_aperture_deg`: a synthetic
        capture's Monte Carlo exit bin, 0 for a real camera.
    progress : callable, optional
        Called as ``progress(fraction)`` after each optimisation of a part
        (only once the input has been checked; fractions are estimates, the
        last call is 1.0).
    """
    t0 = time.perf_counter()
    if not isinstance(profile, RadialProfile):
        raise ValueError(f"profile must be a RadialProfile, got {type(profile).__name__}")
    if source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
    if radiance_model not in RADIANCE_MODELS:
        raise ValueError(f"radiance_model must be one of {RADIANCE_MODELS}, got {radiance_model!r}")
    if global_algorithm is not None and global_algorithm not in GLOBAL_ALGORITHMS:
        raise ValueError(f"global algorithm must be one of {sorted(GLOBAL_ALGORITHMS)}, got {global_algorithm!r}")
    if local_algorithm is not None and local_algorithm not in LOCAL_ALGORITHMS:
        raise ValueError(f"local algorithm must be one of {sorted(LOCAL_ALGORITHMS)}, got {local_algorithm!r}")
    if scale not in ("shared", "rgb"):
        raise ValueError(f"scale must be 'shared' or 'rgb', got {scale!r}")
    if mc_seeds is None:
        mc_seeds = MC_SEEDS
    if isinstance(mc_seeds, bool) or not isinstance(mc_seeds, (int, np.integer)) or not 1 <= mc_seeds <= 64:
        raise ValueError(f"mc_seeds must be an integer from 1 to 64, got {mc_seeds!r}")
    if mc_packets is not None and (isinstance(mc_packets, bool) or not isinstance(mc_packets, (int, np.integer))
                                   or not MC_PACKETS_RANGE[0] <= mc_packets <= MC_PACKETS_RANGE[1]):  # fmt: skip
        raise ValueError(f"mc_packets must be an integer from {MC_PACKETS_RANGE[0]:,} to {MC_PACKETS_RANGE[1]:,}, "
                         f"got {mc_packets!r}")  # fmt: skip
    for name in ("value", "stderr"):
        if not np.all(np.isfinite(getattr(profile, name))):
            raise ValueError(f"the profile's {name} holds NaN or infinite values")
    eta_source = "the template"
    if template is None:
        if free is not None and any("." in str(f) for f in free):
            named = [str(f) for f in free if "." in str(f)]
            raise ValueError(f"free parameter {named[0]!r} names a layer, but no template stack was given (the "
                             "default is one semi-infinite layer: give --template STACK.json)")  # fmt: skip
        eta = getattr(profile, "sample_eta", None)
        template = default_template(ASSUMED_ETA if eta is None else float(eta))
        free = ["sigma_a", "sigma_s_prime"] if free is None else free
        if eta is None and not any(str(f).split(":")[0].split(".")[-1] == "eta" for f in free):
            eta_source = (f"assumed {ASSUMED_ETA:g}: the profile has no sample_eta (give the index, e.g. --eta, "
                          "or fit it with --free eta)")  # fmt: skip
            warnings.warn(f"refractive index {eta_source}", FitWarning, stacklevel=2)
        else:
            eta_source = "the profile's sample_eta" if eta is not None else "fitted"
    elif not isinstance(template, LayerStack):
        if isinstance(template, Layer):
            template = LayerStack((template,))
        else:
            raise ValueError(f"template must be a LayerStack, got {type(template).__name__}")
    if source == "extended" and not template.layers[0].semi_infinite:
        from layerlux.profiles.model import effective_layers

        if not effective_layers(template)[0][0].semi_infinite:
            warnings.warn(
                "source='extended' applies to a half-space (or optically thick) top layer only; this template's "
                f"top layer is {template.layers[0].thickness:g} mm thick, so the point source is used",
                FitWarning,
                stacklevel=2,
            )
    if free is None or len(free) == 0:
        raise ValueError("the template has no free parameter: name at least one (e.g. free=['sigma_a', 'sigma_s_prime'])")
    free = list(free)
    absolute = is_absolute(profile) if absolute is None else bool(absolute)
    if not absolute and not any(str(f).split(":")[0] == "scale" for f in free):
        free.append("scale" if scale == "shared" else "scale:rgb")
    specs = parse_free(free, template, bounds)
    param = Parameterisation(template, specs)
    if param.n == 0 and param.scale_mode is None:
        raise ValueError("the template has no free parameter")
    param.check_start()

    mask = select_bins(profile, min_snr=min_snr, r_min_mm=r_min_mm, r_max_mm=r_max_mm)
    # the channels the free coordinates touch (all three for anything shared)
    touched = set().union(*param.coord_channels()) if param.n else {0, 1, 2}
    mask[[c for c in (0, 1, 2) if c not in touched]] = False
    n_scale = 0 if param.scale_mode is None else (1 if param.scale_mode == "shared" else len(touched))
    n_free = param.n + n_scale
    _check_counts(mask, touched, profile, n_free, min_snr)
    if isinstance(r_min_mfp, str):
        if r_min_mfp != "auto":
            raise ValueError(f"r_min_mfp must be a number of mean free paths >= 0, None or 'auto', got {r_min_mfp!r}")
    elif r_min_mfp is not None and not (r_min_mfp >= 0 and math.isfinite(r_min_mfp)):
        raise ValueError(f"r_min_mfp must be a number of mean free paths >= 0, got {r_min_mfp!r}")
    mask_base = mask.copy()

    beam = None
    if profile.beam.size and profile.beam_r_mm.size:
        beam = (profile.beam_r_mm, profile.beam)
    if aperture_deg is None:
        aperture_deg = capture_aperture_deg(profile)
    fm = ForwardModel(profile.r_lo_mm, profile.r_hi_mm, beam_r_mm=None if beam is None else beam[0],
                      beam=None if beam is None else beam[1], view_angle_deg=float(profile.view_angle_deg),
                      aperture_deg=aperture_deg, model=model, radiance_model=radiance_model, layer_model=layer_model, source=source,
                      r_min_mm=_grid_floor(template, specs, profile), beam_edges_mm=beam_rings(profile),
                      packets=None if mc_packets is None else int(mc_packets))  # fmt: skip
    exact_model = fm.is_exact(template)
    geometry_free = sorted({p.name for p in specs if p.name == "eta"})
    if exact_model and fm.served_by(template) == "exact (Monte Carlo)" and geometry_free:
        from layerlux.profiles import layered_mc

        secs = 3 * layered_mc.events_estimate(template) / layered_mc.EVENTS_PER_SECOND
        warnings.warn(
            f"the exact layered model reaches other coefficients and thicknesses from its Monte Carlo histories, "
            f"not another index: every trial of {' and '.join(geometry_free)} is a fresh simulation (about "
            f"{secs:.0f} s each); fix it, or fit with model='diffusion' first",
            FitWarning,
            stacklevel=2,
        )
    mc_layered = exact_model and fm.served_by(template) == "exact (Monte Carlo)"
    if global_algorithm is None:
        global_algorithm = LAYERED_GLOBAL if mc_layered else "mlsl"
    if global_algorithm == "starts" and not mc_layered:
        raise ValueError("global algorithm 'starts' (short rounds from several coat thicknesses) is for a layered "
                         "template under the exact model; use mlsl, crs2, direct or none here")  # fmt: skip
    if local_algorithm is None:
        local_algorithm = LAYERED_LOCAL if mc_layered else "bobyqa"
    if r_min_mfp == "auto":
        # the exact model holds at the beam; diffusion does not within about a mean free path of it
        r_min_mfp = None if exact_model else 1.0
    u = param.theta_to_u(param.start_theta())
    stages = []
    report = progress or (lambda f: None)
    done = [0]
    parts = _components(param, touched) if decouple else [(list(range(param.n)), tuple(sorted(touched)))]

    beat = {"evals": 0, "t": time.perf_counter()}
    # optimisations expected (the bar's denominator): a few per part; a layered Monte Carlo fit runs its starts,
    # about half its rounds (they stop once settled) and the seeds' round
    expected = [3.0 * len(parts)]
    if mc_layered:
        expected[0] = float(len(LAYERED_STARTS) * (global_algorithm == "starts") + MC_ROUNDS // 2 + 2 * (mc_seeds > 1))

    def heartbeat() -> None:
        """Between the parts' ends, the bar moves with the evaluations (a saturating guess at the share of this
        part done, never past the next part's start), at most once a second: a slow fit shows it is alive."""
        beat["evals"] += 1
        now = time.perf_counter()
        if now - beat["t"] >= 1.0:
            beat["t"] = now
            share = beat["evals"] / (beat["evals"] + 300.0)
            report(min(0.95, (done[0] + 0.9 * share) / expected[0]))

    def optimise(u, mask, glob, tag, refine_factor=None, local=True, initial_step=None, budget=None):
        for idx, chans in parts:
            if not idx:  # only a per-channel scale to solve for: closed form
                continue
            obj = Objective(fm, param, profile, mask, channels=chans)
            soft = Objective(fm, param, profile, mask, channels=chans, log_floor=GLOBAL_LOG_FLOOR)
            base = u.copy()
            beat["evals"] = 0

            # a layered Monte Carlo fit's point beyond its pinned histories' reach (FewEffective) is outside the
            # trust region: an infinite cost, which every local stage treats as a rejected step
            def trial(fun, refused, idx=idx, base=base):
                def at(v):
                    heartbeat()
                    w = base.copy()
                    w[idx] = v
                    try:
                        return fun(param.u_to_theta(w))
                    except FewEffective:
                        return refused()

                return at

            cost = trial(obj.cost, lambda: 1e300)
            residual = trial(obj.residuals, lambda obj=obj: np.full(obj.n_data, LM_REFUSED))
            soft_cost = trial(soft.robust_cost, lambda: 1e300)

            part = ("+".join(CHANNELS[c] for c in chans) if len(parts) > 1 else "all") + tag
            below = None if refine_factor is None else refine_factor * cost(u[idx])
            v, f, st = minimise(cost, u[idx], global_algorithm=glob, local_algorithm=local_algorithm,
                                global_evaluations=global_evaluations,
                                local_evaluations=local_evaluations if budget is None else budget, seed=seed,
                                refine_below=below, global_fun=soft_cost, local_stage=local,
                                initial_step=initial_step, residual_fun=residual)  # fmt: skip
            if below is None or f < cost(u[idx]):
                u[idx] = v
            stages.extend((part, s) for s in st)
            done[0] += 1
            report(min(0.95, done[0] / expected[0]))
        return u

    # with a window to come, the first search only finds the basin (robustly); the
    # local refinement waits for the window, which the basin's mean free path sets
    windowed = bool(r_min_mfp) and global_algorithm != "none"
    ensemble = False
    start_notes: list[str] = []
    if mc_layered:
        whole = Objective(fm, param, profile, mask, channels=tuple(sorted(touched)))
        if global_algorithm == "starts":
            u, start_notes = _thickness_starts(u, mask, param, fm, optimise, lambda w: whole.cost(param.u_to_theta(w)))
            global_algorithm = "none"
        u, _ = _centred_rounds(u, mask, param, fm, optimise, global_algorithm, whole, stages, 1, MC_ROUNDS, "")
        if mc_seeds > 1:
            u, fresh_chi2 = _centred_rounds(u, mask, param, fm, optimise, "none", whole, stages, int(mc_seeds),
                                            MC_ENSEMBLE_ROUNDS, f"mean of {int(mc_seeds)} seeds, ")  # fmt: skip
            ensemble = True
            rounds_end = (u.copy(), mask.copy())
    else:
        u = optimise(u, mask, global_algorithm, "", local=not windowed)
    if r_min_mfp:
        # the diffusion models fail within about a transport mean free path of the
        # source: drop those bins, with the mean free path of the fit so far, until
        # the window settles; then search globally once more inside the settled
        # window (the first search saw the core, which can mislead it) and keep
        # whichever optimum is lower there
        u, mask = _settle_window(u, mask, mask_base, param, profile, r_min_mfp, optimise, "", refine_first=windowed)
        if global_algorithm != "none":
            full_now = Objective(fm, param, profile, mask, channels=tuple(sorted(touched)))
            before = full_now.cost(param.u_to_theta(u))
            # refine the second search's best point only where it comes within 1.5x of the optimum so far
            u2 = optimise(u.copy(), mask, global_algorithm, " (global, in the window)", refine_factor=1.5)
            if full_now.cost(param.u_to_theta(u2)) < before * (1.0 - 1e-9):
                u, mask = _settle_window(u2, mask, mask_base, param, profile, r_min_mfp, optimise, " (after the second search)")

    theta = param.u_to_theta(u)
    model_sigma, model_noise, preds = None, "", None
    end_check = None
    if ensemble:
        # everything reported (the model, chi^2, the status, the Jacobian, the model's noise) from histories
        # simulated at the result itself, not from the last round's, reweighted
        # (the rounds left fm centred on the seeds' histories simulated at their result, whose chi^2 fresh_chi2
        # is; a window settled after them (r_min_mfp) moves the point or the bins: simulate and count again)
        last_chi2 = float(sum(st.cost for _, st in _deciding_stages(stages, True)))
        data_only = Objective(fm, param, profile, mask, channels=tuple(sorted(touched)))
        if not (np.array_equal(u, rounds_end[0]) and np.array_equal(mask, rounds_end[1])):
            _centre_seeds(fm, param.stack(theta), int(mc_seeds))
            fresh_chi2 = data_only.cost(theta)
        end_check = {"last_round_chi2": last_chi2, "fresh_chi2": fresh_chi2}
        if fresh_chi2 > last_chi2 + 3.0 * math.sqrt(2.0 * max(data_only.n_data, 1)):
            start_notes.append(f"the last round's reweighted model gave chi^2 {last_chi2:.1f} at the result, histories "
                               f"simulated there give {fresh_chi2:.1f} (the data's error bars alone): the round "
                               "followed the reweighting's noise; the status is the fresh histories'")  # fmt: skip
    if mc_layered and fm.served_by(param.stack(theta)) == "exact (Monte Carlo)":
        seeds = tuple(range(max(2, int(mc_seeds))))
        model_sigma, preds = _model_noise(fm, param.stack(theta), mask, seeds, of_mean=ensemble)
        med = float(np.median(model_sigma[mask]))
        if not ensemble:
            model_noise = (f"the layered Monte Carlo's own noise, measured at the optimum from {len(seeds)} seeds "
                           f"(median {100 * med:.2g}% a bin)")  # fmt: skip
        else:
            model_noise = (f"the noise of the mean of {len(seeds)} independent layered Monte Carlo models (median "
                           f"{100 * med:.2g}% a bin), and in the error bars what that noise moves the fitted values "
                           "by")  # fmt: skip
    full = Objective(fm, param, profile, mask, channels=tuple(sorted(touched)), model_sigma=model_sigma)
    M, log_s = full.model(theta)
    rho = full.residuals_from(M, log_s)
    chi2 = float(np.sum(rho**2))
    n_data = int(full._use.sum())
    dof = n_data - n_free

    J, labels = _jacobian(full, param, theta, M, log_s, touched)
    model_part = None
    if ensemble and preds is not None:
        # the optimiser weighed the bins by the data's error bars alone: propagate both noises with those weights
        # (the data's through J, the model's through _seed_covariance) instead of the per-bin sum chi^2 uses
        data_sigma = Objective(fm, param, profile, mask, channels=tuple(sorted(touched))).sigma
        Jd = J * (full.sigma[full._use] / data_sigma[full._use])[:, None]
        C, inflated = covariance(Jd, chi2, dof)
        model_part = (chi2 / dof if inflated else 1.0) * _seed_covariance(Jd, preds, full._use, data_sigma)
        C = C + model_part
    else:
        C, inflated = covariance(J, chi2, dof)
    sig_theta = np.sqrt(np.diag(C)) if C.size else np.zeros(0)
    phys, units, log_coord = _physical(param, theta, log_s, touched)
    stderr = np.where(log_coord, phys * sig_theta, sig_theta)
    log_stderr = np.where(log_coord, sig_theta, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(C))
        corr = C / np.outer(d, d)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    limit = np.where(log_coord, UNCONSTRAINED_LOG_SIGMA, UNCONSTRAINED_ETA_SIGMA)
    constrained = np.isfinite(sig_theta) & (sig_theta <= limit)

    notes: list[str] = list(start_notes)
    at_bound: list[str] = []
    for k, lab in enumerate(labels):
        if not constrained[k]:
            if not math.isfinite(sig_theta[k]):
                how = "no information"
            elif log_coord[k]:
                # a factor of 1e262 says nothing a reader can use: past 1000 it is just "unbounded"
                factor = math.exp(sig_theta[k]) if sig_theta[k] < math.log(1000.0) else None
                how = f"1-sigma of a factor {factor:.3g}" if factor else "1-sigma of more than a factor 1000"
            else:
                how = f"1-sigma {sig_theta[k]:.3g}"
            notes.append(f"{lab} is not constrained by the data ({how})")
    for k, c in enumerate(param.coords):
        uk = float(u[k])
        if uk <= _AT_BOUND or uk >= 1.0 - _AT_BOUND:
            p = param.free[c.param]
            side = "lower" if uk <= _AT_BOUND else "upper"
            at_bound.append(c.label)
            notes.append(f"{c.label} is at its {side} bound ({p.bounds[0 if side == 'lower' else 1]:g}); its error bar is not meaningful")
    if param.scale_mode is not None:
        lo, hi = (math.log(b) for b in param.scale_bounds)
        if np.any(np.isclose(log_s[sorted(touched)], lo)) or np.any(np.isclose(log_s[sorted(touched)], hi)):
            at_bound.append("scale")
            notes.append("the scale is at a bound")
    for text in notes:
        warnings.warn(text, FitWarning, stacklevel=2)

    p_value = chi2_p_value(chi2, dof)
    status, message = _status(chi2, dof, p_value, _deciding_stages(stages, mc_layered), at_bound, len(parts))
    success = status == "converged"

    scale_val = np.exp(log_s)
    scale_err = np.zeros(3)
    if param.scale_mode is not None:
        for k, lab in enumerate(labels):
            if lab == "scale":
                scale_err[:] = scale_val * sig_theta[k]
            elif lab.startswith("scale["):
                c = CHANNELS.index(lab[6])
                scale_err[c] = scale_val[c] * sig_theta[k]
    model = M * scale_val[:, None]
    res_out = np.where(full._use, rho, np.nan)
    prov = {
        "input": input_path,
        "profile": {k: profile.provenance.get(k) for k in ("capture", "name", "synthetic") if k in profile.provenance},
        "profile_warnings": list(profile.warnings),
        "absolute": absolute,
        "free": [p.label + ("" if p.name not in ("sigma_a", "sigma_s_prime", "scale") else (":shared" if p.shared else ":rgb")) for p in specs],
        "bounds": {p.label: list(p.bounds) for p in specs},
        "min_snr": min_snr,
        "r_window_mm": [r_min_mm, r_max_mm],
        "seed": seed,
        "beam": "measured" if beam is not None else "point",
        "model_grid_points": int(fm.r_mm.size),
        "forward_model": fm.describe(template),
        "aperture_deg": fm.aperture_deg,
        "r_min_mfp": r_min_mfp,
        "source": source,
        "eta_source": eta_source,
    }
    if end_check is not None:
        prov["mc_end"] = end_check
    if model_part is not None:
        # each coordinate's 1-sigma from the model's noise alone (ln units for a log coordinate), in the total above
        prov["mc_seeds"] = {"seeds": int(mc_seeds), "model_noise_sigma": dict(zip(labels, map(float, np.sqrt(np.diag(model_part)))))}
    report(1.0)
    return FitResult(
        stack=param.stack(theta), template=template, labels=tuple(labels), values=phys, stderr=stderr,
        log_stderr=log_stderr, correlation=corr, constrained=constrained, units=tuple(units), scale=scale_val,
        scale_stderr=scale_err, scale_mode=param.scale_mode, chi2=chi2, dof=dof,
        reduced_chi2=chi2 / dof if dof > 0 else math.inf, covariance_scaled=inflated, r_mm=profile.r_mm,
        data=profile.value, data_stderr=profile.stderr, model=model, residuals=res_out, mask=full._use,
        success=success, message=message, warnings=tuple(notes), stages=tuple(stages), status=status,
        chi2_p_value=p_value, model_noise=model_noise,
        n_evaluations=fm.n_evaluations, radiance_model="exact" if exact_model else radiance_model,
        layer_model=layer_model, source=source,
        view_angle_deg=float(profile.view_angle_deg), elapsed_s=time.perf_counter() - t0, provenance=prov,
    )  # fmt: skip


def _top_thickness(param) -> int | None:
    """The coordinate of the top-most free thickness, or None."""
    ks = [k for k, c in enumerate(param.coords) if param.free[c.param].name == "thickness"]
    return min(ks, key=lambda j: param.free[param.coords[j].param].layer) if ks else None


def _thickness_starts(u, mask, param, fm, optimise, cost_of):
    """The layered fit's global stage: a short pinned round from each of :data:`LAYERED_STARTS` multiples of the
    top free thickness; returns (u of the lowest chi^2, notes).

    The coat's optical depth decides which basin a local stage falls into
    (how much of the light the base sees); the other coordinates are then
    found by the local stage.  Each start simulates afresh at its point and
    moves on those histories (:data:`STARTS_PINNED_ESS`); its end's chi^2 comes
    from histories simulated afresh at the end, so the starts' costs have the
    same model noise as any two points of a fit and no reweighting bias.
    A note says so when a start other than the best ends within
    :data:`AMBIGUOUS_DCHI2` of it at a thickness more than 20% away: the data
    do not choose between them.
    """
    from layerlux.profiles import layered_mc

    k = _top_thickness(param)
    if k is None:
        return u, []
    theta0 = param.u_to_theta(u)
    lo, hi = param.theta_bounds
    budget = STARTS_JACOBIANS * (len(theta0) + 1) + 1
    ends = []
    for factor in LAYERED_STARTS:
        th = theta0.copy()
        th[k] = float(np.clip(theta0[k] + math.log(factor), lo[k], hi[k]))
        if any(abs(th[k] - e[2][k]) < 1e-9 for e in ends):
            continue  # clipped onto a start already made
        us = param.theta_to_u(th)
        _centre_seeds(fm, param.stack(th), 1)
        with layered_mc.CACHE.pinned(STARTS_PINNED_ESS):
            v = optimise(us.copy(), mask, "none", f"{_START_TAG}{factor:g})", budget=budget)
        # the end's chi^2 on fresh histories centred there, not on the start's reweighted ones
        _centre_seeds(fm, param.stack(param.u_to_theta(v)), 1)
        ends.append((cost_of(v), v, th))
    best = min(ends, key=lambda e: e[0])
    tb = math.exp(param.u_to_theta(best[1])[k])
    notes = []
    for c, v, _ in ends:
        t = math.exp(param.u_to_theta(v)[k])
        if v is not best[1] and c - best[0] <= AMBIGUOUS_DCHI2 and abs(t / tb - 1.0) > 0.2:
            notes.append(f"{param.coords[k].label}: a start ended at {t:.3g} with chi^2 {c:.1f}, within "
                         f"{AMBIGUOUS_DCHI2:g} of the best start's {best[0]:.1f} at {tb:.3g}: the data may not decide it")  # fmt: skip
    return best[1], notes


def _centred_rounds(u, mask, param, fm, optimise, global_algorithm, whole, stages, k, max_rounds, label):
    """Rounds of a layered Monte Carlo fit's local stage, each on histories centred at the best point so far;
    returns (u of the best point, its fresh chi^2).

    Each round simulates ``k`` seeds afresh at its start (:func:`_centre_seeds`;
    their mean is the model) and optimises with those histories pinned
    (reweighted and rescaled down to a relative effective sample size of
    :data:`MC_PINNED_ESS`: one smooth function through the round).  Its end is
    then simulated afresh and kept only where its chi^2 on those histories
    (``whole``: the data's error bars) is below the best point's on the same
    histories (reweighted to it): a reweighted model is biased and noisy away
    from its centre, and an optimiser on it finds points that fresh,
    independent histories do not support.  A rejected round narrows the next one's
    trust region from the best point (halves 1 - ESS, and at least halfway
    from the rejected end's ESS to 1, so that it lies outside); :data:`MC_REJECTS`
    rejections in a row end the rounds, as does a round that moves no
    coordinate by more than :data:`MC_ROUND_TOL` (ln of a coefficient), or
    ``max_rounds``.  The rejected rounds' stages are tagged
    :data:`_REJECTED_TAG` (they do not decide the status).  ``fm`` is left
    predicting the k seeds' mean at the returned point.
    """
    from layerlux.profiles import layered_mc

    th = param.u_to_theta
    _centre_seeds(fm, param.stack(th(u)), k)
    best_u, best_c, best_runs = u.copy(), whole.cost(th(u)), layered_mc.CACHE.held()
    ess, rejected = MC_PINNED_ESS, 0
    for r in range(max_rounds):
        first = len(stages)
        with layered_mc.CACHE.pinned(ess, refuse=True):
            v = optimise(best_u.copy(), mask, global_algorithm if r == 0 else "none", f" ({label}round {r + 1})",
                         initial_step=None if r == 0 else MC_ROUND_STEP)  # fmt: skip
        if np.max(np.abs(th(v) - th(best_u))) <= MC_ROUND_TOL:
            break
        _centre_seeds(fm, param.stack(th(v)), k)
        c = whole.cost(th(v))
        # the two points compared on the same fresh histories (the best point reached by reweighting them): the
        # noise the two share cancels in the difference, which independent simulations at each point would not
        # give (one seed's noise adds ~n bins to chi^2, with a spread of tens); where those histories reach the
        # best point only with few effective samples (a reweighted chi^2 there was 6x the fresh one), against
        # the best point's own fresh chi^2
        ref = best_c
        if layered_mc.CACHE.reach(param.stack(th(best_u))) >= PAIRED_ESS:
            with layered_mc.CACHE.pinned(PAIRED_ESS, refuse=True):
                ref = whole.cost(th(best_u))
        if c < ref:
            best_u, best_c, best_runs, rejected = v, c, layered_mc.CACHE.held(), 0
            continue
        stages[first:] = [(p + _REJECTED_TAG.format(c=c, best=ref), st) for p, st in stages[first:]]
        layered_mc.CACHE.hold(best_runs)  # back to the best point's histories (the same seeds: nothing re-simulated)
        rejected += 1
        if rejected >= MC_REJECTS:
            break
        # a trust region that leaves the rejected end outside it (else the round would find the same point again)
        reached = layered_mc.CACHE.reach(param.stack(th(v)))
        ess = max(1.0 - (1.0 - ess) / 2.0, reached + (1.0 - reached) / 2.0)
    return best_u, best_c


def _centre_seeds(fm, stack: LayerStack, k: int) -> None:
    """Simulate the histories of seeds 0 .. k - 1 afresh at ``stack`` (the cache cleared), every channel at its own
    coefficients (:data:`CENTRE_ESS`), and leave ``fm`` predicting the mean of their models."""
    from layerlux.profiles import layered_mc

    layered_mc.CACHE.clear()
    try:
        with layered_mc.CACHE.pinned(CENTRE_ESS):
            for s in range(k):
                fm.seeds = (s,)
                fm.predict(stack)
    finally:
        fm.seeds = tuple(range(k))


def _seed_covariance(J: np.ndarray, preds: np.ndarray, use: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The covariance of the fitted coordinates that the noise of a mean of K Monte Carlo models leaves, (n, n).

    ``J``: the Jacobian of the residuals normalised by ``sigma`` (the weights
    the optimiser used) at the optimum; ``preds``: ln Q of each seed's model
    there, (K, 3, n).  To first order a change e of the model's ln Q moves the
    optimum by A^-1 J^T (e / sigma), A = J^T J; each seed's deviation from the
    mean is a sample of one seed's noise (K - 1 degrees of freedom), and the
    mean carries a K-th of its covariance.  Unlike a per-bin variance added to
    chi^2, this sees that the noise is smooth along r and shared by the data
    bins one Monte Carlo bin feeds.
    """
    K = preds.shape[0]
    if K < 2 or J.size == 0:
        return np.zeros((J.shape[1], J.shape[1]))
    dev = (preds - preds.mean(axis=0))[:, use] / sigma[use][None, :]
    G = np.linalg.pinv(J.T @ J) @ J.T @ dev.T  # (n, K): each seed's deviation moves the optimum by a column
    return (G @ G.T) / (K * (K - 1))


def beam_rings(profile: RadialProfile) -> np.ndarray | None:
    """The ring edges an acquired beam's values are means over, or None when they are not the profile's bins.

    acquire bins the white reference on the sample's own rings, so the beam's
    m radii are the profile's first m bin radii (to the pixel weights' rounding).
    """
    m = int(np.asarray(profile.beam_r_mm).size)
    if m == 0 or m > profile.n_bins:
        return None
    r = np.asarray(profile.r_mm[:m], float)
    width = np.asarray(profile.r_hi_mm[:m]) - np.asarray(profile.r_lo_mm[:m])
    if float(profile.r_lo_mm[0]) != 0.0 or np.any(np.abs(np.asarray(profile.beam_r_mm) - r) > 0.05 * width):
        return None
    edges = np.append(profile.r_lo_mm[:m], profile.r_hi_mm[m - 1])
    return edges if np.all(np.diff(edges) > 0) else None


def _model_noise(fm: ForwardModel, stack: LayerStack, mask: np.ndarray, seeds, of_mean: bool):
    """(The layered Monte Carlo's noise in ln Q per bin at ``stack``, (3, n); each seed's ln Q, (K, 3, n)): the spread of the prediction over
    independent ``seeds`` (divided by their number when the model is their mean, ``of_mean``), its variance
    smoothed along r by a running mean over 2 MODEL_NOISE_HALF_WIDTH + 1 bins (a few samples a bin are too few on
    their own); 0 outside ``mask``."""
    preds = []
    kept = fm.seeds
    try:
        for seed in seeds:
            fm.seeds = (seed,)
            preds.append(np.log(np.maximum(fm.predict(stack), 1e-300)))
    finally:
        fm.seeds = kept
    preds = np.array(preds)
    var = np.var(preds, axis=0, ddof=1) / (len(seeds) if of_mean else 1)
    k = 2 * MODEL_NOISE_HALF_WIDTH + 1
    out = np.zeros_like(var)
    for c in range(3):
        v = np.where(mask[c], var[c], 0.0)
        n = np.convolve(mask[c].astype(float), np.ones(k), mode="same")
        s = np.convolve(v, np.ones(k), mode="same")
        out[c] = np.where(mask[c] & (n > 0), s / np.maximum(n, 1.0), 0.0)
    return np.sqrt(out), preds


def chi2_p_value(chi2: float, dof: int) -> float:
    """P(X >= chi2) for X ~ chi^2 with ``dof`` degrees of freedom (NaN without degrees of freedom)."""
    if dof <= 0 or not math.isfinite(chi2):
        return math.nan
    from scipy.stats import chi2 as chi2_dist

    return float(chi2_dist.sf(chi2, dof))


def _deciding_stages(stages, rounds: bool) -> list:
    """The (part, stage) pairs whose convergence decides the status: every local stage but a start's (whose budget
    is short by design); with ``rounds`` (a layered Monte Carlo fit, whose every round starts where the one before
    ended, on histories centred there) only each part's last round, which the reported values come from."""
    local = [(p, s) for p, s in stages
             if s.algorithm in LOCAL_ALGORITHMS.values() and _START_TAG not in p and _REJECTED_MARK not in p]
    if not rounds:
        return local
    last = {}
    for p, s in local:
        last[p.split(" (")[0]] = (p, s)
    return list(last.values())


def _status(chi2, dof, p_value, deciding, at_bound, n_parts) -> tuple[str, str]:
    """(status, message).  Status, in order of precedence:

    "failed" (non-finite cost), "not converged" (a deciding local stage (:func:`_deciding_stages`) stopped
    without meeting its tolerance), "at bound" (a parameter or the scale
    on a bound: its value is the bound's, not the data's), "poor fit" (chi^2
    fails the test below), else "converged".

    The test: with the capture's declared error bars as the noise, chi^2 of
    an adequate model follows the chi^2 distribution with dof degrees of
    freedom; the fit is acceptable when P(X >= chi^2) >= CHI2_P_MIN (1e-3),
    i.e. chi^2 below that distribution's 99.9% point (reduced chi^2 below
    about 1 + 3.1 sqrt(2 / dof)).
    """
    if not math.isfinite(chi2):
        return "failed", "the model could not be evaluated at the optimum (non-finite cost)"
    if not all(s.converged for _, s in deciding):
        return "not converged", "; ".join(f"{part}: {s.message}" for part, s in deciding if not s.converged)
    red = chi2 / dof if dof > 0 else math.inf
    if dof > 0:
        from scipy.stats import chi2 as chi2_dist

        limit = float(chi2_dist.isf(CHI2_P_MIN, dof)) / dof
    test = (f"reduced chi^2 {red:.3g} on {dof} degrees of freedom, acceptable below {limit:.3g} "
            f"(p >= {CHI2_P_MIN:g})") if dof > 0 else "no degrees of freedom left for a test"  # fmt: skip
    if at_bound:
        return "at bound", f"at bound: {', '.join(at_bound)}; {test}"
    if dof <= 0 or not (p_value >= CHI2_P_MIN):
        return "poor fit", f"poor fit: {test}"
    return "converged", "converged" + (f" ({n_parts} independent parts)" if n_parts > 1 else "") + f": {test}"


def _check_counts(mask, touched, profile, n_free, min_snr) -> None:
    for c in sorted(touched):
        if mask[c].sum() < 3:
            raise ValueError(
                f"too few valid bins in channel {CHANNELS[c]}: {int(mask[c].sum())} of {profile.n_bins} "
                f"(a bin needs Q > 0, an error bar > 0 and Q / stderr >= {min_snr:g}); need at least 3"
            )
    n_data = int(mask.sum())
    if n_data < n_free + 2:
        raise ValueError(f"too few valid bins: {n_data} for {n_free} free parameters (need at least {n_free + 2})")


def _settle_window(u, mask, base, param, profile, k, optimise, tag, *, refine_first=False):
    """Local passes, each in the window the previous one's mean free path sets, until it no longer moves.

    ``refine_first``: run the first local pass even if the window does not move
    (the point came from a global stage alone).
    """
    for it in range(_WINDOW_PASSES):
        new = _mfp_window(param.stack(param.u_to_theta(u)), profile, base, k)
        if np.array_equal(new, mask) and not (refine_first and it == 0):
            break
        mask = new
        u = optimise(u, mask, "none", f" (window pass {it + 1}{tag})")
    return u, mask


def _mfp_window(stack: LayerStack, profile: RadialProfile, base: np.ndarray, k: float) -> np.ndarray:
    """``base`` without the bins closer to the beam than k diffusion scales (per channel).

    The scale is the top layer's transport mean free path 1 / sigma_t'; for a
    finite top layer at most its thickness plus the next layer's mean free path
    (light that re-emerges near the beam through a thin coat has diffused in
    what lies below).  The window never takes more than half of a channel's
    valid bins, so a fit that wanders to a tiny sigma_t' is not left without data.
    """
    top = stack.layers[0]
    scale = top.mfp.copy()
    if not top.semi_infinite and len(stack.layers) > 1:
        scale = np.minimum(scale, top.thickness + stack.layers[1].mfp)
    r = np.asarray(profile.r_mm)
    out = base.copy()
    for c in range(3):
        idx = np.nonzero(base[c])[0]
        if idx.size == 0:
            continue
        keep = r[idx] >= k * scale[c]
        if keep.sum() < max(3, idx.size // 2):
            keep = np.zeros(idx.size, bool)
            keep[idx.size // 2 :] = True  # the outer half
        out[c, idx[~keep]] = False
    return out


def _grid_floor(template: LayerStack, specs, profile: RadialProfile) -> float:
    """Low end of the model grid: 1/50 of the smallest mean free path the bounds allow, or finer."""
    hi_st = []
    for i, layer in enumerate(template.layers):
        sa = float(np.max(layer.sigma_a))
        ss = float(np.max(layer.sigma_s_prime))
        for p in specs:
            if p.layer == i and p.name == "sigma_a":
                sa = max(sa, p.bounds[1])
            if p.layer == i and p.name == "sigma_s_prime":
                ss = max(ss, p.bounds[1])
        hi_st.append(sa + ss)
    mfp_min = 1.0 / max(hi_st)
    # thin layers: the thin-layer model's Gaussian of width d/2 must be resolved too
    for i, layer in enumerate(template.layers):
        d = layer.thickness
        for p in specs:
            if p.layer == i and p.name == "thickness":
                d = min(d, p.bounds[0])
        if math.isfinite(d):
            mfp_min = min(mfp_min, d)
    return float(min(mfp_min / 50.0, 0.1 * profile.r_hi_mm[0]))


def _physical(param: Parameterisation, theta, log_s, touched):
    phys = list(param.physical(theta))
    units = list(param.units())
    log_coord = [param.free[c.param].log for c in param.coords]
    if param.scale_mode == "shared":
        phys.append(float(np.exp(log_s[0])))
        units.append("")
        log_coord.append(True)
    elif param.scale_mode == "rgb":
        for c in sorted(touched):
            phys.append(float(np.exp(log_s[c])))
            units.append("")
            log_coord.append(True)
    return np.array(phys), units, np.array(log_coord, dtype=bool)


def _jacobian(obj: Objective, param: Parameterisation, theta, M, log_s, touched):
    """J (n_data, n_coords [+ scale]) of the normalised residuals, central differences in theta."""
    use = obj._use
    sig = obj.sigma[use]
    cols = []
    labels = list(param.labels)
    h = JACOBIAN_STEP
    for k in range(param.n):
        tp, tm = theta.copy(), theta.copy()
        tp[k] += h
        tm[k] -= h
        Mp, _ = obj.model(tp)
        Mm, _ = obj.model(tm)
        dlog = (np.log(np.maximum(Mp, 1e-300)) - np.log(np.maximum(Mm, 1e-300))) / (2.0 * h)
        cols.append(dlog[use] / sig)
    rows_c = np.nonzero(use)[0]
    if param.scale_mode == "shared":
        cols.append(1.0 / sig)
        labels.append("scale")
    elif param.scale_mode == "rgb":
        for c in sorted(touched):
            cols.append(np.where(rows_c == c, 1.0 / sig, 0.0))
            labels.append(f"scale[{CHANNELS[c]}]")
    J = np.column_stack(cols) if cols else np.zeros((int(use.sum()), 0))
    return J, labels
