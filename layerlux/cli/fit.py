"""`layerlux fit`: fit a material to measured radial profiles (one, or a batch)."""

from __future__ import annotations

import csv
import io
import json
import math
import sys
import warnings
from pathlib import Path

from layerlux.fit.choices import GLOBAL_ALGORITHMS, LOCAL_ALGORITHMS, MC_PACKETS_RANGE, MIN_SNR
from layerlux.profiles.choices import RADIANCE_MODELS, SOURCES

from ._common import Outputs, Progress, atomic_path, check_range

#: exit status of a fit that ran but did not converge: nothing written (bad input is 2, as everywhere)
EXIT_NOT_CONVERGED = 1
#: exit status of a fit that reached an optimum the data do not accept ("poor fit": chi^2 fails its test;
#: "at bound": a parameter sits on a bound): the result is written, with that status in its JSON
EXIT_NOT_ACCEPTED = 3


def register(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="fit absorption, scattering, index or thickness to measured radial profiles",
        description=(
            "Fit the free parameters of a template stack to a radial profile (layerlux.profile/1) "
            "and write the fitted material (layerlux.material/1) with a 'fit' section: 1-sigma "
            "uncertainties, correlations, chi-square and provenance. With several profiles (a batch), "
            "write one material per profile into --out-dir and a summary.csv of all fits. "
            "Exit status: 0 all fits converged (optimum reached, no parameter at a bound, chi^2 passes its test: "
            "p >= 1e-3 with the capture's declared noise), 1 a fit did not converge (nothing written for it) or "
            "failed in a batch, 2 bad input, 3 a fit was written but is not acceptable (status 'poor fit' or "
            "'at bound' in its JSON and the batch summary)."
        ),
    )
    p.add_argument("profiles", nargs="+", metavar="PROFILE.json", help="radial profile(s) from `layerlux acquire`")
    p.add_argument("--template", metavar="STACK.json",
                   help="material file with the fixed values and start point; an optional top-level "
                        "\"fit\": {\"free\": [...], \"bounds\": {...}} names what is free "
                        "(default: a semi-infinite layer with sigma_a and sigma_s_prime free per channel)")  # fmt: skip
    p.add_argument("--free", nargs="+", metavar="PARAM",
                   help="free parameters, [LAYER.]NAME[:rgb|:shared] with NAME one of sigma_a, sigma_s_prime, eta, "
                        "thickness, or 'scale' (e.g. --free sigma_a sigma_s_prime 0.thickness); overrides the template's")  # fmt: skip
    p.add_argument("--bounds", nargs="+", metavar="PARAM=LO,HI", default=[],
                   help="physical bounds, e.g. 0.thickness=0.05,3 sigma_a=1e-4,1")
    p.add_argument("--eta", type=float,
                   help="refractive index of the top layer (given, or the start value when eta is free); "
                        "default: the template's, else the profile's sample_eta, else 1.4")  # fmt: skip
    rel = p.add_mutually_exclusive_group()
    rel.add_argument("--relative", action="store_true", help="treat the profile as uncalibrated: fit an unknown scale")
    rel.add_argument("--absolute", action="store_true", help="treat the profile as calibrated even without a finite scale")
    p.add_argument("--scale", choices=("shared", "rgb"), default="shared",
                   help="form of the unknown scale of a relative profile: one factor, or one per channel")
    p.add_argument("--model", choices=("auto", "exact", "diffusion"), default="auto",
                   help="forward model: exact (the tabulated Monte Carlo of a half-space, single scattering included), "
                        "diffusion, or auto (exact where it exists: a half-space template; default)")  # fmt: skip
    p.add_argument("--radiance-model", choices=RADIANCE_MODELS, default="exitance",
                   help="how the camera's radiance follows from the diffusion fluence and flux, where diffusion serves "
                        "(default exitance)")  # fmt: skip
    p.add_argument("--layer-model", choices=("diffusion", "auto", "thin"), default="diffusion",
                   help="the core's model of finite layers (default diffusion: the multipole; see fit_profile)")
    p.add_argument("--source", choices=SOURCES, default="point",
                   help="diffusion source of a half-space: the core's point dipole, or the beam-integrated 'extended' source")
    p.add_argument("--global", dest="global_algorithm", choices=sorted(GLOBAL_ALGORITHMS), default=None,
                   help="global stage (default mlsl: nlopt's MLSL on a low-discrepancy sequence, BOBYQA searches; for "
                        "a layered template under the exact model, starts: short rounds from 0.25, 1 and 4 times the "
                        "template's coat thickness; none: the local stage starts at the template)")  # fmt: skip
    p.add_argument("--local", dest="local_algorithm", choices=sorted(LOCAL_ALGORITHMS), default=None,
                   help="local stage (default bobyqa; lm, Levenberg-Marquardt, for a layered template under the exact "
                        "model)")
    p.add_argument("--r-min", type=float, metavar="MM", help="leave out bins closer to the beam than this")
    p.add_argument("--r-max", type=float, metavar="MM", help="leave out bins farther than this")
    p.add_argument("--r-min-mfp", type=float, default=None, metavar="K",
                   help="leave out bins within K transport mean free paths of the beam, as fitted (0 keeps them; "
                        "default: 1 under diffusion, 0 under the exact model)")  # fmt: skip
    p.add_argument("--min-snr", type=float, default=MIN_SNR, metavar="S", help=f"lowest Q/stderr of a fitted bin (default {MIN_SNR:g})")
    p.add_argument("--seed", type=int, default=0, help="seed of the stochastic global stage")
    p.add_argument("--mc-seeds", type=int, default=None, metavar="K",
                   help="a layered template under the exact model: end the fit on K independent Monte Carlo seeds, "
                        "report their mean, and put their spread in the error bars (default 4; 1: one seed, faster, "
                        "error bars that miss the model's noise)")  # fmt: skip
    p.add_argument("--mc-packets", type=int, default=None, metavar="N",
                   help="a layered template under the exact model: Monte Carlo packets per channel of each "
                        "simulation (default 300000; fewer: faster and noisier, the noise is in the error bars)")
    p.add_argument("--global-evaluations", type=int, metavar="N",
                   help="budget of the global stage per independent part (default: it scales with the number of "
                        "free parameters n, max(60, 30 (n + 1)); raise it when a fit ends in a poor basin)")  # fmt: skip
    p.add_argument("--max-evaluations", type=int, metavar="N",
                   help="budget of the local stage per independent part (default 400 x (parameters + 1))")
    p.add_argument("--out", metavar="material.json", help="fitted material (one profile)")
    p.add_argument("--plot", metavar="fit.png", help="plot of data, model and residuals (one profile)")
    p.add_argument("--out-dir", metavar="DIR", help="batch: one material per profile, and summary.csv")
    p.add_argument("--plots", action="store_true", help="batch: also a plot beside each material")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="batch: fits run in parallel on a local dask cluster of N worker processes (default 1: "
                   "one after another, no cluster)")  # fmt: skip
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="batch: run the fits on the dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786; "
                   "pip install 'layerlux[cluster]'); finished fits are recorded, so a rerun does only the rest")  # fmt: skip
    p.set_defaults(func=run)


def _parse_bounds(items) -> dict:
    out = {}
    for item in items:
        key, eq, val = item.partition("=")
        parts = val.split(",")
        if not eq or len(parts) != 2:
            raise ValueError(f"--bounds must be PARAM=LO,HI, got {item!r}")
        try:
            out[key.strip()] = (float(parts[0]), float(parts[1]))
        except ValueError:
            raise ValueError(f"--bounds {item!r}: LO and HI must be numbers") from None
    return out


def load_template(path: str | None, eta: float | None) -> tuple:
    """(template stack, its free list or None, its bounds) from a material file with an optional "fit" section.

    No file: (None, None, {}) -- the fit's default half-space, with the
    profile's ``sample_eta`` -- or that half-space with index ``eta``.
    """
    if path is None:
        from layerlux.fit import default_template

        return (None if eta is None else default_template(eta)), None, {}
    from layerlux.profiles import LayerStack

    stack = LayerStack.from_json(path)
    with open(path, encoding="utf-8") as fh:
        raw = json.load(fh)
    section = raw.get("fit") or {}
    if not isinstance(section, dict):
        raise ValueError(f"template {path}: 'fit' must be a JSON object")
    free = section.get("free")
    if free is not None and not (isinstance(free, list) and all(isinstance(f, str) for f in free)):
        raise ValueError(f"template {path}: fit.free must be a list of parameter names")
    bounds = section.get("bounds") or {}
    if not isinstance(bounds, dict):
        raise ValueError(f"template {path}: fit.bounds must be an object of [lo, hi] pairs")
    if eta is not None:
        layers = list(stack.layers)
        layers[0] = layers[0].replace(eta=eta)
        stack = LayerStack(tuple(layers), name=stack.name)
    return stack, free, bounds


#: the most evaluations a stage may be given (1e5 exact-model evaluations are a few minutes)
MAX_EVALUATIONS = 100_000


def _options(args) -> dict:
    from layerlux.profiles.layer import ETA_RANGE

    check_range(args.eta, "--eta", *ETA_RANGE)
    check_range(args.max_evaluations, "--max-evaluations", 1, MAX_EVALUATIONS)
    check_range(args.global_evaluations, "--global-evaluations", 1, MAX_EVALUATIONS)
    check_range(args.r_min, "--r-min", 0.0, 1e5, unit=" mm")
    check_range(args.r_max, "--r-max", 0.0, 1e5, unit=" mm", lo_open=True)
    if args.r_min is not None and args.r_max is not None and args.r_min >= args.r_max:
        raise ValueError(f"--r-min ({args.r_min:g} mm) must be below --r-max ({args.r_max:g} mm)")
    check_range(args.r_min_mfp, "--r-min-mfp", 0.0, 1e3)
    check_range(args.min_snr, "--min-snr", 0.0, 1e6, lo_open=True)
    check_range(args.seed, "--seed", 0, 2**32 - 1)
    check_range(args.mc_seeds, "--mc-seeds", 1, 64)
    check_range(args.mc_packets, "--mc-packets", *MC_PACKETS_RANGE)
    check_range(args.jobs, "--jobs", 1, 256)
    template, free, bounds = load_template(args.template, args.eta)
    if args.free:
        free = list(args.free)
    if free is None:
        if args.template is not None:
            raise ValueError(f"the template {args.template} has no free parameter: give --free (e.g. --free sigma_a sigma_s_prime) "
                             "or a \"fit\": {\"free\": [...]} section")  # fmt: skip
        free = ["sigma_a", "sigma_s_prime"]
    bounds = dict(bounds, **_parse_bounds(args.bounds))
    absolute = True if args.absolute else (False if args.relative else None)
    return dict(template=template, free=free, bounds=bounds, absolute=absolute, scale=args.scale,
                model=args.model, radiance_model=args.radiance_model, layer_model=args.layer_model, source=args.source,
                global_algorithm=args.global_algorithm, local_algorithm=args.local_algorithm, r_min_mm=args.r_min,
                r_max_mm=args.r_max, r_min_mfp="auto" if args.r_min_mfp is None else (args.r_min_mfp or None),
                min_snr=args.min_snr, seed=args.seed, global_evaluations=args.global_evaluations,
                local_evaluations=args.max_evaluations, mc_seeds=args.mc_seeds, mc_packets=args.mc_packets)  # fmt: skip


def _fit_one(path: str, options: dict, progress=None):
    """Load, fit; returns (FitResult, warning texts).  ValueError on bad input."""
    from layerlux.acquire.radial import RadialProfile
    from layerlux.fit import fit_profile

    profile = RadialProfile.from_json(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = fit_profile(profile, input_path=str(path), progress=progress, **options)
    # the fit's own notes are in its summary already ("note: ..."): the rest once each, in order
    texts = list(dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, UserWarning)))
    texts = [t for t in texts if t not in res.warnings]
    return res, texts


def run(args) -> int:
    if len(args.profiles) > 1 or args.out_dir is not None:
        return _run_batch(args)
    if args.out is None:
        raise ValueError("--out material.json is required (or --out-dir DIR for a batch)")
    if args.plots:
        raise ValueError("--plots is for a batch (--out-dir); use --plot fit.png for one profile")
    if args.scheduler is not None:
        raise ValueError("--scheduler runs a batch (--out-dir DIR); one profile is fitted here")
    options = _options(args)
    outputs = Outputs()
    out = outputs.add(args.out, (".json",), "--out")
    plot = outputs.add(args.plot, (".png",), "--plot")
    bar: list[Progress] = []

    def progress(f):  # the bar appears once the input has been checked
        if not bar:
            bar.append(Progress(1.0, "fit"))
        bar[0].update(f)

    try:
        res, texts = _fit_one(args.profiles[0], options, progress)
    finally:
        if bar:
            bar[0].close()
    print(res.summary().replace("\n  warning: ", "\n  note: "))
    for t in texts:
        print(f"layerlux fit: warning: {t}", file=sys.stderr)
    if res.status in ("not converged", "failed"):
        print(f"layerlux fit: error: the fit did not converge: {res.message}; nothing written", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    res.to_json(outputs.temp(out))
    if plot is not None:
        res.plot(outputs.temp(plot))
    outputs.commit()
    if not res.success:
        print(f"layerlux fit: warning: {res.message} (written with status {res.status!r})", file=sys.stderr)
        return EXIT_NOT_ACCEPTED
    return 0


def _names(paths) -> list[str]:
    """Output names: the parent folder's for files called profile.json, else the file's stem; made unique."""
    out, seen = [], {}
    for p in paths:
        p = Path(p)
        base = p.parent.name if p.stem == "profile" and p.parent.name else p.stem
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.append(base if n == 0 else f"{base}_{n + 1}")
    return out


def _batch_item(path: str, name: str, out_dir: str, plots: bool, options: dict) -> dict:
    """One fit of a batch; never raises (the row says what went wrong)."""
    row = {"input": path, "name": name, "status": "error", "message": "", "output": ""}
    try:
        res, texts = _fit_one(path, options)
    except ValueError as exc:
        row["message"] = str(exc).splitlines()[0]
        return row
    except Exception as exc:  # one broken fit must not stop the batch
        row["message"] = f"{type(exc).__name__}: {exc}"
        return row
    row.update(res.to_summary_row())
    row["warnings"] = " | ".join(texts)
    if res.status in ("not converged", "failed"):
        row["status"] = res.status
        return row
    target = Path(out_dir) / f"{name}.json"
    try:
        res.to_json(target)
        if plots:
            with atomic_path(Path(out_dir) / f"{name}.png") as tmp:
                res.plot(tmp)
    except OSError as exc:
        row["message"] = f"cannot write {target}: {exc}"
        return row
    row["status"] = "ok" if res.success else res.status
    row["output"] = str(target)
    return row


def _run_batch(args) -> int:
    if args.out is not None or args.plot is not None:
        raise ValueError("a batch writes into --out-dir DIR; --out and --plot are for one profile")
    if args.out_dir is None:
        raise ValueError("several profiles need --out-dir DIR")
    out_dir = Path(args.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out-dir {out_dir} exists and is not a folder")
    options = _options(args)
    names = _names(args.profiles)
    from layerlux import __version__
    from layerlux.cluster import TaskRecords, content_key, open_client, require_dask, run_items

    cluster = args.scheduler is not None or args.jobs > 1
    if cluster:
        require_dask()  # before anything is written
    items = []
    for p, n in zip(args.profiles, names):
        try:
            data = Path(p).read_bytes()
        except OSError as exc:
            data = f"unreadable: {exc}".encode()  # the fit itself reports it, as one row
        key = content_key(data, n, str(out_dir.resolve()), args.plots, options, __version__)
        items.append((key, (p, n, str(out_dir), args.plots, options)))
    records = TaskRecords(out_dir / ".layerlux-tasks")
    bar = Progress(len(names), f"fit {len(names)} profiles")

    def progress(done, failed, running, total):
        bar.label = f"fit: {done} of {total} done, {failed} failed, {running} running"
        bar.update(done)

    def still_good(row):  # a recorded fit is reused only while its output is there
        return not row.get("output") or Path(row["output"]).exists()

    pending = records.pending(items, still_good)
    try:
        if cluster and pending:  # no cluster for a rerun with nothing left to do
            with open_client(args.scheduler, args.jobs) as client:
                out_dir.mkdir(parents=True, exist_ok=True)  # once the cluster is there: a failed connection leaves nothing
                rows = run_items(client, _batch_item, items, records, failed=_failed, still_good=still_good,
                                 progress=progress)  # fmt: skip
        else:
            out_dir.mkdir(parents=True, exist_ok=True)
            rows = run_items(None, _batch_item, items, records, failed=_failed, still_good=still_good,
                             progress=progress)  # fmt: skip
    finally:
        bar.close()
    reused = sum(bool(r.get("reused")) for r in rows)
    if reused:
        print(f"{reused} of {len(rows)} fits were done by an earlier run with the same inputs (reused)")
    summary = out_dir / "summary.csv"
    from layerlux.profiles.layer import write_text_atomic

    write_text_atomic(out_dir / "summary.json",
                      json.dumps({"format": "layerlux.fit-batch/1", "fits": rows}, indent=1, default=str) + "\n")
    write_text_atomic(summary, _csv(rows))
    n_ok = sum(r["status"] == "ok" for r in rows)
    for r in rows:
        if r["status"] != "ok":
            print(f"layerlux fit: {r['input']}: {r['status']}: {r['message']}", file=sys.stderr)
    print(f"{n_ok} of {len(rows)} fits converged; wrote {summary}")
    if n_ok == len(rows):
        return 0
    written = all(r["status"] in ("ok", "poor fit", "at bound") for r in rows)
    return EXIT_NOT_ACCEPTED if written else EXIT_NOT_CONVERGED


def _failed(row: dict) -> bool:
    return row.get("status") not in ("ok", "poor fit", "at bound")


def _csv(rows) -> str:
    fixed = ["input", "name", "status", "message", "output", "success", "fit_status", "reduced_chi2", "chi2_p_value",
             "cost", "evaluations", "elapsed_s", "wall_s", "worker", "reused"]
    extra: list[str] = []
    for r in rows:
        for k in r:
            if k not in fixed and k != "warnings" and k not in extra:
                extra.append(k)
    cols = fixed + extra + ["warnings"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r.get(k, "")) for k in cols})
    return buf.getvalue()


def _cell(v):
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return v
