"""Profile bases (layerlux.profiles.wavelet): Table 2, round trips, edge response.

Numbers come from the seed paper's Table 2 (the Haar set), analytic identities
(the half-plane response of a Gaussian is an erf; a lit disc's area), and
``benchmarks/basis_accuracy.py`` (the headline accuracy figures).
"""

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.special

from layerlux.profiles import (
    LayerStack,
    energy_radius,
    grid_profiles,
    preset_layer,
    reflectance,
    total_reflectance,
)
from layerlux.profiles.wavelet import (
    TABLE2_COUNTS,
    BoxBasis,
    HaarBasis,
    choose_r_max,
    edge_response,
    edge_response_cells,
    geometric_edges,
    haar_tree,
    half_plane_area,
    make_basis,
)

COUNTS = (8, 16, 32, 64, 128)
KINDS = {
    "haar-nonlinear": lambda r, n: HaarBasis(r, n),
    "haar-nonlinear-energy": lambda r, n: HaarBasis(r, n, projection="energy"),
    "haar-lowpass": lambda r, n: HaarBasis(r, n, "lowpass"),
    "box": lambda r, n: BoxBasis(r, n),
}


def fig8_stack():
    return LayerStack((preset_layer("marble", 0.5), preset_layer("potato", 1.0), preset_layer("ketchup")))


# -- Table 2 and the tree --------------------------------------------------------
def test_table2_counts():
    # seed paper, Table 2: Phi plus 1,1,1,1,2,2,3,5,7,10,14,16 wavelets at levels 1-12
    b = HaarBasis(3.0)
    assert b.n_functions == 64 == 1 + sum(TABLE2_COUNTS)
    assert b.level_counts == TABLE2_COUNTS
    # translations nearest the incidence point: 1..n_j at each level
    for j, n in enumerate(TABLE2_COUNTS, start=1):
        assert [i for jj, i in b.wavelets if jj == j] == list(range(1, n + 1))
    e = b.edges_mm
    assert e.size == 65 and e[0] == 0 and e[-1] == 3.0
    # level 12's 16 wavelets split [0, r_max/128] into 32 cells of r_max/4096
    np.testing.assert_allclose(np.diff(e[:33]), 3.0 / 4096, rtol=1e-12)
    # the coarsest cell is the second half of the level-1 wavelet
    assert e[-2] == 1.5


@pytest.mark.parametrize("kind", ["haar-nonlinear", "haar-lowpass"])
@pytest.mark.parametrize("n", COUNTS)
def test_tree_and_span(kind, n):
    b = KINDS[kind](2.0, n)
    kept = set(b.wavelets)
    assert len(kept) == n - 1
    for j, i in kept:
        assert j == 1 or (j - 1, (i + 1) // 2) in kept, f"{(j, i)} kept without its parent"
    # orthonormal in L2(dr): S^T diag(dr) S = I (to rounding)
    S = b.synthesis
    np.testing.assert_allclose(S.T @ (np.diff(b.edges_mm)[:, None] * S), np.eye(n), atol=1e-12)
    # every function is constant on every cell: sample strictly inside cells
    e = b.edges_mm
    u = np.array([0.1, 0.5, 0.9])
    r = (e[:-1, None] + np.diff(e)[:, None] * u).ravel()
    for f in range(n):
        c = np.zeros((3, n))
        c[:, f] = 1.0
        vals = b.reconstruct(c, r)[0].reshape(-1, 3)
        np.testing.assert_array_equal(vals, vals[:, :1].repeat(3, axis=1))


def test_nonlinear_sets_are_nested():
    sets = [set(HaarBasis(1.0, n).wavelets) for n in COUNTS]
    for small, big in zip(sets, sets[1:]):
        assert small < big


def test_lowpass_is_complete_levels():
    b = HaarBasis(1.0, 64, "lowpass")
    assert b.level_counts == (1, 2, 4, 8, 16, 32)
    np.testing.assert_allclose(np.diff(b.edges_mm), 1 / 64, rtol=1e-12)


def test_haar_tree_rejects_orphans():
    with pytest.raises(ValueError, match="without its parent"):
        haar_tree((1, 0, 1))
    with pytest.raises(ValueError, match=r"counts\[1\]"):
        haar_tree((1, 3))


def test_geometric_edges():
    e = geometric_edges(10.0, 64)
    assert e.size == 65 and e[0] == 0 and e[1] == pytest.approx(1e-3) and e[-1] == 10.0
    ratios = e[2:] / e[1:-1]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-12)


def test_explicit_partition_and_key():
    e = np.array([0.0, 0.1, 0.5, 2.0])
    b = BoxBasis(2.0, 3, e)
    np.testing.assert_array_equal(b.edges_mm, e)
    assert b.key() == BoxBasis(2.0, 3, e.copy()).key()
    assert b.key() != BoxBasis(2.0, 3).key()
    assert HaarBasis(2.0, 16).key() != HaarBasis(2.0, 16, projection="energy").key()
    hash(HaarBasis(2.0, 16).key())
    with pytest.raises(ValueError, match="partition must hold"):
        BoxBasis(2.0, 4, e)
    with pytest.raises(ValueError, match="partition edges"):
        BoxBasis(2.0, 3, [0.0, 0.5, 0.1, 2.0])
    with pytest.raises(ValueError, match="partition edges"):
        BoxBasis(2.0, 3, [0.0, 0.1, 0.5, 1.9])


def test_coefficients_and_cell_values_are_inverse():
    rng = np.random.default_rng(3)
    for b in (HaarBasis(3.0, 32), HaarBasis(3.0, 20, "lowpass"), BoxBasis(3.0, 12)):
        v = rng.normal(size=(3, b.n_cells))
        np.testing.assert_allclose(b.cell_values(b.coefficients(v)), v, atol=1e-12)


# -- projection ----------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("n", COUNTS)
def test_round_trip(kind, n):
    # project(reconstruct(c)) == c: on a knot grid the reconstructed function is
    # exactly the piecewise-linear one read back, and the cell integrals are exact,
    # so only rounding remains (1e-12 of the largest coefficient)
    rng = np.random.default_rng(n)
    b = KINDS[kind](5.0, n)
    c = rng.normal(size=(3, n))
    g = b.knot_grid(3)
    np.testing.assert_allclose(b.project(g, b.reconstruct(c, g)), c, rtol=0, atol=1e-12 * np.abs(c).max())
    np.testing.assert_allclose(b.reconstruct(c, g) @ b.projector(g), c, rtol=0, atol=1e-12 * np.abs(c).max())


def test_energy_projection_keeps_energy():
    # with weight r dr every cell keeps int R r dr of the piecewise-linear
    # interpolant; summed, the total: Simpson is exact on each interval
    stack = LayerStack.preset("skin1")
    r_max = 15.0
    r = np.concatenate([[0.0], np.geomspace(1e-4, r_max, 700)])
    R = reflectance(stack, r)
    b = BoxBasis(r_max, 32)
    v = b.cell_values(b.project(r, R))
    energy = v @ (0.5 * np.diff(b.edges_mm**2))
    h = np.diff(r)
    mid = 0.25 * (R[:, :-1] + R[:, 1:]) * (r[:-1] + r[1:])
    exact = np.sum(h / 6 * (R[:, :-1] * r[:-1] + 4 * mid + R[:, 1:] * r[1:]), axis=1)
    np.testing.assert_allclose(energy, exact, rtol=1e-12)


def test_plain_projection_is_haar_analysis():
    # plain averages are the orthogonal Haar analysis: c_f = int R Phi_f dr, with
    # the integral taken independently by the trapezoid on a grid holding every
    # edge (exact for the piecewise-linear profile times a piecewise constant)
    b = HaarBasis(8.0, 16)
    r = np.unique(np.concatenate([np.linspace(0, 8.0, 301), b.edges_mm]))
    R = np.exp(-np.outer([1.0, 0.5, 2.0], r))
    c = b.project(r, R)
    e = b.edges_mm
    direct = np.zeros((3, 16))
    for k in range(16):
        m = (r >= e[k]) & (r <= e[k + 1])
        direct += np.trapezoid(R[:, m], r[m], axis=1)[:, None] * b.synthesis[k][None, :]
    np.testing.assert_allclose(c, direct, rtol=1e-12, atol=1e-15)


def test_projection_ignores_samples_beyond_r_max():
    b = BoxBasis(4.0, 8)
    r = np.linspace(0, 6.0, 601)  # 4.0 is a sample
    R = np.exp(-np.outer([1.0, 1.0, 1.0], r))
    R2 = R.copy()
    R2[:, r > 4.0] = 1e3
    np.testing.assert_array_equal(b.project(r, R), b.project(r, R2))


def test_grid_ending_within_rounding_of_r_max():
    b = BoxBasis(4.0, 8)
    r = np.linspace(0, 4.0 * (1 - 1e-13), 401)
    np.testing.assert_allclose(b.project(r, np.ones((3, 401))), 1.0, rtol=1e-10)


def test_projection_cache_follows_grid():
    # the cached matrix is keyed by the grid's values: a grid of the same size
    # with one value moved must get its own matrix (compare a fresh basis)
    b = BoxBasis(4.0, 8)
    r = np.linspace(0, 4.0, 101)
    b.project(r, np.vstack([r] * 3))
    r2 = r.copy()
    r2[50] += 0.01
    R2 = np.vstack([r2**2] * 3)
    np.testing.assert_array_equal(b.project(r2, R2), BoxBasis(4.0, 8).project(r2, R2))
    r[50] += 0.01  # mutating the caller's array after a call must not matter either
    np.testing.assert_array_equal(b.project(r, R2), BoxBasis(4.0, 8).project(r2, R2))


# -- edge response ----------------------------------------------------------------------
def test_half_plane_area_against_quadrature():
    # A(r, s) = int_0^r rho theta(rho, s) d rho with theta = 2 arccos(clip(s / rho))
    r = np.array([0.3, 1.0, 2.5])
    s = np.array([-3.0, -1.0, -0.2, 0.0, 0.4, 1.0, 2.0])
    A = half_plane_area(r, s)
    for a, si in enumerate(s):
        for b, ri in enumerate(r):
            ref, _ = scipy.integrate.quad(
                lambda x: x * 2 * np.arccos(np.clip(si / x, -1, 1)), 0, ri, points=[abs(si)] if abs(si) < ri else None
            )
            assert A[a, b] == pytest.approx(ref, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(half_plane_area(r, [0.0])[0], np.pi * r**2 / 2)


def test_gaussian_edge_response_is_erf():
    # R = exp(-r^2 / 2 sigma^2) / (2 pi sigma^2) integrates to 1 over the plane,
    # and over the half-plane x' < 0 seen from (s, 0) to Phi(-s / sigma):
    # E(s) = erfc(s / (sigma sqrt 2)) / 2.  The sampled rule is second order:
    # 4000 intervals over 8 sigma give ~1e-7.
    sigma = 0.7
    r = np.linspace(0, 8 * sigma, 4001)
    R = np.vstack([np.exp(-(r**2) / (2 * sigma**2)) / (2 * np.pi * sigma**2)] * 3)
    s = np.linspace(-3, 3, 61)
    exact = 0.5 * scipy.special.erfc(s / (sigma * math.sqrt(2)))
    np.testing.assert_allclose(edge_response(r, R, s)[0], exact, atol=1e-6)
    # a narrow Gaussian tends to the step function (the trapezoid's relative
    # error (h / sigma)^2 / 12 = 1.3e-6 here sets the tolerance)
    r = np.linspace(0, 0.08, 2001)
    R = np.vstack([np.exp(-(r**2) / (2 * 0.01**2)) / (2 * np.pi * 0.01**2)] * 3)
    np.testing.assert_allclose(edge_response(r, R, [-1.0, -0.1, 0.1, 1.0])[0], [1, 1, 0, 0], atol=3e-6)


def test_edge_response_deep_in_light_is_total_reflectance():
    # far inside the lit half-plane every annulus is lit: E -> 2 pi int r R dr
    stack = LayerStack.preset("skin1")
    r, R, _ = grid_profiles(stack)
    E = edge_response(r, R, [-200.0])[:, 0]
    np.testing.assert_allclose(E, total_reflectance(stack, model="diffusion"), rtol=1e-4)  # QFHT/log-grid quadrature
    # and at the edge itself, half of it
    np.testing.assert_allclose(edge_response(r, R, [0.0])[:, 0], 0.5 * E, rtol=1e-9)


def test_edge_response_cells_of_basis():
    b = BoxBasis(2.0, 16)
    c = np.ones((3, 16))
    # a constant profile v on [0, r_max] at s = 0 gives v pi r_max^2 / 2
    np.testing.assert_allclose(b.edge_response(c, [0.0])[:, 0], np.pi * 2.0**2 / 2)
    np.testing.assert_allclose(edge_response_cells(b.edges_mm, b.cell_values(c), [-5.0]), np.pi * 4.0)


# -- headline numbers (benchmarks/basis_accuracy.py) ---------------------------------------
def _edge_error(stack, basis_of):
    """max_s |E~ - E| / max_s E per channel, as in benchmarks/basis_accuracy.py
    (coarser s sampling to keep the test short)."""
    r_max = float(energy_radius(stack, 0.999).max())
    r, R, _ = grid_profiles(stack)
    r = np.concatenate([[0.0], r])
    R = np.concatenate([R[:, :1], R], axis=1)
    h = r_max / 2
    g = np.geomspace(1e-6 * r_max, h, 150)
    s = np.unique(np.concatenate([np.linspace(-h, h, 201), g, -g, [0.0]]))
    E = edge_response(r, R, s)
    rs = np.concatenate([r[r < r_max], [r_max]])
    out = {}
    for name, make in basis_of.items():
        b = make(r_max)
        Ea = b.edge_response(b.project(rs, reflectance(stack, rs, model="diffusion")), s)
        out[name] = np.max(np.abs(Ea - E), axis=1) / np.max(E, axis=1)
    return out


@pytest.mark.parametrize(
    "stack, haar_range",
    [
        (LayerStack.preset("marble"), (0.02, 0.05)),
        (LayerStack.preset("skin1"), (0.035, 0.07)),
        (fig8_stack(), (0.01, 0.03)),
    ],
    ids=["marble", "skin1", "fig8"],
)
def test_headline_edge_errors(stack, haar_range):
    err = _edge_error(
        stack,
        {"box": lambda r: make_basis("box", r, 64), "haar": lambda r: HaarBasis(r, 64)},
    )
    # the report's target: box functions at 64 within 0.5 % (the benchmark
    # measures 0.10-0.13 % on these; the floor is the ~0.065 % of energy beyond r_max)
    assert err["box"].max() < 0.005
    assert err["box"].max() > 5e-4  # the truncation floor is real: a zero here means a broken check
    # the Table 2 basis with plain averages: the benchmark measures 3.3 %, 5.2 %
    # and 1.7 %; the range allows ~30 % for changes of the model's grid
    lo, hi = haar_range
    assert lo < err["haar"].max() < hi
    assert err["haar"].max() > 5 * err["box"].max()


# -- r_max ----------------------------------------------------------------------------------
def test_choose_r_max():
    marble, skin = LayerStack.preset("marble"), LayerStack.preset("skin1")
    r_m = float(energy_radius(marble, 0.999).max())
    assert choose_r_max(marble) == pytest.approx(r_m)
    assert choose_r_max([skin, marble]) == pytest.approx(max(r_m, float(energy_radius(skin, 0.999).max())))
    assert choose_r_max([marble], object_size_mm=10.0) == 10.0
    assert choose_r_max(marble, fraction=0.99) < r_m
    with pytest.raises(ValueError, match="fraction"):
        choose_r_max(marble, fraction=1.0)
    with pytest.raises(ValueError, match="object_size_mm"):
        choose_r_max(marble, object_size_mm=-1)
    with pytest.raises(ValueError, match="stacks"):
        choose_r_max([])


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "x", None])
def test_bad_r_max(bad):
    with pytest.raises(ValueError, match="r_max_mm"):
        HaarBasis(bad)
    with pytest.raises(ValueError, match="r_max_mm"):
        BoxBasis(bad)


def test_bad_options():
    with pytest.raises(ValueError, match="n_functions"):
        BoxBasis(1.0, 0)
    with pytest.raises(ValueError, match="n_functions"):
        HaarBasis(1.0, 2.5)
    with pytest.raises(ValueError, match="n_functions"):
        HaarBasis(1.0, 1000)  # beyond the stored nonlinear sets
    with pytest.raises(ValueError, match="selection"):
        HaarBasis(1.0, 64, "fancy")
    with pytest.raises(ValueError, match="projection"):
        HaarBasis(1.0, 64, projection="rdr")
    with pytest.raises(ValueError, match="partition"):
        BoxBasis(1.0, 64, "uniform")
    with pytest.raises(ValueError, match="r_min_mm"):
        BoxBasis(1.0, 64, r_min_mm=2.0)
    with pytest.raises(ValueError, match="kind"):
        make_basis("fourier", 1.0)


def test_bad_profiles_and_grids():
    b = BoxBasis(2.0, 8)
    r = np.linspace(0, 2.0, 50)
    R = np.ones((3, 50))
    with pytest.raises(ValueError, match=r"R must have shape \(3, 50\)"):
        b.project(r, np.ones((2, 50)))
    with pytest.raises(ValueError, match=r"R must have shape \(3, 50\)"):
        b.project(r, np.ones((3, 49)))
    bad = R.copy()
    bad[1, 7] = np.nan
    with pytest.raises(ValueError, match="R must be finite"):
        b.project(r, bad)
    with pytest.raises(ValueError, match=r"cover \[0, r_max\]"):
        b.project(np.linspace(0, 1.9, 50), R)
    with pytest.raises(ValueError, match=r"cover \[0, r_max\]"):
        b.project(np.linspace(0.01, 2.0, 50), R)
    with pytest.raises(ValueError, match="r_mm must be non-decreasing"):
        b.project(r[::-1], R)
    with pytest.raises(ValueError, match="r_mm must hold finite"):
        b.project(np.where(r > 1, np.nan, r), R)
    with pytest.raises(ValueError, match=r"c must have shape \(3, 8\)"):
        b.reconstruct(np.ones((3, 7)), r)
    with pytest.raises(ValueError, match="r_mm"):
        b.reconstruct(np.ones((3, 8)), -r)
