"""The end-to-end demo: acquire -> fit -> layered profile -> precompute -> render.

:func:`run_demo` takes the bundled coated capture (``<sample_dir>/coated/``:
a 0.3 mm coat over a half-space base, rendered by the Monte Carlo reference,
ground truth in its ``material.json``) and the scanned bunny
(``<sample_dir>/bunny.ply``), and writes into ``out_dir``:

* ``profile.json``, ``profile.png`` -- the measured profile Q(r) = pi L / P
  (mm^-2 per unit incident power) and its diagnostic plot;
* ``material_fit.json``, ``fit.png`` -- the fitted two-layer material (with its
  ``fit`` section: 1-sigma errors, correlations, chi-square) and a plot of data,
  model, residuals and every fitted parameter against the truth with its
  1-sigma and 2-sigma bars;
* ``layered_profile.png`` -- R(r) of the fitted stack, of the ground-truth
  stack, and the measured profile;
* ``render_fitted.png``, ``render_thick_coat.png``, ``render_blue_base.png``,
  ``render_truth.png`` and the side-by-side ``renders.png`` -- the mesh under
  the fitted material, two edits of it (:data:`EDITS`) and the ground truth,
  all from one transport precompute and drawn at one exposure;
* ``material_thick_coat.json``, ``material_blue_base.json`` -- the edits;
* ``summary.md`` -- the fitted parameters against the truth, the stage
  timings and links to everything above.

Units: mm, mm^-1, R(r) and Q(r) in mm^-2; per-channel arrays are (3,) or
(3, n), channel first (R, G, B).

Every file is written through a temporary file and a rename, so an
interrupted run leaves no half-written output.  Bad input (a missing sample
folder or file, an output folder that cannot be made or written) raises a
one-line ValueError before any work is done.

The fit (see :data:`FIT_OPTIONS`).  Free: the coat's sigma_a and sigma_s'
(one value for all channels), its thickness, and the base's sigma_a and
sigma_s' per channel (9 parameters); both indices are given (1.5 and 1.4,
as recorded with the sample).  The forward model is the fit's default, the
exact one: the layered Monte Carlo histories, reweighted to each trial's
coefficients and rescaled to its thickness, with the top layer's single
scattering in closed form, and every bin is fitted, those near the beam
included.  The fit's defaults for such a stack: from the generic template
of :func:`fit_template`, short Levenberg-Marquardt rounds from several coat
thicknesses pick the basin, rounds on histories centred at each round's
start refine it, and a last round fits the mean of several seeds' models;
the model's own Monte Carlo noise is in the error bars (``--quick``: no
starts, two seeds).  Diffusion (``model="diffusion"``), which this demo used before, misses
the capture at the true stack by 20% to a factor of 4 (the coat is under one
transport mean free path thick, the base's blue channel has a reduced albedo
of 0.67) and returned coefficients tens of percent wrong.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from layerlux.profiles.layer import Layer, LayerStack, atomic_path, write_text_atomic

__all__ = ["run_demo", "DEFAULTS", "QUICK", "EDITS", "FIT_OPTIONS", "fit_template", "edited_materials"]

#: the full demo: mesh size, remesh vertex budget, image size, basis, fit budgets
DEFAULTS = dict(
    size_mm=50.0,
    vertices=30_000,
    image_size=(800, 600),
    basis=64,
    global_evaluations=None,  # the fit's own defaults
    local_evaluations=None,
    mc_seeds=None,
    mc_packets=None,
    global_algorithm=None,
)
#: a fast run for tests: a coarse mesh, a small picture, a short fit
QUICK = dict(
    size_mm=20.0,
    vertices=1_500,
    image_size=(96, 72),
    basis=16,
    global_evaluations=60,
    local_evaluations=300,
    mc_seeds=2,
    mc_packets=100_000,  # a third of the fit's default: the quick fit's simulations a third as long
    global_algorithm="none",  # the layered fit's starts cost three short rounds; a quick run starts at the template
)
#: the forward model and window of the fit (see the module notes): the fit's defaults (the exact model)
FIT_OPTIONS = dict(r_min_mfp=None, seed=0)
#: bounds of the coat's thickness, mm
THICKNESS_BOUNDS = (0.01, 5.0)
#: the two edits of the fitted material: (file stem, short title, description)
EDITS = (
    ("thick_coat", "edit: coat 4x as thick", "the coat 4x as thick, everything else as fitted"),
    ("blue_base", "edit: bluish base", "the base's sigma_a reversed across channels (R <-> B), so that it absorbs red "
     "most and blue least; everything else as fitted"),
)
#: display names and units of the coat's coordinates in the summary (the base's are made from their labels)
_PARAM_NAMES = {
    "layers[0].sigma_a": ("coat sigma_a (all channels)", "mm^-1"),
    "layers[0].sigma_s_prime": ("coat sigma_s' (all channels)", "mm^-1"),
    "layers[0].thickness": ("coat thickness", "mm"),
}

#: what load_or_precompute's status means, in words
_STATUS = {"hit": "loaded from the cache", "miss": "computed and cached", "stale": "recomputed (the cache was stale)",
           "off": "computed (no cache)"}  # fmt: skip

Log = Callable[[str], None]
Progress = Callable[[str, float, float], None]


# -- files -------------------------------------------------------------------------------------
def _inputs(sample_dir) -> dict[str, Path]:
    """The demo's input files, checked to exist (one-line ValueError otherwise)."""
    d = Path(sample_dir)
    if not d.is_dir():
        raise ValueError(f"sample folder {str(sample_dir)!r} does not exist (expected the repository's sample_data/)")
    files = {"capture": d / "coated" / "capture.json", "truth": d / "coated" / "material.json", "mesh": d / "bunny.ply"}
    for path in files.values():
        if not path.is_file():
            raise ValueError(f"sample folder {str(sample_dir)!r} lacks {path.relative_to(d)}")
    return files


def _prepare_out(out_dir) -> tuple[Path, Path, list[Path]]:
    """Make the output folder and, inside it, the hidden folder the run writes into.

    Returns (the output folder, the staging folder, the folders made for them,
    deepest first): the run's files are moved into the output folder only when
    every stage has succeeded (:func:`_publish`); a failed run removes what it
    made (:func:`_abandon`), so nothing of it remains.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output folder {str(out_dir)!r} exists and is not a folder")
    made = [d for d in (out, *out.parents) if not d.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".demo-partial.", dir=out))
    except OSError as exc:
        _remove_folders(made)
        raise ValueError(f"cannot write to output folder {str(out_dir)!r}: {exc.strerror or exc}") from None
    return out, stage, made


def _publish(stage: Path, out: Path, files: dict[str, Path]) -> None:
    """Move every staged file into the output folder (replacing older ones of the same name)."""
    for path in files.values():
        os.replace(stage / path.name, out / path.name)
    os.rmdir(stage)


def _abandon(stage: Path, made: list[Path]) -> None:
    """Delete a failed run's staging folder and the folders made for it."""
    shutil.rmtree(stage, ignore_errors=True)
    _remove_folders(made)


def _remove_folders(made: list[Path]) -> None:
    for d in made:  # deepest first; only if nothing else is in them
        try:
            d.rmdir()
        except OSError:
            pass


def _check_options(opts: dict) -> None:
    if not (isinstance(opts["size_mm"], (int, float)) and math.isfinite(opts["size_mm"]) and opts["size_mm"] > 0):
        raise ValueError(f"size_mm must be a positive number of mm, got {opts['size_mm']!r}")
    if not (isinstance(opts["vertices"], int) and 100 <= opts["vertices"] <= 500_000):
        raise ValueError(f"vertices must be an integer in [100, 500000], got {opts['vertices']!r}")
    w, h = opts["image_size"]
    if not (isinstance(w, int) and isinstance(h, int) and 16 <= w <= 8192 and 16 <= h <= 8192):
        raise ValueError(f"image_size must be two integers in [16, 8192], got {opts['image_size']!r}")
    if not (isinstance(opts["basis"], int) and 4 <= opts["basis"] <= 1024):
        raise ValueError(f"basis must be an integer in [4, 1024], got {opts['basis']!r}")


# -- materials ---------------------------------------------------------------------------------
def fit_template(truth: LayerStack) -> tuple[LayerStack, list[str]]:
    """The two-layer template and its free parameters.

    The indices are the sample's (``truth``'s: they are recorded with a
    capture, not fitted); every coefficient and the thickness start from
    generic values (coat sigma_a 0.01, sigma_s' 1 mm^-1, 0.5 mm; base
    sigma_a 0.1, sigma_s' 1 mm^-1), not from the truth.
    """
    if len(truth.layers) != 2 or not truth.layers[1].semi_infinite:
        raise ValueError("the coated sample's material.json must hold a coat over a semi-infinite base")
    coat, base = truth.layers
    template = LayerStack(
        (Layer(0.01, 1.0, coat.eta, 0.5, name=coat.name or "coat"), Layer(0.1, 1.0, base.eta, math.inf, name=base.name or "base")),
        name="fit",
    )
    free = ["0.sigma_a:shared", "0.sigma_s_prime:shared", "0.thickness", "1.sigma_a", "1.sigma_s_prime"]
    return template, free


def edited_materials(fitted: LayerStack) -> dict[str, LayerStack]:
    """The two edits of :data:`EDITS`, keyed by their file stem."""
    coat, base = fitted.layers[0], fitted.layers[1:]
    thick = LayerStack((coat.replace(thickness=4.0 * coat.thickness),) + tuple(base), name="edit: coat x4")
    last = fitted.layers[-1]
    blue = LayerStack(fitted.layers[:-1] + (last.replace(sigma_a=np.asarray(last.sigma_a)[::-1].copy()),),
                      name="edit: bluish base")  # fmt: skip
    return {"thick_coat": thick, "blue_base": blue}


# -- plots -------------------------------------------------------------------------------------
_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _param_rows(res, truth: LayerStack) -> list[dict]:
    """One row per fitted coordinate: name, unit, value, 1-sigma, truth, relative error, within 2 sigma."""
    rows = []
    for i, label in enumerate(res.labels):
        layer_s, _, rest = label.partition(".")
        if label == "scale" or label.startswith("scale["):
            continue
        li = int(layer_s[len("layers["):-1])
        name, _, chan = rest.partition("[")
        layer = truth.layers[li]
        if name == "thickness":
            t = float(layer.thickness)
        else:
            arr = np.asarray(getattr(layer, name), float)
            t = float(arr["RGB".index(chan[0])]) if chan else float(arr[0])
        pretty, unit = _PARAM_NAMES.get(label, (None, None))
        if pretty is None:
            pname = "sigma_a" if name == "sigma_a" else "sigma_s'"
            which = f"[{chan[0]}]" if chan else "(all channels)"
            pretty, unit = f"{layer.name or f'layer {li}'} {pname} {which}", "mm^-1"
        v, s = float(res.values[i]), float(res.stderr[i])
        rows.append(dict(label=label, name=pretty, unit=unit, value=v, stderr=s, truth=t, rel_error=v / t - 1.0,
                         within_2sigma=bool(math.isfinite(s) and abs(v - t) <= 2.0 * s),
                         constrained=bool(res.constrained[i])))  # fmt: skip
    return rows


def _plot_fit(path: Path, res, rows: list[dict]) -> None:
    """Data and model with error bars, the residuals, and each parameter / truth with 1- and 2-sigma bars."""
    plt = _plt()
    fig = plt.figure(figsize=(13.0, 6.8), dpi=100)
    gs = fig.add_gridspec(2, 2, width_ratios=[1.5, 1.0], height_ratios=[3, 1], wspace=0.35)
    ax = fig.add_subplot(gs[0, 0])
    axr = fig.add_subplot(gs[1, 0], sharex=ax)
    axp = fig.add_subplot(gs[:, 1])
    r = res.r_mm
    for c, col in enumerate(_COLOURS):
        m = res.mask[c]
        y, e = res.data[c], res.data_stderr[c]
        ax.errorbar(r[m], y[m], yerr=np.minimum(e[m], 0.95 * y[m]), fmt="o", ms=2.5, color=col, alpha=0.55, lw=0.8,
                    label=f"{'RGB'[c]} data (fitted bins)")  # fmt: skip
        rest = ~m & (y > 0)
        if rest.any():
            ax.plot(r[rest], y[rest], "x", ms=3, color=col, alpha=0.3)
        ax.plot(r, np.where(res.model[c] > 0, res.model[c], np.nan), "-", color=col, lw=1.3, label=f"{'RGB'[c]} model")
        axr.plot(r[m], res.residuals[c, m], "o", ms=2.5, color=col)
    ax.set_yscale("log")
    ax.set_ylabel("Q = pi L / P  (mm$^{-2}$)")
    status = res.status if res.success else f"NOT accepted: {res.status}"
    model = "exact model" if res.radiance_model == "exact" else f"{res.layer_model} layers, {res.radiance_model} radiance"
    ax.set_title(f"two-layer fit ({model}): {status}, "
                 f"reduced chi$^2$ {res.reduced_chi2:.3g}\nx: bins left out of the fit", fontsize=9)  # fmt: skip
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.25)
    axr.axhline(0.0, color="k", lw=0.8)
    axr.set_xlabel("r (mm)")
    axr.set_ylabel("residual (sigma)")
    axr.grid(True, alpha=0.25)
    # parameters: fitted / truth on a log axis, with the 1- and 2-sigma ranges
    n = len(rows)
    ys = np.arange(n)[::-1]
    for y, row in zip(ys, rows):
        ratio = row["value"] / row["truth"]
        s = row["stderr"] / row["truth"] if math.isfinite(row["stderr"]) else np.nan
        col = "tab:green" if row["within_2sigma"] else "tab:red"
        if np.isfinite(s):
            axp.plot([max(ratio - 2 * s, 1e-3), ratio + 2 * s], [y, y], color=col, lw=1.0, alpha=0.5)
            axp.plot([max(ratio - s, 1e-3), ratio + s], [y, y], color=col, lw=3.0)
        axp.plot([ratio], [y], "o", color=col, ms=5)
        err = f"+- {row['stderr']:.2g}" if math.isfinite(row["stderr"]) else "(unconstrained)"
        axp.annotate(f"{row['value']:.3g} {err}\ntruth {row['truth']:.3g}", (ratio, y), textcoords="offset points",
                     xytext=(6, 4), fontsize=6.5)  # fmt: skip
    axp.axvline(1.0, color="k", lw=0.8)
    axp.set_xscale("log")
    lo = min(0.3, min(r_["value"] / r_["truth"] for r_ in rows) / 1.5) if rows else 0.3
    hi = max(3.0, max(r_["value"] / r_["truth"] for r_ in rows) * 3.0) if rows else 3.0
    axp.set_xlim(lo, hi)
    axp.set_yticks(ys)
    axp.set_yticklabels([row["name"] for row in rows], fontsize=7)
    axp.set_xlabel("fitted / truth  (thick bar 1 sigma, thin bar 2 sigma)")
    axp.set_title("parameters against the ground truth\ngreen: truth within 2 sigma", fontsize=9)
    axp.grid(True, which="both", axis="x", alpha=0.25)
    fig.subplots_adjust(left=0.07, right=0.97, top=0.9, bottom=0.08)
    fig.savefig(path, format="png")
    plt.close(fig)


def _plot_layered(path: Path, profile, fitted: LayerStack, truth: LayerStack) -> None:
    """R(r) of the fitted and the true stack (profiles core) and the measured Q(r)."""
    from layerlux import profiles

    plt = _plt()
    r_hi = float(profile.r_hi_mm[-1])
    r = np.linspace(0.02, r_hi, 600)
    # diffusion: the model the fit and the renderer used (the layered exact model is a Monte Carlo run per stack)
    R_fit = profiles.reflectance(fitted, r, model="diffusion")
    R_true = profiles.reflectance(truth, r, model="diffusion")
    fig, (ax, axq) = plt.subplots(2, 1, figsize=(8.0, 7.0), dpi=100, sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    pos = profile.value > 0
    for c, col in enumerate(_COLOURS):
        ax.semilogy(r, R_fit[c], "-", color=col, lw=1.5, label=f"fitted stack ({'RGB'[c]})")
        ax.semilogy(r, R_true[c], "--", color=col, lw=1.2, label=f"ground truth stack ({'RGB'[c]})")
        m = pos[c]
        ax.semilogy(profile.r_mm[m], profile.value[c, m], ".", ms=3, color=col, alpha=0.6, label=f"measured Q ({'RGB'[c]})")
    floor = max(float(np.max(R_true)) * 1e-9, 1e-12)
    for c, col in enumerate(_COLOURS):
        # the ratio only where both profiles are above the plot's floor (beyond it they are numerical noise)
        ok = (R_fit[c] > floor) & (R_true[c] > floor)
        ratio = np.full_like(r, np.nan)
        ratio[ok] = R_fit[c, ok] / R_true[c, ok]
        axq.plot(r, ratio, color=col, lw=1.2)
    near = r >= 0.05  # a thin coat's R(r) rises steeply at the very centre; keep the axis on the data
    top = 3.0 * max(float(np.max(profile.value)), float(np.max(R_true[:, near])), float(np.max(R_fit[:, near])))
    ax.set_ylim(floor, top)
    ax.set_ylabel("R(r), Q(r)  (mm$^{-2}$)")
    ax.set_title(f"layered profile: fitted ({_stack_text(fitted)}) vs ground truth ({_stack_text(truth)})\n"
                 "(R: diffuse exitance of a point source, diffusion as fitted; Q: measured, beam of 0.15 mm)", fontsize=8)  # fmt: skip
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=6.5, ncol=3)
    axq.axhline(1.0, color="k", lw=0.8)
    axq.set_yscale("log")
    axq.set_ylabel("R fitted / R truth")
    axq.set_xlabel("r (mm)")
    axq.grid(True, which="both", alpha=0.25)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def _stack_text(stack: LayerStack) -> str:
    return " / ".join(layer.name if layer.semi_infinite else f"{layer.name} {layer.thickness:.3g} mm" for layer in stack.layers)


def _plot_renders(path: Path, images: dict[str, np.ndarray], titles: dict[str, str]) -> None:
    plt = _plt()
    n = len(images)
    h, w = next(iter(images.values())).shape[:2]
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.6 * h / w + 0.5), dpi=110)
    for ax, (key, img) in zip(np.atleast_1d(axes), images.items()):
        ax.imshow(img)
        ax.set_title(titles[key], fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


# -- the pipeline --------------------------------------------------------------------------------
class _Clock:
    """Stage timings, and one log line per stage with the time since the start."""

    def __init__(self, log: Log):
        self.t0 = time.perf_counter()
        self.log = log
        self.timings: dict[str, float] = {}
        self._stage = None
        self._ts = 0.0

    def start(self, stage: str, what: str) -> None:
        self._stage, self._ts = stage, time.perf_counter()
        self.log(f"[{self._ts - self.t0:6.1f} s] {stage}: {what} ...")

    def done(self, text: str) -> None:
        now = time.perf_counter()
        dt = now - self._ts
        self.timings[self._stage] = dt
        self.log(f"[{now - self.t0:6.1f} s] {self._stage}: {text} ({dt:.1f} s)")

    @property
    def total(self) -> float:
        return time.perf_counter() - self.t0


def _collect(caught, notes: list[str], stage: str) -> None:
    for w in caught:
        text = f"{stage}: {w.message}"
        if text not in notes:
            notes.append(text)


def run_demo(
    sample_dir="sample_data",
    out_dir="out",
    *,
    quick: bool = False,
    size_mm: float | None = None,
    vertices: int | None = None,
    image_size: tuple[int, int] | None = None,
    basis: int | None = None,
    cache=None,
    log: Log | None = None,
    progress: Progress | None = None,
) -> dict:
    """Run the demo (see the module notes) and return what it made.

    Parameters
    ----------
    sample_dir : path
        The folder with ``coated/`` and ``bunny.ply`` (the repository's
        ``sample_data``).
    out_dir : path
        Made if missing; the outputs are written into it.
    quick : bool
        Use :data:`QUICK` instead of :data:`DEFAULTS` (a coarse mesh, a small
        picture, a short fit: for tests).
    size_mm, vertices, image_size, basis : optional
        Override the preset: the mesh's largest extent (mm), the remesh's
        vertex budget, the picture (width, height) in pixels, the number of
        profile basis functions.
    cache : path, optional
        Transport cache folder (:func:`layerlux.render.load_or_precompute`);
        None computes the transport without caching it.
    log : callable, optional
        ``log(line)``: one line per stage start and end, with the time since
        the start; also notes (warnings).  Default: nothing.
    progress : callable, optional
        ``progress(stage, done, total)`` during the long stages ("acquire",
        "fit", "irradiance", "transport").

    Returns
    -------
    dict
        ``profile`` (RadialProfile), ``fit`` (FitResult), ``truth``,
        ``fitted`` and ``edits`` (LayerStack), ``parameters`` (rows of the
        summary table), ``timings`` (stage -> s), ``total_s``, ``files``
        (name -> Path), ``mesh`` (vertices, triangles, edge, size), ``notes``
        (warning texts), ``transport_status``.
    """
    from layerlux.acquire import Capture

    opts = dict(QUICK if quick else DEFAULTS)
    for key, val in (("size_mm", size_mm), ("vertices", vertices), ("image_size", image_size), ("basis", basis)):
        if val is not None:
            opts[key] = tuple(val) if key == "image_size" else val
    _check_options(opts)
    files_in = _inputs(sample_dir)
    truth = LayerStack.from_json(files_in["truth"])
    capture = Capture.from_json(files_in["capture"])
    from layerlux.render import load_mesh

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mesh = load_mesh(files_in["mesh"], size_mm=opts["size_mm"])  # a bad mesh is refused before any work
    if cache is not None:
        _check_cache(cache)
    out, stage, made = _prepare_out(out_dir)
    try:
        result = _run_stages(stage, out, dict(opts, quick=quick), files_in, truth, capture, mesh, caught, cache, log,
                             progress)  # fmt: skip
        _publish(stage, out, result["files"])
    except BaseException:
        _abandon(stage, made)
        raise
    return result


def _check_cache(cache) -> None:
    """The transport cache folder must be one that can be written (made if missing)."""
    folder = Path(cache)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--cache {str(cache)!r} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"--cache {str(cache)!r} cannot be written: {exc.strerror or exc}") from None


def _run_stages(stage, out, opts, files_in, truth, capture, mesh, mesh_notes, cache, log, progress) -> dict:
    """The demo's stages, writing into the staging folder ``stage`` (published into ``out`` after)."""
    from layerlux import profiles
    from layerlux.acquire import measure_with_image
    from layerlux.acquire.plot import plot_profile
    from layerlux.fit.choices import MIN_SNR
    from layerlux.fit import fit_profile

    template, free = fit_template(truth)
    final = out
    out = stage
    say = log or (lambda line: None)
    report = progress or (lambda stage, done, total: None)
    clock = _Clock(say)
    notes: list[str] = []
    files: dict[str, Path] = {}

    # 1. acquire ------------------------------------------------------------------------------
    clock.start("acquire", f"measuring {files_in['capture']}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = measure_with_image(capture, progress=lambda f: report("acquire", f, 1.0))
        prof = m.profile
        files["profile"] = out / "profile.json"
        prof.to_json(files["profile"])
        files["profile_plot"] = out / "profile.png"
        with atomic_path(files["profile_plot"]) as tmp:
            plot_profile(tmp, prof, title=capture.name, image=m.image, valid=m.valid, plane=m.plane,
                         fit_min_snr=MIN_SNR)  # fmt: skip
    _collect(caught, notes, "acquire")
    clock.done(f"{prof.n_bins} bins out to {prof.r_hi_mm[-1]:.3g} mm, {'absolute' if prof.absolute else 'relative'}; "
               f"wrote profile.json, profile.png")  # fmt: skip

    # 2. fit ----------------------------------------------------------------------------------
    clock.start("fit", f"{len(free)} groups of free parameters ({', '.join(free)})")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = fit_profile(prof, template, free=free, bounds={"thickness": THICKNESS_BOUNDS},
                          global_evaluations=opts["global_evaluations"], local_evaluations=opts["local_evaluations"],
                          mc_seeds=opts["mc_seeds"], mc_packets=opts["mc_packets"], global_algorithm=opts["global_algorithm"], input_path=str(final / "profile.json"), progress=lambda f: report("fit", f, 1.0), **FIT_OPTIONS)  # fmt: skip
    _collect(caught, notes, "fit")
    if not np.all(np.isfinite(res.values)):
        raise ValueError(f"the fit returned non-finite parameters ({res.message})")
    fitted = LayerStack(res.stack.layers, name="fitted")
    rows = _param_rows(res, truth)
    files["material"] = out / "material_fit.json"
    res.to_json(files["material"])
    files["fit_plot"] = out / "fit.png"
    with atomic_path(files["fit_plot"]) as tmp:
        _plot_fit(tmp, res, rows)
    n2 = sum(r["within_2sigma"] for r in rows)
    status = "converged" if res.success else f"NOT accepted ({res.message.split('; ')[0]})"
    clock.done(f"{status}, reduced chi2 {res.reduced_chi2:.3g}, "
               f"{res.n_evaluations} evaluations; {n2} of {len(rows)} parameters within 2 sigma of the truth; "
               "wrote material_fit.json, fit.png")  # fmt: skip

    # 3. layered profiles ---------------------------------------------------------------------
    clock.start("layered profile", "R(r) of the fitted and the true stack")
    edits = edited_materials(fitted)
    for stem, stack in edits.items():
        files[f"material_{stem}"] = out / f"material_{stem}.json"
        stack.to_json(files[f"material_{stem}"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        files["layered_plot"] = out / "layered_profile.png"
        with atomic_path(files["layered_plot"]) as tmp:
            _plot_layered(tmp, prof, fitted, truth)
        totals = {k: profiles.total_reflectance(s) for k, s in {"fitted": fitted, "truth": truth, **edits}.items()}
    _collect(caught, notes, "layered profile")
    clock.done("wrote layered_profile.png, " + ", ".join(f"material_{k}.json" for k in edits))

    # 4. mesh ---------------------------------------------------------------------------------
    from layerlux.profiles.wavelet import choose_r_max, make_basis
    from layerlux.render import (
        Camera,
        DirectionalLight,
        Lighting,
        Renderer,
        choose_edge_length,
        create_context,
        load_or_precompute,
        remesh,
        tonemap,
        write_png,
    )

    materials = {"fitted": fitted, **edits, "truth": truth}
    w, h = opts["image_size"]
    clock.start("mesh", f"loading {files_in['mesh'].name} at {opts['size_mm']:g} mm, remeshing to ~{opts['vertices']} vertices")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        edge = choose_edge_length(list(materials.values()), object_size_mm=mesh.extent_mm, image_px=max(w, h),
                                  surface_area_mm2=mesh.surface_area_mm2, max_vertices=opts["vertices"])  # fmt: skip
        mesh = remesh(mesh, edge)
    _collect(list(mesh_notes) + list(caught), notes, "mesh")
    mesh_info = dict(vertices=mesh.n_vertices, triangles=mesh.n_faces, edge_mm=float(mesh.mean_edge_mm), size_mm=float(mesh.extent_mm))
    clock.done(f"{mesh.n_vertices} vertices, {mesh.n_faces} triangles, mean edge {mesh.mean_edge_mm:.3g} mm")

    # 5. precompute: one transport for every material -------------------------------------------
    camera = Camera.auto(mesh, w / h)
    view = camera.view()
    right, up, back = view[0, :3], view[1, :3], view[2, :3]
    toward = back + 0.8 * up - 0.6 * right  # a light from above the camera's left shoulder, as `render` uses
    lighting = Lighting((DirectionalLight(-toward / np.linalg.norm(toward), 1.0),))
    r_max = choose_r_max(list(materials.values()), 0.999, mesh.diameter_mm)
    prof_basis = make_basis("box", r_max, opts["basis"])
    eta = fitted.layers[0].eta
    clock.start("precompute", f"irradiance and transports, {opts['basis']} box functions on [0, {r_max:.3g}] mm")
    ctx = create_context()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            transport, status = load_or_precompute(mesh, lighting, prof_basis.edges_mm, eta=eta, cache=cache, ctx=ctx,
                                                   progress=report)  # fmt: skip
        _collect(caught, notes, "precompute")
        clock.done(f"transport {_STATUS[status]}, {transport.nbytes / 2**20:.1f} MiB")

        # 6. render -----------------------------------------------------------------------------
        clock.start("render", f"{len(materials)} pictures at {w}x{h} from the one transport")
        images: dict[str, np.ndarray] = {}
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with Renderer(mesh, transport, lighting, size=(w, h), camera=camera, ctx=ctx) as renderer:
                for i, (key, stack) in enumerate(materials.items()):
                    renderer.set_material(stack, prof_basis)
                    images[key] = renderer.render()
                    report("render", i + 1, len(materials))
        _collect(caught, notes, "render")
    finally:
        ctx.release()
    appearance = image_difference(images["fitted"], images["truth"])
    # one exposure for all (the fitted picture's), so that brightness differences show
    _, exposure = tonemap(images["fitted"])
    pictures = {}
    for key, img in images.items():
        rgb, _ = tonemap(img, exposure=exposure)
        pictures[key] = rgb
        files[f"render_{key}"] = out / f"render_{key}.png"
        with atomic_path(files[f"render_{key}"]) as tmp:
            write_png(tmp, rgb)
    titles = {"fitted": "fitted material", "truth": "ground truth"}
    titles.update({stem: title for stem, title, _ in EDITS})
    files["renders"] = out / "renders.png"
    with atomic_path(files["renders"]) as tmp:
        _plot_renders(tmp, pictures, titles)
    clock.done(f"wrote {', '.join(f'render_{k}.png' for k in materials)}, renders.png (exposure {exposure:.3g})")

    # 7. summary ------------------------------------------------------------------------------
    result = dict(
        profile=prof, fit=res, truth=truth, fitted=fitted, edits=edits, parameters=rows, totals=totals,
        timings=clock.timings, files=files, mesh=mesh_info, notes=notes, transport_status=status,
        appearance=appearance,
        options=dict(opts, r_max_mm=float(r_max), exposure=exposure),
    )  # fmt: skip
    files["summary"] = out / "summary.md"
    result["total_s"] = clock.total
    write_text_atomic(files["summary"], summary_markdown(result))
    for key, path in files.items():
        files[key] = final / path.name
    say(f"[{clock.total:6.1f} s] wrote {files['summary']}; all outputs are in {final}")
    return result


def image_difference(image, reference) -> dict:
    """How far ``image`` is from ``reference`` (both (h, w, 4) linear radiance and
    coverage), over the pixels both cover: the relative RMSE of the RGB
    radiance, the median and 95th percentile of the per-pixel relative error
    of the luminance over the lit pixels (above 5% of the reference's 99th
    percentile), and the ratio of the mean radiance per channel."""
    a, b = np.asarray(image, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    both = (a[..., 3] > 0) & (b[..., 3] > 0)
    if not np.any(both):
        raise ValueError("the two pictures cover no common pixel")
    x, y = a[both, :3], b[both, :3]
    lum = np.array([0.2126, 0.7152, 0.0722])
    lx, ly = x @ lum, y @ lum
    lit = ly > 0.05 * np.percentile(ly, 99)
    rel = np.abs(lx[lit] - ly[lit]) / ly[lit]
    return dict(
        rmse=float(np.sqrt(np.mean((x - y) ** 2)) / np.sqrt(np.mean(y**2))),
        median=float(np.median(rel)),
        p95=float(np.percentile(rel, 95)),
        mean_ratio=(x.mean(axis=0) / np.maximum(y.mean(axis=0), 1e-300)).tolist(),
        pixels=int(np.count_nonzero(lit)),
    )


# -- summary -------------------------------------------------------------------------------------
def _appearance_text(d: dict) -> str:
    ratio = ", ".join(f"{x:.3f}" for x in d["mean_ratio"])
    return (
        f"Appearance, fitted against ground-truth render (linear radiance, same transport): relative RMSE "
        f"{100 * d['rmse']:.1f}%, per-pixel luminance error median {100 * d['median']:.1f}% and 95th percentile "
        f"{100 * d['p95']:.1f}% over {d['pixels']} lit pixels; mean radiance fitted / truth (R, G, B) {ratio}."
    )


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "inf"
    return f"{x:.4g}"


def _factors(rows: list[dict]) -> str:
    """fitted / truth per parameter group, as "coat thickness x0.46, base sigma_a x0.14-0.31, ..."."""
    groups: dict[str, list[float]] = {}
    for r in rows:
        key = r["name"].split(" [")[0].replace(" (all channels)", "")
        groups.setdefault(key, []).append(r["value"] / r["truth"])
    parts = []
    for key, f in groups.items():
        lo, hi = min(f), max(f)
        a, b = f"{lo:.2g}", f"{hi:.2g}"
        parts.append(f"{key} x{a}" if a == b else f"{key} x{a}-{b}")
    return ", ".join(parts)


def summary_markdown(result: dict) -> str:
    """The Markdown summary of a :func:`run_demo` result."""
    res, rows, opts = result["fit"], result["parameters"], result["options"]
    truth, fitted, totals = result["truth"], result["fitted"], result["totals"]
    n2 = sum(r["within_2sigma"] for r in rows)
    med = float(np.median([abs(r["rel_error"]) for r in rows])) if rows else float("nan")
    lines = [
        "# layerlux demo: acquire -> fit -> layered profile -> precompute -> render",
        "",
        "Input: the synthetic Monte Carlo capture `coated/` (a 0.3 mm coat over a half-space base; ground truth in "
        "`coated/material.json`) and the scanned Stanford bunny, scaled to "
        f"{opts['size_mm']:g} mm across{' (quick mode)' if opts.get('quick') else ''}.",
        "",
        "## Fit against the ground truth",
        "",
        f"Template: coat sigma_a and sigma_s' (one value for all channels) and thickness, base sigma_a and sigma_s' per "
        f"channel free; indices given (coat {truth.layers[0].eta:g}, base {truth.layers[1].eta:g}). Forward model: "
        f"{res.provenance.get('forward_model', res.radiance_model)}; every bin with a signal-to-noise "
        "ratio of 3 or more fitted, the ones near the beam included (`r_min_mfp=None`). "
        f"Fit {'converged (' + res.message + ')' if res.success else '**not accepted** (' + res.message + ')'}; reduced chi^2 "
        f"{res.reduced_chi2:.3g} on {res.dof} degrees of freedom"
        + (" (1-sigma errors scaled by its square root)" if res.covariance_scaled else "")
        + f"; {res.n_evaluations} model evaluations.",
        "",
        "| parameter | fitted | 1-sigma | truth | relative error | within 2 sigma? |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        sig = _num(r["stderr"]) if math.isfinite(r["stderr"]) else "unconstrained"
        lines.append(f"| {r['name']} ({r['unit']}) | {_num(r['value'])} | {sig} | {_num(r['truth'])} | "
                     f"{100 * r['rel_error']:+.1f}% | {'yes' if r['within_2sigma'] else 'no'} |")  # fmt: skip
    lines += [
        "",
        f"{n2} of {len(rows)} parameters are within 2 sigma of the truth; the median relative error is "
        f"{100 * med:.0f}%; fitted / truth: {_factors(rows)}. The error bars are statistical: the capture's noise "
        "(camera and its Monte Carlo appearance)"
        + (f" and {res.model_noise}" if res.model_noise else "")
        + (", scaled by the square root of the reduced chi^2" if res.covariance_scaled else "")
        + "; they do not cover a bias of the model (the layered model's near-beam smoothing is measured at a few % "
        "there). Compare the appearance, the total diffuse reflectance of each stack (the exact model):",
        "",
        "| stack | R | G | B |",
        "| --- | --- | --- | --- |",
        f"| fitted | {' | '.join(f'{x:.4f}' for x in totals['fitted'])} |",
        f"| ground truth | {' | '.join(f'{x:.4f}' for x in totals['truth'])} |",
        f"| fitted / truth | {' | '.join(f'{a / b:.3f}' for a, b in zip(totals['fitted'], totals['truth']))} |",
        "",
        f"Fitted stack: {_stack_text(fitted)}. Ground truth: {_stack_text(truth)}.",
        "",
        "## Renders",
        "",
        *([f"The bunny is drawn {opts['size_mm']:g} mm across, not at the scan's 156 mm: this material's light "
           "spreads over a few mm, which at 156 mm is only a few pixels of the picture, and the same vertex budget "
           "would give edges 3x as long (several of the coat's mean free paths).", ""]
          if opts["size_mm"] < 156 else []),
        f"One transport precompute ({result['mesh']['vertices']} vertices, mean edge {result['mesh']['edge_mm']:.3g} mm, "
        f"{opts['basis']} box functions on [0, {opts['r_max_mm']:.3g}] mm, one directional light; transport "
        f"{_STATUS[result['transport_status']]}) serves all four pictures ({opts['image_size'][0]}x{opts['image_size'][1]}, "
        f"one exposure, {opts['exposure']:.3g}). Edits of the fitted material:",
        "",
    ]
    for stem, _, desc in EDITS:
        lines.append(f"- `{stem}`: {desc} ({_stack_text(result['edits'][stem])}; total R "
                     f"{', '.join(f'{x:.3f}' for x in totals[stem])})")  # fmt: skip
    lines += [
        "",
        "| fitted | thick coat | blue base | ground truth |",
        "| --- | --- | --- | --- |",
        "| ![fitted](render_fitted.png) | ![thick coat](render_thick_coat.png) | ![blue base](render_blue_base.png) "
        "| ![truth](render_truth.png) |",
        "",
        _appearance_text(result["appearance"]),
        "",
        "## Stage timings",
        "",
        "| stage | wall time (s) |",
        "| --- | --- |",
    ]
    for stage, dt in result["timings"].items():
        lines.append(f"| {stage} | {dt:.1f} |")
    lines += [
        f"| total | {result['total_s']:.1f} |",
        "",
        "## Files",
        "",
        "- [profile.json](profile.json): the measured profile (layerlux.profile/1); plot: [profile.png](profile.png)",
        "- [material_fit.json](material_fit.json): the fitted material with its `fit` section; plot with "
        "uncertainties: [fit.png](fit.png)",
        "- [layered_profile.png](layered_profile.png): R(r) of the fitted and the true stack, and the measured profile",
        "- [material_thick_coat.json](material_thick_coat.json), [material_blue_base.json](material_blue_base.json): the edits",
        "- [render_fitted.png](render_fitted.png), [render_thick_coat.png](render_thick_coat.png), "
        "[render_blue_base.png](render_blue_base.png), [render_truth.png](render_truth.png), side by side: "
        "[renders.png](renders.png)",
        "",
        "![fit](fit.png)",
        "",
        "![layered profile](layered_profile.png)",
        "",
    ]
    if result["notes"]:
        lines += ["## Notes (warnings raised on the way)", ""] + [f"- {n}" for n in result["notes"]] + [""]
    return "\n".join(lines)
