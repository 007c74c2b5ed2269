"""`layerlux export`: Mitsuba 3 and pbrt-v4 scenes, read back and rendered.

The Mitsuba checks render the exported file with Mitsuba 3 itself (its
``scalar_rgb`` variant, which needs no LLVM; a test dependency) and compare
with the profiles core's own radiance: an independent renderer solving the
same radiative transfer from the exported numbers.
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

from layerlux.profiles import Layer, LayerStack, energy_radius, radiance, radiance_peak
from layerlux.render.export import (
    Scene,
    mitsuba_scene,
    mitsuba_xml,
    offset_surface,
    pbrt_scene,
    read_mitsuba_xml,
    read_pbrt,
    slab_surfaces,
    write_scene,
)
from layerlux.render.lighting import DirectionalLight
from layerlux.render.mesh import icosphere
from layerlux.render.renderer import Camera

TWO = REPO / "sample_data" / "two_layer.json"


def run(*args):
    return subprocess.run([sys.executable, "-m", "layerlux", *args], capture_output=True, text=True)


def _stacks():
    coat = Layer([0.002, 0.004, 0.007], [2.19, 2.62, 3.0], 1.5, 0.5, g=0.3, name="coat")
    mid = Layer(0.05, 1.0, 1.5, 0.2, g=0.0, name="mid")  # same index as the coat: no surface between
    base = Layer([0.032, 0.17, 0.48], [0.74, 0.88, 1.01], 1.3, math.inf, g=0.8, name="base")
    return [LayerStack((base,)), LayerStack((coat, base)), LayerStack((coat, mid, base)),
            LayerStack((coat, Layer(0.1, 2.0, 1.4, 1.0)))]  # fmt: skip


def _slab_scene(stack, *, view_deg=0.0, size=(8, 8), spp=64):
    width = 40.0 * float(np.max(energy_radius(stack, 0.999)))
    th = math.radians(view_deg)
    dist = 5.0 * width
    cam = Camera((0.0, dist * math.sin(th), dist * math.cos(th)), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov_deg=2.0)
    return Scene(slab_surfaces(stack, width), cam, (DirectionalLight((0.0, 0.0, -1.0), 1.0),), size=size, spp=spp), width


def _same(a: LayerStack, b: LayerStack):
    assert len(a.layers) == len(b.layers)
    for x, y in zip(a.layers, b.layers):
        for name in ("sigma_a", "sigma_s_prime"):
            np.testing.assert_allclose(getattr(y, name), getattr(x, name), rtol=1e-12, atol=1e-15)
        assert (y.eta, y.g, y.thickness) == pytest.approx((x.eta, x.g, x.thickness), rel=1e-12)


@pytest.mark.parametrize("k", range(4))
def test_export_reads_back_to_the_same_coefficients(tmp_path, k):
    # sigma_s' -> sigma_s = sigma_s'/(1-g) -> (sigma_t, albedo) [Mitsuba: and the scale] -> back again
    stack = _stacks()[k]
    scene, _ = _slab_scene(stack)
    files = [f"surface_{i}.ply" for i in range(len(scene.surfaces))]
    head = "\n".join(f"thickness_mm={'inf' if lay.semi_infinite else repr(lay.thickness)}" for lay in stack.layers)
    _same(stack, read_mitsuba_xml(mitsuba_xml(mitsuba_scene(stack, scene, files), header=head)))
    _same(stack, read_pbrt(head.replace("thickness", "# thickness") + "\n" + pbrt_scene(stack, scene, files)))
    if k == 0:
        _same(stack, read_pbrt(pbrt_scene(stack, scene, files, subsurface=True)))


def test_the_written_files_state_units_and_layers(tmp_path):
    stack = _stacks()[1]
    scene, _ = _slab_scene(stack)
    paths = write_scene(stack, scene, "pbrt", tmp_path / "p", provenance="a test")
    text = paths[0].read_text()
    assert text.startswith("# layerlux export to pbrt") and "lengths in mm" in text and "provenance: a test" in text
    assert "layer 1 coat: thickness_mm=0.5" in text and "layer 2 base: thickness_mm=inf" in text
    _same(stack, read_pbrt(text))
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["scene.pbrt", "surface_0.ply", "surface_1.ply"]
    paths = write_scene(stack, scene, "mitsuba", tmp_path / "m")
    _same(stack, read_mitsuba_xml(paths[0].read_text()))


def test_offset_of_a_sphere_is_the_smaller_sphere():
    # an icosphere's vertex normals are nearly radial: the offset by d is the sphere of radius R - d
    # (to 5e-5: the normals are area-weighted means of face normals, radial to ~1.2e-5 here)
    sphere = icosphere(3, 10.0)
    inner = offset_surface(sphere, 2.0)
    np.testing.assert_allclose(np.linalg.norm(inner.positions_mm, axis=1), 8.0, rtol=5e-5)
    assert inner.closed and inner.n_faces == sphere.n_faces
    for depth in (9.5, 12.0, 25.0):  # near the centre, past it (the sphere turned inside out), beyond
        with pytest.raises(ValueError, match="coat: an inward offset of .* (turns|passes through)"):
            offset_surface(sphere, depth, what="coat")


def test_export_cli_refuses_by_name_and_writes_nothing(tmp_path):
    # a coat thicker than the bunny's ears: the inward offset folds over, named by its layer
    out = run("export", str(TWO), "--to", "mitsuba", "--out", str(tmp_path / "o"), "--mesh",
              str(REPO / "sample_data" / "bunny.ply"), "--size-mm", "20")  # fmt: skip
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "layer 1 (marble coat, 0.5 mm)" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("mine")
    out = run("export", "--preset", "skin1", "--to", "pbrt", "--out", str(tmp_path / "full"))
    assert out.returncode == 2 and "exists and is not an empty folder" in out.stderr
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["x"]
    out = run("export", "--preset", "skin1", "--to", "mitsuba", "--out", str(tmp_path / "s"), "--subsurface")
    assert out.returncode == 2 and "--subsurface is pbrt's" in out.stderr and not (tmp_path / "s").exists()
    out = run("export", "--preset", "skin1", "--to", "mitsuba", "--out", str(tmp_path / "s"), "--roughness", "0")
    assert out.returncode == 2 and "cannot reach a directional or point light" in out.stderr
    assert not (tmp_path / "s").exists()


def test_export_cli_writes_a_scene_that_reads_back(tmp_path):
    out = run("export", str(TWO), "--to", "pbrt", "--out", str(tmp_path / "o"))
    assert out.returncode == 0, out.stderr
    _same(LayerStack.from_json(TWO), read_pbrt((tmp_path / "o" / "scene.pbrt").read_text()))
    out = run("export", str(TWO), "--to", "mitsuba", "--out", str(tmp_path / "m"), "--mesh", str(tmp_path / "s.ply"))
    assert out.returncode == 2 and "s.ply" in out.stderr  # no such mesh


@pytest.mark.parametrize("k, view_deg", [(0, 0.0), (0, 30.0), (1, 0.0)])
def test_mitsuba_renders_the_exported_slab_as_the_profiles_predict(tmp_path, k, view_deg):
    # Mitsuba 3's volumetric path tracer on the exported flat sample (index matched, so the boundary
    # is no surface at all: only the media's numbers, scale, phase function and the nesting are
    # tested) under uniform light square onto it; the radiance it sees is E / pi times the integral of
    # the profiles' Q(r) over the sample (reciprocity), single scattering's peak included.
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    base = LayerStack.preset("skin1").layers[0]
    layers = [Layer(base.sigma_a, base.sigma_s_prime, 1.0, math.inf, g=0.5 if view_deg else 0.0)]
    if k == 1:
        layers.insert(0, Layer(0.01, 3.0, 1.0, 0.5, name="coat"))
    stack = LayerStack(tuple(layers))
    scene, width = _slab_scene(stack, view_deg=view_deg, size=(8, 8), spp=256)
    (path, *_) = write_scene(stack, scene, "mitsuba", tmp_path / "m")
    img = np.array(mi.render(mi.load_file(str(path))))[..., :3].reshape(-1, 3)
    got = img.mean(axis=0)
    r = np.concatenate([[0.0], np.geomspace(1e-5, width / 2, 4000)])
    Q = radiance(stack, r, view_deg=view_deg)
    want = (np.trapezoid(2 * np.pi * r * Q, r, axis=1) + radiance_peak(stack, view_deg=view_deg)) / np.pi
    noise = img.std(axis=0) / math.sqrt(len(img))
    # 5%: the bound for the exported slab against the profiles core; measured (1024 samples a
    # pixel) 0.3% in G and B, 2.3% low in R, the most translucent channel; plus 3 sigma of Mitsuba's noise
    assert np.all(np.abs(got / want - 1) <= 0.05 + 3 * noise / want), (got, want, noise)
    if k == 0 and view_deg == 0.0:
        # and both against the exact answer: an isotropic index-matched half-space under light square to
        # it sends pi L / E = (a / 8) H(1)^2 back along the normal (Chandrasekhar 1950, eq. IV.62); the
        # profiles core is within 0.53% of it (its tables' collision estimator on the normal, within 0.33% of
        # the identity summed over its bins, tests/test_exact.py, then resampled in r and integrated here;
        # 0.25% with the moments' rebuild before), Mitsuba (1024 spp) within 0.1% in G and B and 2.0% low in
        # R, where its estimate is most heavy-tailed
        from test_exact import _h_function

        a = base.sigma_s_prime / (base.sigma_s_prime + base.sigma_a)
        exact = np.array([ac * _h_function(ac, 1.0)[0] ** 2 / 8 for ac in a]) / np.pi
        np.testing.assert_allclose(want, exact, rtol=0.0075)
        assert np.all(np.abs(got / exact - 1) <= 0.05 + 3 * noise / exact), (got, exact, noise)


def test_mitsuba_renders_the_exported_environment_as_chandrasekhar(tmp_path):
    # a uniform environment of radiance L_e: by reciprocity the radiance leaving along the normal is
    # L_e times the albedo for light square to the surface, 1 - H(1) sqrt(1 - a) for an isotropic
    # index-matched half-space (Chandrasekhar 1950, eq. IV.63); the profiles core's total reflectance is
    # that too. Checks the environment's export (file, units, no transform needed for a uniform map; the
    # orientation of a marked map was checked by hand against Mitsuba: u = atan2(x, -z) / 2 pi, +y up).
    import OpenEXR

    from layerlux.profiles import total_reflectance
    from test_exact import _h_function

    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    env = tmp_path / "env.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.full((16, 32, 3), 0.5, np.float32)}).write(str(env))  # fmt: skip
    base = LayerStack.preset("skin1").layers[0]
    stack = LayerStack((Layer(base.sigma_a, base.sigma_s_prime, 1.0, math.inf),))
    out = run("export", "--preset", "skin1", "--to", "pbrt", "--out", str(tmp_path / "p"), "--env", str(env))
    assert out.returncode == 2 and "octahedral" in out.stderr and not (tmp_path / "p").exists()
    scene, _ = _slab_scene(stack, spp=256)
    scene = Scene(scene.surfaces, scene.camera, (), size=scene.size, spp=256, environment=str(env))
    (path, *_) = write_scene(stack, scene, "mitsuba", tmp_path / "m")
    assert (tmp_path / "m" / "environment.exr").is_file()
    img = np.array(mi.render(mi.load_file(str(path))))[..., :3].reshape(-1, 3) / 0.5
    got, noise = img.mean(axis=0), img.std(axis=0) / math.sqrt(len(img))
    a = base.sigma_s_prime / (base.sigma_s_prime + base.sigma_a)
    exact = np.array([1.0 - _h_function(ac, 1.0)[0] * math.sqrt(1.0 - ac) for ac in a])
    np.testing.assert_allclose(total_reflectance(stack), exact, rtol=0.005)  # the core (test_exact: 0.2%)
    # 5% and 3 sigma, as for the beam's slab above
    assert np.all(np.abs(got / exact - 1) <= 0.05 + 3 * noise / exact), (got, exact, noise)


def test_blender_script_compiles_reads_back_and_refuses_what_cycles_would_get_wrong(tmp_path):
    # the script is rendered by Blender only by hand (benchmarks/export_blender.py: the flat sample within 2% of
    # the profiles core and 0.5% of Chandrasekhar); here: it is valid Python, it holds the layer's numbers, and a
    # layered stack (Cycles adds nested media) or an environment map is refused by name
    from layerlux.render.export import read_blender

    half = _stacks()[0]
    scene, _ = _slab_scene(half)
    (path, *rest) = write_scene(half, scene, "blender", tmp_path / "b")
    text = path.read_text()
    compile(text, str(path), "exec")
    assert path.name == "scene.py" and "units: lengths in mm" in text and rest[0].name == "surface_0.ply"
    _same(half, read_blender(text))
    (sss, *_) = write_scene(half, scene, "blender", tmp_path / "s", subsurface=True)
    assert "'mfp_mm':" in sss.read_text() and "'mfp_mm':" not in text  # the appearance only for --subsurface
    with pytest.raises(ValueError, match="Cycles adds the media of nested objects"):
        write_scene(_stacks()[1], _slab_scene(_stacks()[1])[0], "blender", tmp_path / "l")
    assert not (tmp_path / "l").exists()
    out = run("export", str(TWO), "--to", "blender", "--out", str(tmp_path / "t"))
    assert out.returncode == 2 and "--to blender exports one layer" in out.stderr and not (tmp_path / "t").exists()
    # an environment map goes beside the script, which lights the world with it (orientation and scale checked by
    # rendering in benchmarks/export_blender.py)
    import OpenEXR

    env = tmp_path / "sky.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": np.full((8, 16, 3), 0.5, np.float32)}).write(str(env))  # fmt: skip
    out = run("export", "--preset", "skin1", "--to", "blender", "--out", str(tmp_path / "e"), "--env", str(env))
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "e" / "scene.py").read_text()
    compile(text, "scene.py", "exec")
    assert "'environment': 'environment.exr'" in text and (tmp_path / "e" / "environment.exr").is_file()
