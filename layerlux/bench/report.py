"""The benchmark report: Markdown tables and error-against-time plots.

:func:`report_files` turns measured sections into the files of the report
(``README.md`` and one PNG per plot) as bytes, keyed by file name; writing
them (atomically) is the caller's job.  Plots are drawn with matplotlib's Agg
canvas directly (no pyplot state), log-log, one curve per :class:`Series`.

Table cells: times in milliseconds (the median of the stated number of runs),
errors in scientific notation, so that every time and error cell is a plain
number.
"""

from __future__ import annotations

import io
import math

import numpy as np

from ._common import Plot, Section, Table

__all__ = ["report_files", "markdown", "plot_png", "format_ms"]

HOW_TO_READ = (
    "Each table row is one setting of a knob: the median wall time of the stated number of runs "
    "(in milliseconds), the error against the most accurate reference this run could afford, and the "
    "name of that reference. Errors are measurements made in this run, never copied from elsewhere. "
    "The machine is shared, so absolute times drift between runs; ratios measured in the same run "
    "(several tables give them) are the figures to compare across machines."
)


def format_ms(seconds: float) -> str:
    """Milliseconds as a plain number with about 3 significant digits."""
    ms = 1e3 * seconds
    if not math.isfinite(ms):
        return "nan"
    if ms >= 100:
        return f"{ms:.0f}"
    return f"{ms:.3g}"


def _fmt_err(x: float) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.2e}"


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _table(t: Table) -> list[str]:
    bars = any(r.error_bar is not None for r in t.rows)
    extra_keys: list[str] = []
    for r in t.rows:
        for key in r.extra:
            if key not in extra_keys:
                extra_keys.append(key)
    head = ["setting", f"{t.time_name} (ms)", "runs", f"error: {t.error_name}"]
    if bars:
        head.append("+/- (1 s.e.)")
    head += extra_keys + ["reference"]
    lines = [f"**{_cell(t.title)}**", "", "| " + " | ".join(_cell(h) for h in head) + " |"]
    lines.append("|" + " --- |" * len(head))
    for r in t.rows:
        cells = [r.setting, format_ms(r.time_s), str(r.runs), _fmt_err(r.error)]
        if bars:
            cells.append(_fmt_err(r.error_bar) if r.error_bar is not None else "-")
        cells += [r.extra.get(k, "-") for k in extra_keys] + [r.reference]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    lines.append("")
    if t.note:
        lines += [t.note, ""]
    return lines


def markdown(header: dict[str, str], sections: list[Section], total_s: float, command: str) -> str:
    """The report's README.md text."""
    lines = [
        "# layerlux bench: what each knob costs and what it buys",
        "",
        f"Made by `{command}` on {header.get('date', '?')}; the whole run took {total_s:.0f} s.",
        "",
        "| | |",
        "| --- | --- |",
    ]
    for key, value in header.items():
        lines.append(f"| {_cell(key)} | {_cell(value)} |")
    lines += ["", HOW_TO_READ, "", "## Contents", ""]
    for i, s in enumerate(sections, 1):
        lines.append(f"{i}. [{s.title}](#{_anchor(i, s.title)})")
    lines.append("")
    for i, s in enumerate(sections, 1):
        lines += [f"## {i}. {s.title}", ""]
        if s.skipped:
            lines += [f"Skipped: {s.skipped}.", ""]
            continue
        if s.intro:
            lines += [s.intro, ""]
        for t in s.tables:
            lines += _table(t)
        for p in s.plots:
            lines += [f"![{p.title}]({p.name}.png)", ""]
        for note in s.notes:
            lines += [f"- {note}"]
        if s.notes:
            lines.append("")
        lines += [f"_Measured in {s.elapsed_s:.1f} s._", ""]
    return "\n".join(lines)


def _anchor(i: int, title: str) -> str:
    text = f"{i}. {title}".lower()
    keep = "".join(ch for ch in text if ch.isalnum() or ch in " -_")
    return keep.replace(" ", "-")


def plot_png(p: Plot) -> bytes:
    """The PNG of one error-against-time plot, log-log.

    Points whose error is 0 or not finite cannot sit on a log axis and are
    left out (the table has them); an error bar that would reach zero is
    cut at 95 % of the value below (the upper arm is the true one).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.8), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    drawn = False
    for s in p.series:
        x = np.asarray(s.times_s, dtype=float)
        y = np.asarray(s.errors, dtype=float)
        ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
        if not ok.any():
            continue
        drawn = True
        fmt = s.style
        if s.error_bars is not None:
            e = np.asarray(s.error_bars, dtype=float)[ok]
            e = np.where(np.isfinite(e), e, 0.0)
            lower = np.minimum(e, 0.95 * y[ok])
            ax.errorbar(x[ok], y[ok], yerr=np.vstack([lower, e]), fmt=fmt, capsize=3, ms=4, lw=1.0, label=s.label)
        else:
            ax.plot(x[ok], y[ok], fmt, ms=4, lw=1.0, label=s.label)
        if s.point_labels is not None:
            for xi, yi, text in zip(x[ok], y[ok], np.asarray(s.point_labels, dtype=object)[ok]):
                if text:
                    ax.annotate(str(text), (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=7)
    if drawn:
        from matplotlib.ticker import FormatStrFormatter, NullFormatter

        ax.set_xscale("log")
        ax.set_yscale("log")
        for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            # over a decade or more the major ticks say enough and labelled minor ticks
            # collide; within one decade there may be no major tick at all
            axis.set_minor_formatter(NullFormatter() if hi / lo >= 10 else FormatStrFormatter("%.2g"))
        ax.legend(fontsize=7, loc="best")
    else:
        ax.text(0.5, 0.5, "no positive errors to plot", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(p.time_label)
    ax.set_ylabel(p.error_label)
    ax.set_title(p.title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def report_files(header: dict[str, str], sections: list[Section], total_s: float, command: str) -> dict[str, bytes]:
    """{file name: content} of the whole report: README.md and the PNGs."""
    files = {"README.md": markdown(header, sections, total_s, command).encode("utf-8")}
    for s in sections:
        for p in s.plots:
            files[f"{p.name}.png"] = plot_png(p)
    return files
