"""Knob: the number (and kind) of profile basis functions, 8 to 128.

The renderer sees a material only through its profile on the basis's cells,
``render.cell_values_of(stack, basis)``: R(r) on the basis's knot grid,
projected (:mod:`layerlux.profiles.wavelet`).  That is what is timed (the
per-edit cost that depends on the basis) and what is measured, against the
exact profile on the model's own log grid, by two errors:

* edge response: the exitance E(s) at signed distance s from the straight
  edge of a uniformly lit half-plane, E(s) = int R(r) r theta(r, s) dr,
  computed exactly for the piecewise-constant profile and, for the exact one,
  on its fine log grid (:func:`layerlux.profiles.wavelet.edge_response`,
  ~1e-6 relative); error = max_s |E~ - E| / max_s E over s in
  [-r_max/2, r_max/2].  This is the error a render shows at a shadow edge;
* profile L1: int |R~ - R| r dr / int R r dr over [0, r_max].

Both per channel, worst channel and worst material.  r_max =
choose_r_max(stack, 0.999): the radius holding 99.9 % of the energy of the
most translucent channel.

Bases (the seed paper, Lee et al., sec. 6 and Table 2, for the Haar ones):
box functions on a geometric partition with energy-preserving averages (the
library default), Haar wavelets with the paper's non-linear (energy-selected,
nearest the incidence point) set and plain interval averages, the same with
energy-preserving averages, and low-pass Haar (complete levels first).

Units: mm, mm^-2, seconds.
"""

from __future__ import annotations

import numpy as np

from layerlux.profiles import LayerStack, grid_profiles, reflectance
from layerlux.profiles.wavelet import BoxBasis, HaarBasis, choose_r_max, edge_response, edge_response_cells
from layerlux.render.renderer import cell_values_of

from ._common import Plot, Row, Section, Series, Table, energy_l1_error, measure
from .profile_knobs import BENCH_STACK

__all__ = ["BASES", "basis_functions"]

COUNTS = (8, 16, 32, 64, 128)
BASES = {
    "box (geometric, energy; default)": lambda r, n: BoxBasis(r, n),
    "Haar non-linear, plain (the paper)": lambda r, n: HaarBasis(r, n, "nonlinear"),
    "Haar non-linear, energy": lambda r, n: HaarBasis(r, n, "nonlinear", projection="energy"),
    "Haar low-pass, plain": lambda r, n: HaarBasis(r, n, "lowpass"),
}


class _Material:
    """One stack: its exact profile and edge response."""

    def __init__(self, stack: LayerStack, *, n_s: int):
        self.stack = stack
        self.label = stack.name or stack.label
        self.r_max = choose_r_max(stack, 0.999)
        r, R, _ = grid_profiles(stack)
        self.r_exact = np.concatenate([[0.0], r])
        self.R_exact = np.concatenate([R[:, :1], R], axis=1)
        h = 0.5 * self.r_max
        near = np.geomspace(1e-6 * self.r_max, h, n_s // 2)  # the edge itself, where narrow channels change
        self.s = np.unique(np.concatenate([np.linspace(-h, h, n_s), near, -near, [0.0]]))
        self.E = edge_response(self.r_exact, self.R_exact, self.s)
        self.r_l1 = self.r_exact[self.r_exact < self.r_max]

    def errors(self, basis) -> tuple[float, float]:
        """(edge-response error, profile L1 error), worst channel."""
        v = cell_values_of(self.stack, basis)
        E = edge_response_cells(basis.edges_mm, v, self.s)
        edge = float(np.max(np.max(np.abs(E - self.E), axis=1) / np.max(self.E, axis=1)))
        inner = basis.edges_mm[1:-1]
        # the exact profile's fine grid plus both sides of every cell edge (the jumps)
        rr = np.sort(np.concatenate([self.r_l1, inner, inner, [self.r_max]]))
        approx = basis.reconstruct(basis.coefficients(v), rr)
        return edge, energy_l1_error(approx, reflectance(self.stack, rr, model="diffusion"), rr)


def basis_functions(run) -> Section:
    quick = run.quick
    from layerlux.profiles import preset_layer

    # the stack of the profile knobs, which is also the demo's coated sample
    # (sample_data/two_layer.json: marble 0.5 mm, eta 1.5, over skin1, eta 1.3)
    stacks = [BENCH_STACK]
    if not quick:
        stacks += [
            LayerStack.preset("skin1"),
            LayerStack.preset("marble"),
            LayerStack.preset("ketchup"),
            LayerStack((preset_layer("wholemilk", 0.5), preset_layer("skimmilk", 2.0)), name="milk slab"),
        ]
    mats = [_Material(s, n_s=401 if quick else 801) for s in stacks]
    repeat = 5 if quick else 20
    rows, edge_series, l1_series, count_series = [], [], [], []
    ref_name = "exact profile (the model's log grid), exact edge response"
    for name, make in BASES.items():
        pts = []
        for n in COUNTS:
            basis0 = make(mats[0].r_max, n)
            t, k, _ = measure(lambda: cell_values_of(mats[0].stack, basis0), repeat=repeat)
            edge, l1, worst = 0.0, 0.0, mats[0].label
            for m in mats:
                e, l = m.errors(make(m.r_max, n))
                if e > edge:
                    edge, worst = e, m.label
                l1 = max(l1, l)
            extra = {"profile L1 error": f"{l1:.2e}", "cells": str(basis0.n_cells)}
            if len(mats) > 1:
                extra["worst material (edge)"] = worst
            rows.append(Row(f"{name}, {n} functions", t, k, edge, ref_name, extra=extra))
            pts.append((t, edge, l1, n))
        labels = tuple(str(p[3]) for p in pts)
        edge_series.append(Series(name, tuple(p[0] for p in pts), tuple(p[1] for p in pts), point_labels=labels))
        count_series.append(Series(f"{name}: edge", tuple(float(p[3]) for p in pts), tuple(p[1] for p in pts)))
        l1_series.append(Series(f"{name}: L1", tuple(float(p[3]) for p in pts), tuple(p[2] for p in pts), style="x--"))
    mat_list = ", ".join(m.label for m in mats)
    table = Table(
        f"Materials: {mat_list}; time: cell_values_of(stack, basis) for {mats[0].label}",
        "edge-response error (worst channel and material)",
        tuple(rows),
    )
    intro = (
        "The renderer precomputes one transport per cell of the basis's partition and, per edit, projects the "
        "material's profile onto the basis. More functions cost precompute memory and a longer per-vertex dot "
        "product every frame (both proportional to the cells stored; see the storage table); this table gives "
        "the accuracy each count buys."
    )
    plots = (
        Plot(
            "basis",
            "Basis functions: edge-response error against edit time",
            "edge-response error",
            tuple(edge_series),
        ),
        Plot(
            "basis_count",
            "Basis functions: error against the number of functions",
            "error (edge response: solid; profile L1: dashed)",
            tuple(count_series) + tuple(l1_series),
            time_label="number of functions",
        ),
    )
    return Section("basis", "The number of basis functions", intro, (table,), plots)
