"""What every knob of the benchmark shares: timing, error measures, the result types.

A knob's measurement is a :class:`Section`: a few sentences on what was
measured, one or more :class:`Table` of :class:`Row` (setting, median time,
number of timed runs, error, the reference the error is measured against) and
the curves of its error-against-time plot (:class:`Series`).  The report writer
(:mod:`layerlux.bench.report`) turns sections into Markdown and PNGs; nothing
here knows about files.

Units: times in seconds, radii in mm, profiles in mm^-2 (channel first, (3, n)).
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = [
    "Row",
    "Table",
    "Series",
    "Plot",
    "Section",
    "measure",
    "energy_window_error",
    "energy_l1_error",
]


@dataclass(frozen=True)
class Row:
    """One setting of a knob.

    Attributes
    ----------
    setting : str
        What was chosen (e.g. "n = 1024").
    time_s : float
        Median wall time of ``runs`` timed runs, s.
    runs : int
        Number of timed runs behind the median.
    error : float
        The knob's error measure against ``reference`` (the table says which
        measure); 0 for the reference itself.
    reference : str
        Name of the reference the error is measured against.
    error_bar : float, optional
        One standard error of ``error`` where it is a statistical estimate.
    extra : dict
        Further columns (name -> formatted text), in order.
    """

    setting: str
    time_s: float
    runs: int
    error: float
    reference: str
    error_bar: float | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Table:
    """A Markdown table of rows; ``error_name`` heads the error column."""

    title: str
    error_name: str
    rows: tuple[Row, ...]
    time_name: str = "median time"
    note: str = ""


@dataclass(frozen=True)
class Series:
    """One curve of an error-against-time plot (points in the order given)."""

    label: str
    times_s: tuple[float, ...]
    errors: tuple[float, ...]
    error_bars: tuple[float, ...] | None = None
    point_labels: tuple[str, ...] | None = None
    style: str = "o-"


@dataclass(frozen=True)
class Plot:
    """An error-against-time plot, written as ``<name>.png``; log axes."""

    name: str
    title: str
    error_label: str
    series: tuple[Series, ...]
    time_label: str = "median time (s)"


@dataclass(frozen=True)
class Section:
    """Everything measured for one knob."""

    key: str
    title: str
    intro: str
    tables: tuple[Table, ...]
    plots: tuple[Plot, ...] = ()
    notes: tuple[str, ...] = ()
    elapsed_s: float = 0.0
    skipped: str = ""


def measure(fn: Callable[[], object], *, repeat: int, warmup: int = 1) -> tuple[float, int, object]:
    """(median wall time of ``repeat`` calls of fn() in s, repeat, the last result).

    ``warmup`` untimed calls come first: they absorb one-off costs (numba and
    kernel caches, plan tables) that a user pays once per process, not per
    call.  With ``warmup=0`` the first timed call pays them.
    """
    if repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {repeat}")
    for _ in range(warmup):
        fn()
    times = []
    result = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), repeat, result


def energy_window_error(R: np.ndarray, ref: np.ndarray, r_mm: np.ndarray, fraction: float = 0.99) -> float:
    """Largest relative error |R / ref - 1| over the radii that hold ``fraction``
    of the reference's energy, worst channel.

    The energy within radius r is taken as the running sum of ref(r) r on the
    (uniform) grid ``r_mm``; beyond the radius that holds 99 % of it the
    profile is so small that a relative error there says nothing about what a
    render sees.  Radii where the reference is exactly 0 are skipped.
    """
    R = np.atleast_2d(np.asarray(R, dtype=float))
    ref = np.atleast_2d(np.asarray(ref, dtype=float))
    r = np.asarray(r_mm, dtype=float)
    worst = 0.0
    for c in range(ref.shape[0]):
        cum = np.cumsum(ref[c] * r)
        if not cum[-1] > 0:
            continue
        r_in = r[min(int(np.searchsorted(cum, fraction * cum[-1])), r.size - 1)]
        sel = (r <= r_in) & (ref[c] != 0)
        worst = max(worst, float(np.max(np.abs(R[c, sel] / ref[c, sel] - 1.0))))
    return worst


def energy_l1_error(R: np.ndarray, ref: np.ndarray, r_mm: np.ndarray) -> float:
    """Energy-weighted relative L1 error int |R - ref| r dr / int |ref| r dr
    (trapezoid on ``r_mm``), worst channel."""
    R = np.atleast_2d(np.asarray(R, dtype=float))
    ref = np.atleast_2d(np.asarray(ref, dtype=float))
    r = np.asarray(r_mm, dtype=float)

    def integral(f):
        g = f * r
        return 0.5 * np.sum((g[:, 1:] + g[:, :-1]) * np.diff(r), axis=1)

    num = integral(np.abs(R - ref))
    den = integral(np.abs(ref))
    out = np.divide(num, den, out=np.full_like(num, math.nan), where=den > 0)
    return float(np.nanmax(out)) if np.any(np.isfinite(out)) else math.nan
