"""Running the knobs: the shared run state, the machine description, and :func:`run`.

A :class:`BenchRun` holds what several knobs share and is expensive to make
(the GL context, the small test mesh and its transports, the slow profile
reference); it is built lazily, so ``only=("mc",)`` pays for none of it.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import platform
import time
import warnings
from functools import cached_property
from typing import Callable

import numpy as np

from layerlux import __version__

from ._common import Section

__all__ = ["BenchRun", "KNOBS", "machine_description", "run"]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def machine_description(gl_renderer: str) -> dict[str, str]:
    """The lines of the report's header that say where it was measured."""
    try:
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "unknown"
    return {
        "CPU": _cpu_model(),
        "cores": str(os.cpu_count()),
        "Python": platform.python_version(),
        "numpy": np.__version__,
        "OpenGL renderer": gl_renderer,
        "layerlux": __version__,
        "platform": platform.platform(),
        "load average at start (1, 5, 15 min)": load,
    }


class BenchRun:
    """Shared, lazily built state of one benchmark run.

    Parameters
    ----------
    quick : bool
        Small sizes and few repeats (the whole run in well under a minute).
    """

    def __init__(self, *, quick: bool):
        self.quick = bool(quick)
        self._gl = None
        self._gl_error = ""

    # -- OpenGL ---------------------------------------------------------------------
    def gl(self):
        """The shared headless context, or None (see :attr:`gl_error`)."""
        if self._gl is None and not self._gl_error:
            from layerlux.render import GLUnavailableError, create_context

            try:
                self._gl = create_context()
            except GLUnavailableError as exc:
                self._gl_error = str(exc)
        return self._gl

    @property
    def gl_error(self) -> str:
        return self._gl_error

    @property
    def gl_renderer(self) -> str:
        ctx = self.gl()
        if ctx is None:
            return f"unavailable ({self._gl_error})"
        info = ctx.info
        return f"{info.get('GL_RENDERER', '?')} (OpenGL {info.get('GL_VERSION', '?')})"

    def release(self) -> None:
        if self._gl is not None:
            self._gl.release()
            self._gl = None

    # -- shared cases -----------------------------------------------------------------
    @cached_property
    def profile_case(self):
        from .profile_knobs import ProfileCase

        return ProfileCase.build(quick=self.quick)

    @cached_property
    def scene(self):
        from .render_knobs import Scene

        return Scene.build(self.gl(), quick=self.quick)


def _knobs():
    from . import basis_knobs, mc_knobs, model_knobs, profile_knobs, render_knobs

    return (
        ("models", "diffusion against the exact model", model_knobs.models, 2, 4),
        ("grid", "radial samples of the profile grid", profile_knobs.radial_samples, 2, 3),
        ("hankel", "the Hankel method", profile_knobs.hankel_method, 4, 20),
        ("multipole", "multipole pairs and the thin-layer switch", profile_knobs.multipole_and_thin, 3, 8),
        ("mc", "Monte Carlo photon counts", mc_knobs.photon_counts, 2, 10),
        ("basis", "the number of basis functions", basis_knobs.basis_functions, 4, 10),
        ("precompute", "transport precompute", render_knobs.precompute, 6, 15),
        ("storage", "float16 versus float32 transport storage", render_knobs.storage, 3, 12),
    )


from .knobs import KNOBS  # noqa: E402  (re-exported: the knob keys, in report order)


def run(
    *, quick: bool = False, only=None, progress: Callable[[float, str], object] | None = None
) -> tuple[dict[str, str], list[Section], float]:
    """Measure the knobs; return (header, sections, total seconds).

    ``only``: an iterable of keys from :data:`KNOBS` (default all).
    ``progress(fraction_done, label)`` is called before and after each knob.
    Warnings raised while a knob is measured are caught and listed in its
    section's notes (a benchmark reports them; it does not stop on them).
    """
    knobs = _knobs()
    keys = KNOBS if only is None else tuple(only)
    bad = [k for k in keys if k not in KNOBS]
    if bad:
        raise ValueError(f"unknown knob {bad[0]!r}; choose from {', '.join(KNOBS)}")
    chosen = [k for k in knobs if k[0] in keys]
    weights = [k[3] if quick else k[4] for k in chosen]
    total_w = float(sum(weights)) or 1.0
    t0 = time.perf_counter()
    state = BenchRun(quick=quick)
    sections: list[Section] = []
    try:
        header = {
            "date": datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
            "mode": "--quick" if quick else "full",
        }
        header.update(machine_description(state.gl_renderer))
        done = 0.0
        for (key, label, fn, _, _), w in zip(chosen, weights):
            if progress:
                progress(done / total_w, label)
            t = time.perf_counter()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                section = fn(state)
            notes = list(section.notes)
            seen = set()
            for wrn in caught:
                text = f"{wrn.category.__name__}: {str(wrn.message).splitlines()[0]}"
                if text not in seen:
                    seen.add(text)
                    notes.append(f"Warning raised while measuring: {text}")
            section = dataclasses.replace(section, notes=tuple(notes), elapsed_s=time.perf_counter() - t)
            sections.append(section)
            done += w
            if progress:
                progress(done / total_w, label)
    finally:
        state.release()
    return header, sections, time.perf_counter() - t0

