"""layerlux.bench: the speed-for-accuracy trade of every knob, measured.

``layerlux bench [--quick] --out DIR`` runs :func:`run` and writes
:func:`report_files` into DIR: a Markdown report (``README.md``) with one
section per knob and PNG plots of error against time.  The knobs:

* ``grid`` -- radial samples of the profile grid (:mod:`.profile_knobs`);
* ``hankel`` -- the inverse Hankel transform: QFHT, FFTLog, direct quadrature
  and the 2-D FFT baseline of Donner & Jensen 2005 (:mod:`.baselines`);
* ``multipole`` -- image pairs of the multipole and the thin-layer switch,
  the latter against Monte Carlo;
* ``mc`` -- Monte Carlo photon counts against van de Hulst's published totals
  (:mod:`.mc_knobs`);
* ``basis`` -- 8 to 128 basis functions of each kind, edge-response and
  profile error (:mod:`.basis_knobs`);
* ``precompute`` -- the transport precompute against brute force, and the
  approximations it offers (:mod:`.render_knobs`);
* ``storage`` -- float16 against float32 transport storage on the GPU.

Every row: the setting, the median time of a stated number of runs, the error
against the most accurate reference the run can afford, and that reference's
name.  Times in seconds in the API, milliseconds in the report.

    >>> from layerlux.bench import run, report_files
    >>> header, sections, total_s = run(quick=True, only=["mc"])
    >>> files = report_files(header, sections, total_s, "python")   # {"README.md": b"...", "montecarlo.png": ...}
"""

from layerlux.profiles._lazy import attach

_WHERE = {
    "run": "runner",
    "report_files": "report",
    "KNOBS": "knobs",
    "Row": "_common",
    "Table": "_common",
    "Series": "_common",
    "Plot": "_common",
    "Section": "_common",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = attach(__name__, _WHERE, globals())
