"""The renderer's exact terms (render/material.py) on a flat slab: the picture of a flat half-space under a
directional light is the exact flat answer, multiple and single scattering, at any pair of angles."""

import math

import numpy as np
import pytest

from layerlux.profiles import Layer, LayerStack, incidence
from layerlux.profiles.wavelet import make_basis
from layerlux.render import Camera, DirectionalLight, Lighting, Renderer, create_context, mesh_from_arrays, precompute
from layerlux.render.lighting import fresnel_transmittance, incidence_cosines
from layerlux.render.material import material_terms

SKIN = dict(sigma_a=[0.032, 0.17, 0.48], sigma_s_prime=[0.74, 0.88, 1.01])  # Jensen et al. 2001 skin1
THETA_I = 50.0


@pytest.fixture(scope="module")
def ctx():
    c = create_context()
    yield c
    c.release()


def _plane(half: float = 24.0, n: int = 81):
    x = np.linspace(-half, half, n)
    X, Y = np.meshgrid(x, x)
    P = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return mesh_from_arrays(P, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]), source="plane")


@pytest.fixture(scope="module", params=[1.0, 1.4])
def slab(request, ctx):
    eta = request.param
    stack = LayerStack((Layer(eta=eta, thickness=math.inf, g=0.0, **SKIN),), name="skin1 half-space")
    mesh = _plane()
    th = math.radians(THETA_I)
    lights = Lighting((DirectionalLight([math.sin(th), 0.0, -math.cos(th)], 1.0),))
    basis = make_basis("box", 20.0, 64)  # 99.8% of this material's multiple scattering lies within 20 mm
    transport = precompute(mesh, lights, basis.edges_mm, eta=eta, ctx=ctx, shadows=False)
    return eta, stack, mesh, lights, basis, transport


@pytest.mark.parametrize("single", ["flat", "traced"])
@pytest.mark.parametrize("view_deg,phi_deg", [(0.0, 0.0), (40.0, 180.0), (65.0, 90.0)])
def test_flat_half_space_is_the_exact_answer(slab, ctx, view_deg, phi_deg, single):
    # the centre pixel against pi L / E = K_m + K_1 of profiles/incidence.py at the same angles: the transports'
    # quadrature and the 20 mm cut (0.2% of the multiple scattering), the float16 storage (1e-4) and the
    # K table's linear interpolation in mu_o (32 nodes), for "traced" the march (exact on the flat for equal
    # channels; skin1's sigma_t spans 0.77-1.49 mm^-1): within 0.7% measured, bound 1.5%.  The diffusion model
    # is 5-27% off the same answer here (the dipole's missing single scattering and Lambertian exit)
    eta, stack, mesh, lights, basis, transport = slab
    th_o, ph = math.radians(view_deg), math.radians(phi_deg)
    v = np.array([math.sin(th_o) * math.cos(ph), math.sin(th_o) * math.sin(ph), math.cos(th_o)])
    cam = Camera(list(200.0 * v), [0.0, 0.0, 0.0], [0.0, 1.0, 0.0] if abs(v[1]) < 0.9 else [1.0, 0.0, 0.0], 2.0)
    with Renderer(mesh, transport, lights, size=(16, 16), camera=cam, ctx=ctx, surface_reflection=False,
                  single_scattering=single) as r:
        r.set_material(stack, basis)
        assert r.terms.model == "exact (tables)"
        px = r.render()[8, 8, :3]
        r.set_material(stack, basis, model="diffusion")
        pd = r.render()[8, 8, :3]
    ci = math.cos(math.radians(THETA_I))
    e_in = ci * float(fresnel_transmittance(ci, eta))
    mu_i = math.sqrt(1.0 - (1.0 - ci * ci) / eta**2)
    layer = stack.layers[0]
    km = incidence.multiple_radiance(layer.sigma_a, layer.sigma_s_prime, eta, 0.0, mu_i, math.cos(th_o))
    k1 = np.array([incidence.single_radiance(layer.sigma_a[c], layer.sigma_s_prime[c], eta, 0.0, mu_i,
                                             math.cos(th_o), math.cos(ph)) for c in range(3)])  # fmt: skip
    want = e_in * (km + k1) / math.pi
    np.testing.assert_allclose(px, want, rtol=0.015)
    assert np.max(np.abs(pd / want - 1.0)) > 0.05  # the fast model is measurably not the exact one


def test_incidence_cosines_weight_the_lights(slab):
    eta, _, mesh, lights, _, transport = slab
    mu = incidence_cosines(mesh, lights, transport.visibility, transport.irradiance, eta)
    assert np.allclose(mu, math.cos(math.radians(THETA_I)), atol=1e-6)
    dark = incidence_cosines(mesh, lights, np.zeros_like(transport.visibility), np.zeros_like(transport.irradiance), eta)
    assert np.all(dark == 1.0)  # no light: the normal-incidence exit


def test_terms_record_their_model_and_reject_a_bad_one(slab):
    _, stack, _, _, basis, _ = slab
    t = material_terms(stack, basis)
    assert t.exact and t.exit.shape[0] == 3 and np.all(t.single_albedo > 0)
    d = material_terms(stack, basis, model="diffusion")
    assert not d.exact and d.model.startswith("diffusion")
    with pytest.raises(ValueError, match="model must be one of"):
        material_terms(stack, basis, model="dipole")


def _two_planes(d: float, half: float = 20.0, n: int = 21):
    """A slab of thickness d as two parallel square planes: the front at z = 0 facing +z, the back at z = -d."""
    x = np.linspace(-half, half, n)
    X, Y = np.meshgrid(x, x)
    front = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    back = front - [0.0, 0.0, d]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, e = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    f_front = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    f_back = f_front[:, ::-1] + n * n
    return mesh_from_arrays(np.concatenate([front, back]), np.concatenate([f_front, f_back]), source="two planes")


def test_traced_single_scattering_crosses_a_thin_part_lit_from_behind(ctx):
    # a 1.5 mm slab lit from behind along its normal, seen from the front along it, eta 1: the once-scattered
    # light is E sigma_s p(0) d exp(-sigma_t d) (every path inside has length d); "flat" has none of it (the
    # front faces away from the light).  The march's 64 equal steps over 6 mean free paths (0.085 mm here) cut the
    # slab's far side to a step: 1.9% high measured at 0.5 and 1.5 mm (0.2% low at 4 mm), bound 5%
    d = 1.5
    layer = Layer(eta=1.0, thickness=math.inf, g=0.0, **SKIN)
    stack = LayerStack((layer,))
    mesh = _two_planes(d)
    assert np.allclose(mesh.normals[: mesh.n_vertices // 2], [0, 0, 1])
    lights = Lighting((DirectionalLight([0.0, 0.0, 1.0], 1.0),))  # travelling +z: enters through the back
    basis = make_basis("box", 20.0, 16)
    transport = precompute(mesh, lights, basis.edges_mm, eta=1.0, ctx=ctx)
    cam = Camera([0.0, 0.0, 200.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 2.0)
    out = {}
    for single in ("traced", "flat"):
        with Renderer(mesh, transport, lights, size=(16, 16), camera=cam, ctx=ctx, single_scattering=single) as r:
            terms = material_terms(stack, basis)
            r.set_vertex_radiance(np.zeros((mesh.n_vertices, 3)), eta=1.0, terms=terms)  # single scattering only
            out[single] = r.render()[8, 8, :3]
    sigma_t = np.asarray(layer.sigma_a) + np.asarray(layer.sigma_s_prime)
    want = np.asarray(layer.sigma_s_prime) / (4.0 * math.pi) * d * np.exp(-sigma_t * d)
    np.testing.assert_allclose(out["traced"], want, rtol=0.05)
    assert np.all(out["flat"] == 0.0)


@pytest.mark.parametrize("eta", [1.0, 1.4])
def test_oblique_shift_operator_on_a_plane(eta):
    # the light's travel along the plane is sin(theta_i) / eta (Snell) along +x; the least-squares directional
    # derivative is exact on a linear field: D (a x + b y) = a |t| (float64 rounding only)
    from layerlux.render.shift import directional_derivative, travel_along_surface

    mesh = _plane(10.0, 21)
    th = math.radians(THETA_I)
    lights = Lighting((DirectionalLight([math.sin(th), 0.0, -math.cos(th)], 1.0),))
    t = travel_along_surface(mesh, lights, np.ones((mesh.n_vertices, 1)), eta)
    assert np.allclose(t, [math.sin(th) / eta, 0.0, 0.0], atol=1e-12)
    D = directional_derivative(mesh, t)
    f = 0.7 * mesh.positions_mm[:, 0] - 0.2 * mesh.positions_mm[:, 1]
    assert np.allclose(D @ f, 0.7 * math.sin(th) / eta, atol=1e-9)
    assert np.allclose(D @ np.ones(mesh.n_vertices), 0.0, atol=1e-12)  # a uniform field does not move
