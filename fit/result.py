"""`FitResult`: the fitted stack, its uncertainties, and how the fit went; material JSON and plot.

Units: coefficients in mm^-1, thickness in mm, Q in mm^-2 (per unit incident
power); per-bin arrays (3, n), channel first.

Uncertainties come from the Jacobian J of the normalised residuals with
respect to the optimiser's coordinates theta (log of the positive quantities,
eta itself) at the optimum, by central differences:

    C_theta = (J^T J)^-1 * max(1, chi^2_red),

the Gauss-Newton covariance of weighted least squares, inflated by the
reduced chi-square when that exceeds 1 (the error bars then do not cover the
misfit: model error, or correlated noise the error bars do not carry), as
with scipy.optimize.curve_fit's ``absolute_sigma=False``.  A free scale is a
column of J like any coordinate.  Physical 1-sigma errors follow to first
order (value * sigma_theta for a log coordinate).  Directions in which the
data do not constrain the fit (eigenvalues of J^T J below 1e-12 of the
largest) get an infinite variance instead of being dropped, and a
coordinate is reported as unconstrained when its sigma_theta exceeds
:data:`UNCONSTRAINED_LOG_SIGMA` (a factor of e^0.5 = 1.65 for a log
coordinate; 0.25 for eta).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from layerlux import __version__
from layerlux.profiles.layer import LayerStack

from .params import CHANNELS

__all__ = ["FitResult", "FitWarning", "FIT_FORMAT", "covariance", "UNCONSTRAINED_LOG_SIGMA"]

FIT_FORMAT = "layerlux.fit/1"
#: sigma of a log coordinate above which a parameter counts as unconstrained
UNCONSTRAINED_LOG_SIGMA = 0.5
#: the same for eta (a linear coordinate)
UNCONSTRAINED_ETA_SIGMA = 0.25


class FitWarning(UserWarning):
    """A fit result that is usable but suspect (a parameter the data do not constrain, one at a bound)."""


def covariance(J: np.ndarray, chi2: float, dof: int) -> tuple[np.ndarray, bool]:
    """Gauss-Newton covariance (n, n) of the coordinates and whether it was inflated by chi^2_red.

    Null directions of J^T J get an infinite variance (see the module notes).
    """
    n = J.shape[1]
    if n == 0:
        return np.zeros((0, 0)), False
    A = J.T @ J
    lam, V = np.linalg.eigh(A)
    top = float(lam.max()) if lam.size else 0.0
    good = lam > max(top, 0.0) * 1e-12
    C = (V[:, good] / lam[good]) @ V[:, good].T
    # a coordinate with weight in a null direction has an unbounded variance
    hit = (V[:, ~good] ** 2).sum(axis=1) > 1e-6
    C[hit, :] = 0.0
    C[:, hit] = 0.0
    C[hit, hit] = np.inf
    red = chi2 / dof if dof > 0 else math.inf
    inflate = math.isfinite(red) and red > 1.0
    if inflate:
        C = C * red
    return C, inflate


def _json_num(x):
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class FitResult:
    """The outcome of :func:`layerlux.fit.fit_profile`.

    Attributes
    ----------
    stack : LayerStack
        The template with the fitted values put in.
    template : LayerStack
    labels : tuple of str
        One per fitted coordinate, e.g. "layers[0].sigma_a[R]"; then "scale"
        (or "scale[R]", ...) when the scale is free.
    values, stderr : (n,) float
        Physical value and 1-sigma error of each (inf where unconstrained).
    log_stderr : (n,) float
        1-sigma of the log of each positive quantity (NaN for eta).
    correlation : (n, n) float
    constrained : (n,) bool
    units : tuple of str
    scale, scale_stderr : (3,) float
        The factor between the measured profile and the absolute model
        (1 and 0 for an absolute profile).
    scale_mode : {None, "shared", "rgb"}
    chi2, reduced_chi2 : float
    dof : int
    covariance_scaled : bool
        Whether the covariance was inflated by reduced_chi2 > 1.
    r_mm : (n_bins,) float
    data, data_stderr : (3, n_bins) float
        The profile's Q and its error bars.
    model : (3, n_bins) float
        The fitted model (scale included), mm^-2.
    residuals : (3, n_bins) float
        Normalised residuals (ln model - ln data) / sigma_ln; NaN in bins not fitted.
    mask : (3, n_bins) bool
        The bins that were fitted.
    success : bool
        True only when ``status`` is "converged".
    message : str
        The status with its reason and the statistical test.
    warnings : tuple of str
    stages : tuple of (str, Stage)
        (part of the fit, stage), in the order they ran.
    n_evaluations : int
        Forward-model evaluations in all, Jacobian included.
    radiance_model, layer_model, source : str
        The forward model's choices (:class:`layerlux.fit.forward.ForwardModel`).
    view_angle_deg : float
    elapsed_s : float
    provenance : dict
    status : str
        "converged" (the optimiser met its tolerance, no parameter is at a
        bound, and chi^2 passes the test of :func:`layerlux.fit.driver._status`:
        p >= 1e-3 against the chi^2 distribution of its degrees of freedom,
        with the capture's declared noise), "poor fit", "at bound",
        "not converged" or "failed".
    chi2_p_value : float
        P(X >= chi2) for X ~ chi^2(dof).
    """

    stack: LayerStack
    template: LayerStack
    labels: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    log_stderr: np.ndarray
    correlation: np.ndarray
    constrained: np.ndarray
    units: tuple[str, ...]
    scale: np.ndarray
    scale_stderr: np.ndarray
    scale_mode: str | None
    chi2: float
    dof: int
    reduced_chi2: float
    covariance_scaled: bool
    r_mm: np.ndarray
    data: np.ndarray
    data_stderr: np.ndarray
    model: np.ndarray
    residuals: np.ndarray
    mask: np.ndarray
    success: bool
    message: str
    warnings: tuple[str, ...]
    stages: tuple
    n_evaluations: int
    radiance_model: str
    layer_model: str
    source: str
    view_angle_deg: float
    elapsed_s: float
    provenance: dict = field(default_factory=dict)
    status: str = ""
    chi2_p_value: float = math.nan
    model_noise: str = ""

    def __post_init__(self) -> None:
        for name in ("values", "stderr", "log_stderr", "correlation", "constrained", "scale", "scale_stderr",
                     "r_mm", "data", "data_stderr", "model", "residuals", "mask"):  # fmt: skip
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    # -- reading it ------------------------------------------------------------------------------
    @property
    def cost(self) -> float:
        """The final value of the objective, chi^2."""
        return self.chi2

    @property
    def algorithm(self) -> str:
        """The stages' nlopt algorithms, e.g. "GN_CRS2_LM + LN_BOBYQA"."""
        names: list[str] = []
        for _, st in self.stages:
            if st.algorithm not in names:
                names.append(st.algorithm)
        return " + ".join(names)

    @property
    def evaluations_by_stage(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for _, st in self.stages:
            out[st.algorithm] = out.get(st.algorithm, 0) + st.evaluations
        return out

    def index(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise ValueError(f"no fitted parameter {label!r}; fitted: {list(self.labels)}") from None

    def value(self, label: str) -> float:
        return float(self.values[self.index(label)])

    def error(self, label: str) -> float:
        return float(self.stderr[self.index(label)])

    def summary(self) -> str:
        """A few lines of text: status, parameters with errors, chi^2 and evaluations."""
        lines = [f"fit: {self.status or ('converged' if self.success else 'FAILED')} ({self.message})"]
        w = max((len(s) for s in self.labels), default=5)
        for i, lab in enumerate(self.labels):
            unit = f" {self.units[i]}" if self.units[i] else ""
            err = f"+- {self.stderr[i]:.3g}" if math.isfinite(self.stderr[i]) else "(unconstrained)"
            rel = f" ({100 * self.stderr[i] / abs(self.values[i]):.2g}%)" if math.isfinite(self.stderr[i]) and self.values[i] else ""
            lines.append(f"  {lab:<{w}}  {self.values[i]:.6g} {err}{rel}{unit}")
        lines.append(f"  chi2 {self.chi2:.4g} on {self.dof} dof (reduced {self.reduced_chi2:.3g}, p {self.chi2_p_value:.3g})"
                     + ("; the error bars are scaled by its square root, a stand-in for the model error the "
                        "declared noise does not cover" if self.covariance_scaled else "; the error bars are "
                        "statistical only (no model-error term)")
                     + (f"; the noise includes {self.model_noise}" if self.model_noise else ""))  # fmt: skip
        ev = ", ".join(f"{k} {v}" for k, v in self.evaluations_by_stage.items())
        lines.append(f"  {self.n_evaluations} model evaluations ({ev}, rest Jacobian), {self.elapsed_s:.2f} s")
        for wtext in self.warnings:
            lines.append(f"  warning: {wtext}")
        return "\n".join(lines)

    # -- material file -----------------------------------------------------------------------------
    def fit_section(self) -> dict:
        """The ``fit`` section of the material file (JSON-ready)."""
        params = []
        for i, lab in enumerate(self.labels):
            params.append({
                "name": lab,
                "value": _json_num(self.values[i]),
                "stderr": _json_num(self.stderr[i]),
                "log_stderr": _json_num(self.log_stderr[i]),
                "unit": self.units[i],
                "constrained": bool(self.constrained[i]),
            })  # fmt: skip
        corr = [[_json_num(x) for x in row] for row in self.correlation]
        return {
            "format": FIT_FORMAT,
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "chi2_p_value": _json_num(self.chi2_p_value),
            "error_bars": ("statistical, scaled by sqrt(reduced chi^2) for unmodelled error" if self.covariance_scaled
                           else "statistical only") + (f"; the noise includes {self.model_noise}" if self.model_noise
                                                       else ""),  # fmt: skip
            "parameters": params,
            "correlation": corr,
            "scale": {"mode": self.scale_mode, "value": [_json_num(x) for x in self.scale],
                      "stderr": [_json_num(x) for x in self.scale_stderr]},  # fmt: skip
            "chi2": _json_num(self.chi2),
            "dof": int(self.dof),
            "reduced_chi2": _json_num(self.reduced_chi2),
            "covariance_scaled_by_reduced_chi2": bool(self.covariance_scaled),
            "cost": _json_num(self.chi2),
            "algorithm": self.algorithm,
            "stages": [dict(part=part, **st.to_dict()) for part, st in self.stages],
            "evaluations": int(self.n_evaluations),
            "bins_fitted": [int(x) for x in self.mask.sum(axis=1)],
            "radiance_model": self.radiance_model,
            "layer_model": self.layer_model,
            "source": self.source,
            "view_angle_deg": self.view_angle_deg,
            "elapsed_s": round(float(self.elapsed_s), 4),
            "warnings": list(self.warnings),
            "provenance": dict(self.provenance, layerlux_version=__version__),
        }

    def to_json(self, path: str | os.PathLike | None = None) -> str:
        """The fitted stack as a material file (``layerlux.material/1``) with a ``fit`` section.

        With ``path``, written atomically.
        """
        return self.stack.to_json(path, extra={"fit": self.fit_section()})

    # -- plot --------------------------------------------------------------------------------------
    def truth(self):
        """The ground-truth material of a synthetic capture (its capture's ``synthetic.material_file``), or None."""
        from layerlux.profiles import LayerStack

        prof = (self.provenance or {}).get("profile") or {}
        syn = prof.get("synthetic") or {}
        capture, name = prof.get("capture"), syn.get("material_file") if isinstance(syn, dict) else None
        if not capture or not name:
            return None
        try:
            return LayerStack.from_json(Path(capture).parent / name)
        except (ValueError, OSError):
            return None

    def truth_values(self, truth) -> np.ndarray:
        """The fitted parameters' true values in ``truth`` (NaN where a label has none, e.g. the scale)."""
        out = np.full(len(self.labels), np.nan)
        for i, lab in enumerate(self.labels):
            m = re.fullmatch(r"layers\[(\d+)\]\.(\w+)(?:\[([RGB])\])?", lab)
            if m is None or truth is None or int(m.group(1)) >= len(truth.layers):
                continue
            v = np.atleast_1d(np.asarray(getattr(truth.layers[int(m.group(1))], m.group(2), np.nan), float))
            out[i] = v["RGB".index(m.group(3))] if m.group(3) and v.size == 3 else float(np.mean(v))
        return out

    def plot(self, path: str | os.PathLike, truth=None) -> None:
        """Data with error bars, the fitted model, the fit window, the residuals in the sigma the errors use, and
        a table of the parameters with their 1-sigma (and the truth, given or found for a synthetic capture)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        truth = truth if truth is not None else self.truth()
        colours = ("tab:red", "tab:green", "tab:blue")
        fig = plt.figure(figsize=(11.0, 6.5))
        gs = fig.add_gridspec(2, 2, width_ratios=[3.0, 2.0], height_ratios=[3, 1])
        ax = fig.add_subplot(gs[0, 0])
        axr = fig.add_subplot(gs[1, 0], sharex=ax)
        axt = fig.add_subplot(gs[:, 1])
        r = self.r_mm
        fitted_r = r[self.mask.any(axis=0)]
        if fitted_r.size:
            for a in (ax, axr):
                a.axvspan(float(fitted_r.min()), float(fitted_r.max()), color="0.9", zorder=0,
                          label="fit window" if a is ax else None)  # fmt: skip
        # residuals in the sigma the printed errors use: scaled by sqrt(reduced chi^2) when the errors are
        scale = math.sqrt(self.reduced_chi2) if self.covariance_scaled and self.reduced_chi2 > 0 else 1.0
        excluded = False
        for c in range(3):
            m = self.mask[c]
            ax.errorbar(r[m], self.data[c, m], yerr=self.data_stderr[c, m], fmt="o", ms=2.5, color=colours[c],
                        alpha=0.6, lw=0.8, label=f"{CHANNELS[c]} data")  # fmt: skip
            if np.any(~m):
                ax.plot(r[~m], np.where(self.data[c, ~m] > 0, self.data[c, ~m], np.nan), "x", ms=3.5,
                        color=colours[c], alpha=0.45)  # fmt: skip
                excluded = True
            ax.plot(r, np.where(self.model[c] > 0, self.model[c], np.nan), "-", color=colours[c], lw=1.2,
                    label=f"{CHANNELS[c]} model")  # fmt: skip
            axr.plot(r[m], self.residuals[c, m] / scale, "o", ms=2.5, color=colours[c])
        if excluded:
            ax.plot([], [], "x", color="0.4", label="bins not fitted")
        ax.set_yscale("log")
        relative = self.scale_mode is not None
        ax.set_ylabel("Q, relative (the fit's scale is free)" if relative else "Q = pi L / P  (mm$^{-2}$)")
        status = self.status or ("converged" if self.success else "not converged")
        ax.set_title(f"{self.stack.label}\nreduced chi$^2$ {self.reduced_chi2:.3g} (p {self.chi2_p_value:.2g}), "
                     f"{status}; model: {self.radiance_model}", fontsize=9)  # fmt: skip
        ax.legend(fontsize=7, ncol=2, loc="upper right")
        ax.grid(True, which="both", alpha=0.25)
        plt.setp(ax.get_xticklabels(), visible=False)
        axr.axhline(0.0, color="k", lw=0.8)
        axr.set_xlabel("r (mm)")
        axr.set_ylabel("residual (sigma x %.3g)" % scale if scale != 1.0 else "residual (sigma)", fontsize=8)
        axr.grid(True, alpha=0.25)
        # the parameters: value, 1 sigma (as printed), and the truth where known
        tv = self.truth_values(truth)
        has_truth = bool(np.isfinite(tv).any())
        rows = []
        for i, lab in enumerate(self.labels):
            err = f"{self.stderr[i]:.3g}" if math.isfinite(self.stderr[i]) else "-"
            row = [lab.replace("layers", "L").replace("sigma_s_prime", "sigma_s'"), f"{self.values[i]:.4g}", err]
            if has_truth:
                if math.isfinite(tv[i]) and math.isfinite(self.stderr[i]) and self.stderr[i] > 0:
                    row += [f"{tv[i]:.4g}", f"{(self.values[i] - tv[i]) / self.stderr[i]:+.1f}"]
                else:
                    row += [f"{tv[i]:.4g}" if math.isfinite(tv[i]) else "-", "-"]
            rows.append(row)
        axt.axis("off")
        cols = ["parameter", "value", "1 sigma"] + (["truth", "(fit - truth) / sigma"] if has_truth else [])
        if rows:
            tab = axt.table(cellText=rows, colLabels=cols, loc="upper center", cellLoc="right", colLoc="right")
            tab.auto_set_font_size(False)
            tab.set_fontsize(7)
            tab.auto_set_column_width(list(range(len(cols))))
        note = ("errors scaled by sqrt(reduced chi^2)" if self.covariance_scaled else "errors statistical only")
        axt.set_title(f"fitted parameters\n({note}" + ("; truth: the synthetic capture's material)" if has_truth else ")"),
                      fontsize=8)  # fmt: skip
        fig.tight_layout()
        fig.savefig(path, dpi=110, format="png")
        plt.close(fig)

    def to_summary_row(self) -> dict:
        """One flat row for a batch table: status, chi^2, evaluations, every parameter and its error."""
        row = {"success": bool(self.success), "fit_status": self.status, "message": self.message,
               "reduced_chi2": self.reduced_chi2, "chi2_p_value": self.chi2_p_value,
               "cost": self.chi2, "evaluations": self.n_evaluations, "elapsed_s": round(self.elapsed_s, 3)}  # fmt: skip
        for i, lab in enumerate(self.labels):
            row[lab] = float(self.values[i])
            row[lab + "_stderr"] = float(self.stderr[i])
        return row
