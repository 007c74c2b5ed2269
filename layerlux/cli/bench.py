"""`layerlux bench`: the speed-for-accuracy report.

Measures every knob of the pipeline (:mod:`layerlux.bench`) and writes
``OUT/README.md`` (Markdown tables: setting, median time, error, reference)
and one PNG plot of error against time per knob.  ``--quick`` uses small
sizes and few repeats (under a minute on two cores); the full run takes
several minutes.
"""

from __future__ import annotations

import os
from pathlib import Path

from layerlux.bench.knobs import KNOBS

from ._common import Progress, atomic_path


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="measure speed against accuracy for every knob; write a Markdown report with plots",
        description=(
            "Time each knob of the pipeline (the model of a stack: diffusion against exact; profile grid size, Hankel method, multipole pairs and the "
            "thin-layer switch, Monte Carlo photons, basis functions, transport precompute, transport "
            "storage) and measure its error against the most accurate reference available. Writes "
            "OUT/README.md and a PNG plot of error against time per knob."
        ),
    )
    p.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (created if missing; files in it are replaced)"
    )
    p.add_argument("--quick", action="store_true", help="small sizes and few repeats: under a minute")
    p.add_argument(
        "--only",
        metavar="KNOB[,KNOB]",
        help=f"measure only these knobs, comma-separated, from: {', '.join(KNOBS)}",
    )
    p.set_defaults(func=run_bench)


def _check_out(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {path!r} exists and is not a directory")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"--out {path!r}: {str(parent)!r} is not a directory")
            break
    return out


def _parse_only(text: str | None):
    if text is None:
        return None
    keys = [k.strip() for k in text.split(",") if k.strip()]
    if not keys:
        raise ValueError("--only needs at least one knob name")
    for k in keys:
        if k not in KNOBS:
            raise ValueError(f"--only: unknown knob {k!r}; choose from {', '.join(KNOBS)}")
    return keys


def run_bench(args) -> int:
    from layerlux.bench import report_files, run

    # everything the user can get wrong is checked before minutes of measuring
    out = _check_out(args.out)
    only = _parse_only(args.only)
    try:  # an unwritable place fails here, before the measuring
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out {args.out!r} cannot be created: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"--out {args.out!r} is not writable")
    bar = Progress(1.0, "bench")

    def progress(fraction: float, label: str) -> None:
        bar.label = f"bench: {label[:40]:<40}"
        bar.update(fraction)

    try:
        header, sections, total_s = run(quick=args.quick, only=only, progress=progress)
    finally:
        bar.close()
    command = "layerlux bench" + (" --quick" if args.quick else "") + (f" --only {args.only}" if only else "")
    command += f" --out {args.out}"
    for name, data in report_files(header, sections, total_s, command).items():
        with atomic_path(out / name) as tmp:
            tmp.write_bytes(data)
    for s in sections:
        state = f"skipped ({s.skipped})" if s.skipped else f"{s.elapsed_s:.1f} s"
        print(f"{s.title}: {state}")
    print(f"wrote {out / 'README.md'} and {sum(len(s.plots) for s in sections)} plots in {total_s:.0f} s")
    return 0
