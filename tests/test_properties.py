"""Property tests (hypothesis): random valid stacks, invalid values, mutated files, odd images.

What is asserted, and why:

* valid stacks (1-3 layers, sigma_a log-uniform in [1e-6, 1e3] mm^-1,
  sigma_s' log-uniform in [1e-4, 1e4] mm^-1, eta in [1, 3], g in [0, 0.95],
  thickness log-uniform in [1e-4, 1e3] mm or inf for the last layer) through
  the totals and the profiles: no exception but ValueError, every output
  finite, R(r), T(r), Q(r) >= 0, totals in [0, 1] and R + T <= 1 + RT_TOL per
  channel.  model="diffusion" for every stack; model="exact" for half-spaces
  inside the tables' (eta, g) range (outside it, and for layered stacks,
  "exact" is the Monte Carlo: seconds a stack, so only a handful of cheap
  layered stacks are drawn for it, with reduced ranges);
* invalid values (NaN, inf, negative, zero where not allowed, strings, wrong
  lengths, ...) raise ValueError whose message names the field;
* randomly mutated material, capture and profile JSON files read by the
  project's readers raise nothing but ValueError;
* odd .npy images (shapes, dtypes) in a small capture measured by the acquire
  pipeline raise nothing but ValueError.

Warnings: only the documented ones are allowed (ProfileValidityWarning from
the profiles, AcquireWarning from the acquire stage); every other warning
(a numpy RuntimeWarning, say) is recorded and fails the test with its text.

Every test is derandomized (the same examples on every run) and uses no
example database, so CI is reproducible and nothing is written to the tree.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from layerlux.acquire import AcquireWarning, Capture, RadialProfile, measure
from layerlux.acquire import synthetic as sy
from layerlux.profiles import (
    Layer,
    LayerStack,
    choose_r_max,
    energy_radius,
    grid_profiles,
    layered_mc,
    radiance,
    radiance_peak,
    reflectance,
    total_reflectance,
    total_transmittance,
    transmittance,
)
from layerlux.profiles import exact as _exact
from layerlux.profiles.model import ProfileValidityWarning

#: R + T may exceed 1 by this much per channel (quadrature and interpolation error, Monte Carlo noise)
RT_TOL = 1e-3
#: radii of the profiles, mm: 0, then 1e-4 .. 1e3
RADII = np.concatenate([[0.0], np.geomspace(1e-4, 1e3, 15)])


def _settings(n: int, **kw):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
        **kw,
    )


# -- strategies ---------------------------------------------------------------------------------
def log_uniform(lo: float, hi: float):
    return st.floats(math.log10(lo), math.log10(hi), allow_nan=False).map(lambda x: float(10.0**x))


def channels(lo: float, hi: float):
    """A coefficient: one number (broadcast) or three."""
    one = log_uniform(lo, hi)
    return st.one_of(one, st.lists(one, min_size=3, max_size=3))


@st.composite
def layers(draw, last: bool, *, sa=(1e-6, 1e3), ssp=(1e-4, 1e4), eta=(1.0, 3.0), g=(0.0, 0.95), d=(1e-4, 1e3),
           semi=None):  # fmt: skip
    semi_infinite = last and (draw(st.booleans()) if semi is None else semi)
    return Layer(
        draw(channels(*sa)),
        draw(channels(*ssp)),
        draw(st.floats(*eta)),
        math.inf if semi_infinite else draw(log_uniform(*d)),
        g=draw(st.floats(*g)),
    )


@st.composite
def stacks(draw, max_layers: int = 3, **kw):
    n = draw(st.integers(1, max_layers))
    return LayerStack(tuple(draw(layers(i == n - 1, **kw)) for i in range(n)))


def describe(stack: LayerStack) -> str:
    """The stack as Python that rebuilds it (for failure messages)."""

    def ch(a):
        return repr([float(x) for x in a])

    th = lambda x: "math.inf" if math.isinf(x) else repr(x)
    return "LayerStack((" + ", ".join(
        f"Layer({ch(lay.sigma_a)}, {ch(lay.sigma_s_prime)}, eta={lay.eta!r}, thickness={th(lay.thickness)}, g={lay.g!r})"
        for lay in stack.layers
    ) + ",))"


class Recorder:
    """Record every warning; afterwards fail on any not of the documented categories."""

    def __init__(self, *allowed: type[Warning]):
        self.allowed = allowed

    def __enter__(self):
        self._cm = warnings.catch_warnings(record=True)
        self.caught = self._cm.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._cm.__exit__(*exc)
        return False

    def check(self, what: str = "") -> None:
        bad = [w for w in self.caught if not issubclass(w.category, self.allowed)]
        assert not bad, f"undocumented warning(s) {what}: " + "; ".join(
            f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})" for w in bad[:3]
        )


def _only_value_error(fn, what: str):
    """Call fn(); return its result, or None when it raised ValueError; any other exception fails."""
    try:
        return fn()
    except ValueError:
        return None
    except Exception as exc:  # noqa: BLE001 - the point of the test
        pytest.fail(f"{what}: {type(exc).__name__} escaped (only ValueError may): {exc!r}")


def _check_profile(name: str, out, stack, n: int):
    assert out.shape == (3, n), f"{name} has shape {out.shape}, expected (3, {n}) for {describe(stack)}"
    assert np.all(np.isfinite(out)), f"{name} is not finite: {out.tolist()} for {describe(stack)}"
    assert np.all(out >= 0), f"{name} is negative (min {out.min():.6g}) for {describe(stack)}"


def _check_totals(R, T, stack, model):
    for name, v in (("total_reflectance", R), ("total_transmittance", T)):
        assert v.shape == (3,), f"{name}[{model}] has shape {v.shape}"
        assert np.all(np.isfinite(v)), f"{name}[{model}] = {v.tolist()} is not finite for {describe(stack)}"
        assert np.all((v >= 0) & (v <= 1)), f"{name}[{model}] = {v.tolist()} is outside [0, 1] for {describe(stack)}"
    assert np.all(R + T <= 1 + RT_TOL), (
        f"R + T = {(R + T).tolist()} > 1 + {RT_TOL:g} under model={model!r} for {describe(stack)}"
    )


def _run_stack(stack: LayerStack, model: str, view_deg: float):
    with Recorder(ProfileValidityWarning) as rec:
        what = f"{model} on {describe(stack)}"
        R = _only_value_error(lambda: total_reflectance(stack, model=model), f"total_reflectance {what}")
        T = _only_value_error(lambda: total_transmittance(stack, model=model), f"total_transmittance {what}")
        if R is not None and T is not None:
            _check_totals(R, T, stack, model)
        n = RADII.size
        for name, fn in (
            ("reflectance", lambda: reflectance(stack, RADII, model=model)),
            ("transmittance", lambda: transmittance(stack, RADII, model=model)),
            ("radiance", lambda: radiance(stack, RADII, view_deg=view_deg, model=model)),
        ):
            out = _only_value_error(fn, f"{name} {what}")
            if out is not None:
                _check_profile(f"{name}[{model}]", out, stack, n)
        peak = _only_value_error(lambda: radiance_peak(stack, model=model), f"radiance_peak {what}")
        if peak is not None:
            assert np.all(np.isfinite(peak)) and np.all((peak >= 0) & (peak <= 1)), (
                f"radiance_peak[{model}] = {peak.tolist()} for {describe(stack)}"
            )
    rec.check(f"from {what}")


views = st.one_of(st.just(0.0), st.floats(0.0, 85.0))


# -- valid stacks ---------------------------------------------------------------------------------
@_settings(200)
@given(stacks(), views)
def test_random_stacks_diffusion(stack, view_deg):
    _run_stack(stack, "diffusion", view_deg)


@_settings(80)
@given(stacks())
def test_random_stacks_grid_and_energy_radius(stack):
    with Recorder(ProfileValidityWarning) as rec:
        out = _only_value_error(lambda: grid_profiles(stack), f"grid_profiles on {describe(stack)}")
        if out is not None:
            r, R, T = out
            assert np.all(np.isfinite(r)) and np.all(r > 0) and np.all(np.diff(r) > 0)
            _check_profile("grid R", R, stack, r.size)
            _check_profile("grid T", T, stack, r.size)
        e = _only_value_error(lambda: energy_radius(stack), f"energy_radius on {describe(stack)}")
        if e is not None:
            assert np.all(np.isfinite(e)) and np.all(e >= 0), f"energy_radius = {e.tolist()} for {describe(stack)}"
        m = _only_value_error(lambda: choose_r_max(stack), f"choose_r_max on {describe(stack)}")
        if m is not None:
            assert math.isfinite(m) and m >= 0, f"choose_r_max = {m!r} for {describe(stack)}"
    rec.check(f"from {describe(stack)}")


def _table_range():
    (e0, e1), (g0, g1) = _exact._ranges()
    return (e0, min(e1, 3.0)), (g0, min(g1, 0.95))


@_settings(150)
@given(st.data(), views)
def test_random_halfspaces_exact(data, view_deg):
    (e0, e1), (g0, g1) = _table_range()
    layer = data.draw(layers(True, eta=(e0, e1), g=(g0, g1), semi=True))
    stack = LayerStack((layer,))
    assert _exact.in_range(layer.eta, layer.g)
    _run_stack(stack, "exact", view_deg)


@_settings(3)
@given(stacks(max_layers=2, sa=(0.05, 5.0), ssp=(0.5, 5.0), d=(0.05, 1.0), eta=(1.0, 2.0), g=(0.0, 0.9)), views)
def test_a_few_layered_stacks_exact(stack, view_deg):
    """The Monte Carlo: a handful of stacks, ranges reduced so that each takes about a second."""
    assume(len(stack) > 1 or not stack.semi_infinite)
    assume(layered_mc.events_estimate(stack) <= 1e7)
    _run_stack(stack, "exact", view_deg)


# -- invalid values -------------------------------------------------------------------------------
GOOD = {"sigma_a": 0.05, "sigma_s_prime": 1.5, "eta": 1.3, "thickness": 1.0, "g": 0.0}
NAN, INF = float("nan"), float("inf")


class Opaque:
    """An object that is no number (repr stable, for test ids)."""

    def __repr__(self):
        return "Opaque()"


def _id(v) -> str:
    text = repr(v)
    if isinstance(v, int) and abs(v) > 10**20:
        text = f"10**{len(str(abs(v))) - 1}"
    return text.replace("1" + "0" * 400, "10**400")[:40]


COMMON_BAD = [NAN, INF, -INF, -1.0, "abc", "", None, [], {}, Opaque(), 10**400]
INVALID = {
    "sigma_a": COMMON_BAD + [-1e-12, [0.1, 0.2], [0.1, 0.2, 0.3, 0.4], [[0.1, 0.2, 0.3]], [0.1, NAN, 0.1],
                             [0.1, -0.1, 0.1], ["a", "b", "c"], "0.1", True, [0.1, 0.2, 10**400]],
    "sigma_s_prime": COMMON_BAD + [0.0, [0.1, 0.0, 0.1], [1.0, 2.0], [1.0, 2.0, 3.0, 4.0], [[1.0, 2.0, 3.0]],
                                   [1.0, INF, 1.0], "1.5", True],
    "eta": COMMON_BAD + [0.0, [1.3], [1.3, 1.3, 1.3], "1.3", True, complex(1.3, 0.1)],
    "thickness": [NAN, -INF, -1.0, 0.0, "abc", "", None, [], [1.0], {}, Opaque(), "1.0", True, 10**400],
    "g": COMMON_BAD + [1.0, -1.0, 1.5, [0.5], "0.5", True],
}
INVALID_CASES = [(f, v) for f, vals in INVALID.items() for v in vals]


@pytest.mark.parametrize("field,value", INVALID_CASES, ids=[f"{f}={_id(v)}" for f, v in INVALID_CASES])
def test_invalid_layer_values_raise_value_error_naming_the_field(field, value):
    kw = dict(GOOD, **{field: value})
    with pytest.raises(ValueError) as info:
        Layer(kw["sigma_a"], kw["sigma_s_prime"], kw["eta"], kw["thickness"], g=kw["g"])
    assert field in str(info.value), f"the message does not name {field!r}: {info.value}"


def test_invalid_stacks_raise_value_error_naming_the_field():
    semi = Layer(0.05, 1.5, 1.3, math.inf)
    finite = Layer(0.05, 1.5, 1.3, 1.0)
    for layers_, word in (((semi, finite), "thickness"), ((), "layers"), ((finite, "x"), "layers[1]"),
                          (None, "layers"), (3, "layers")):  # fmt: skip
        with pytest.raises(ValueError) as info:
            LayerStack(layers_)
        assert word in str(info.value), f"{layers_!r}: the message does not name {word!r}: {info.value}"


STACK = LayerStack((Layer(0.05, 1.5, 1.3, math.inf),))
BAD_RADII = [[NAN], [INF], [-1.0], [[1.0, 2.0]], 1.0, ["a"], "1", None, Opaque(), [[1.0, 2.0], [3.0]], [1.0, None],
             [complex(1, 1)]]  # fmt: skip


@pytest.mark.parametrize("fn", [reflectance, transmittance, radiance], ids=lambda f: f.__name__)
@pytest.mark.parametrize("r", BAD_RADII, ids=_id)
def test_invalid_radii_raise_value_error_naming_r_mm(fn, r):
    with pytest.raises(ValueError) as info:
        fn(STACK, r, model="diffusion")
    assert "r_mm" in str(info.value), f"the message does not name 'r_mm': {info.value}"


OPTION_CASES = [
    ("model", "bogus"), ("model", None), ("model", ["auto"]), ("model", 1),
    ("tolerance", NAN), ("tolerance", 0.0), ("tolerance", 1.0), ("tolerance", "0.1"), ("tolerance", -0.1), ("tolerance", True),
    ("layer_model", "bogus"), ("layer_model", None), ("layer_model", 1),
    ("method", "bogus"), ("method", 1),
]  # fmt: skip


@pytest.mark.parametrize("fn", [reflectance, transmittance], ids=lambda f: f.__name__)
@pytest.mark.parametrize("option,value", OPTION_CASES, ids=[f"{o}={v!r}" for o, v in OPTION_CASES])
def test_invalid_options_raise_value_error_naming_them(fn, option, value):
    stack = LayerStack((Layer(0.05, 1.5, 1.3, 0.5), Layer(0.1, 2.0, 1.4, math.inf)))  # layered: the Hankel path
    with pytest.raises(ValueError) as info:
        fn(stack, [0.5, 1.0], **{option: value})
    assert option in str(info.value), f"the message does not name {option!r}: {info.value}"


@pytest.mark.parametrize("option,value", [("view_deg", NAN), ("view_deg", -1.0), ("view_deg", 90.0), ("view_deg", "0"),
                                          ("cone_deg", NAN), ("cone_deg", -5.0), ("cone_deg", None)])  # fmt: skip
def test_invalid_view_raises_value_error_naming_it(option, value):
    for fn in (lambda **k: radiance(STACK, [1.0], **k), lambda **k: radiance_peak(STACK, **k)):
        with pytest.raises(ValueError) as info:
            fn(**{option: value})
        assert option in str(info.value)


@pytest.mark.parametrize("fraction", [NAN, 0.0, 1.0, -0.5, 2.0, "0.5", None, [0.5], True])
def test_invalid_energy_fraction_raises_value_error_naming_it(fraction):
    for fn in (energy_radius, choose_r_max):
        with pytest.raises(ValueError) as info:
            fn(STACK, fraction)
        assert "fraction" in str(info.value), f"{fn.__name__}: the message does not name 'fraction': {info.value}"


@pytest.mark.parametrize("fn", [total_reflectance, total_transmittance, energy_radius, grid_profiles, radiance_peak],
                         ids=lambda f: f.__name__)  # fmt: skip
@pytest.mark.parametrize("stack", [None, "marble", 1.0, [STACK.layers[0]], {"layers": []}], ids=repr)
def test_not_a_stack_raises_value_error_naming_stack(fn, stack):
    with pytest.raises(ValueError) as info:
        fn(stack)
    assert "stack" in str(info.value)


# -- mutated JSON files ---------------------------------------------------------------------------
WEIRD = [None, True, False, 0, -1, 1e308, -1e308, 10**400, -(10**400), NAN, INF, -INF, 1e-320, "", "x", "nan",
         [], {}, [[1, 2], [3]], [NAN, NAN, NAN], [None, None, None], [[[1]]], {"a": [1, {"b": None}]}]  # fmt: skip


def _paths(doc, prefix=()):
    """Every path (a tuple of keys / indices) to a node of a JSON document, the root excluded."""
    out = []
    if isinstance(doc, dict):
        items = doc.items()
    elif isinstance(doc, list):
        items = enumerate(doc)
    else:
        return out
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(_paths(v, prefix + (k,)))
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _name(path) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path) or "<root>"


def _short(v) -> str:
    text = json.dumps(v, allow_nan=True) if not isinstance(v, int) or abs(v) < 10**20 else f"10**{len(str(abs(v))) - 1}"
    return text if len(text) < 80 else text[:77] + "..."


class Mutated:
    """A mutated document; its repr is the list of mutations (what hypothesis prints for a failing example)."""

    def __init__(self, doc, log):
        self.doc, self.log = doc, log

    def __repr__(self):
        return "Mutated(" + "; ".join(self.log) + ")"


@st.composite
def mutated(draw, base: dict):
    """(document, log): the document with 1-4 random mutations (delete, replace by an odd value, change type,
    nest, scale, negate, add a key, empty, duplicate) and the list of what was done, for failure messages."""
    doc = copy.deepcopy(base)
    log = []
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)
        if not paths:
            break
        # first a depth, then a node at that depth: top-level fields as likely as array elements
        depth = draw(st.sampled_from(sorted({len(p) for p in paths})))
        path = draw(st.sampled_from([p for p in paths if len(p) == depth]))
        parent, key = _get(doc, path[:-1]), path[-1]
        old = parent[key]
        number = isinstance(old, (int, float)) and not isinstance(old, bool)
        op = draw(st.sampled_from(["delete", "weird", "type", "nest", "scale", "negate", "add_key", "empty", "dup",
                                   "bigint"]))  # fmt: skip
        if op == "delete":
            del parent[key]
            log.append(f"delete {_name(path)}")
            continue
        if op == "weird" or (op == "scale" and not number):
            new = copy.deepcopy(draw(st.sampled_from(WEIRD)))
        elif op == "type":
            if number:
                new = draw(st.sampled_from([str(old), [old], {"value": old}, bool(old)]))
            elif isinstance(old, str):
                new = draw(st.sampled_from([[old], {old: old}, 1.0, len(old)]))
            elif isinstance(old, list):
                new = draw(st.sampled_from([{str(i): v for i, v in enumerate(old)}, str(old), len(old)]))
            elif isinstance(old, dict):
                new = draw(st.sampled_from([list(old.values()), list(old), str(old), 1]))
            else:
                new = draw(st.sampled_from(["null", 0, [], {}]))
        elif op == "nest":
            new = draw(st.sampled_from([[old], [[old]], {"x": old}, [old, old]]))
        elif op == "scale":
            new = old * draw(st.sampled_from([1e300, -1e300, 1e-300, 0, 10**300]))
        elif op == "negate":
            if number:
                new = -old
            elif isinstance(old, list):
                new = [-x if isinstance(x, (int, float)) and not isinstance(x, bool) else x for x in old]
            else:
                new = -1
        elif op == "add_key":
            target = old if isinstance(old, dict) else parent if isinstance(parent, dict) else None
            if target is None:
                continue
            k = draw(st.sampled_from(["extra", "", "format", "name", "0"]))
            v = copy.deepcopy(draw(st.sampled_from(WEIRD)))  # a copy: later mutations must not edit WEIRD
            target[k] = v
            log.append(f"set {_name((path if target is old else path[:-1]) + (k,))} = {_short(v)}")
            continue
        elif op == "bigint":  # a JSON integer beyond any float (json.loads gives a Python int)
            new = draw(st.sampled_from([10**400, -(10**400), [10**400] * 3]))
        elif op == "empty":
            new = type(old)() if isinstance(old, (list, dict, str)) else 0
        else:  # dup
            new = old + old if isinstance(old, list) else [old] * draw(st.sampled_from([0, 2, 3, 257]))
        parent[key] = new
        log.append(f"{op}: {_name(path)} = {_short(new)}")
    return Mutated(doc, log)


def _write(path, doc):
    path.write_text(json.dumps(doc, allow_nan=True), encoding="utf-8")


MATERIAL = LayerStack(
    (Layer([0.05, 0.08, 0.15], [1.5, 1.8, 2.0], 1.49, 0.3, g=0.2, name="coat"), Layer(0.02, [0.5, 0.6, 0.7], 1.3, math.inf)),
    name="coated",
).to_dict()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("props")


def _read_only_value_error(reader, path, m: Mutated, what: str, *allowed: type[Warning]):
    """Write the mutated document to path, read it; only ValueError may escape, only documented warnings."""
    _write(path, m.doc)
    with Recorder(*allowed) as rec:
        out = _only_value_error(lambda: reader(path), f"{what} after {m!r}")
    rec.check(f"from {what} after {m!r}")
    return out


@_settings(400)
@given(m=mutated(MATERIAL))
def test_mutated_material_file_raises_only_value_error(workdir, m):
    _read_only_value_error(LayerStack.from_json, workdir / "material.json", m, "LayerStack.from_json(path)")
    text = json.dumps(m.doc, allow_nan=True)
    if text.lstrip().startswith("{"):
        with Recorder() as rec:
            _only_value_error(lambda: LayerStack.from_json(text), f"LayerStack.from_json(text) after {m!r}")
        rec.check(f"from LayerStack.from_json(text) after {m!r}")


PLASTIC = LayerStack((Layer([0.05, 0.08, 0.15], [1.5, 1.8, 2.0], 1.49, math.inf, name="plastic"),), name="plastic")


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory):
    """A 64 x 48 px capture with a white reference and a flat field, the scale from pixel_pitch_mm (no board)."""
    app = sy.appearance_diffusion(PLASTIC, r_max_mm=10.0, dr_mm=0.02)
    cfg = sy.SynthConfig(size_px=(64, 48), pitch_mm=0.1, render_board=False, perspective=(0.0, 0.0),
                         spot_offset_px=(2.3, -1.7))  # fmt: skip
    syn = sy.render_capture(app, cfg, seed=1)
    path = sy.write_capture(syn, tmp_path_factory.mktemp("cap") / "cap", fmt=".npy", pitch_only=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AcquireWarning)  # a 6 x 5 mm field cuts the profile: documented
        profile = measure(Capture.from_json(path))
    return path, profile


@pytest.fixture(scope="module")
def capture_doc(small_capture):
    doc = json.loads(small_capture[0].read_text())
    doc.pop("synthetic")  # free-form provenance (any object is accepted): mutations there would be wasted
    return doc


@pytest.fixture(scope="module")
def profile_doc(small_capture):
    return json.loads(small_capture[1].to_json())


def test_the_small_capture_is_valid(small_capture):
    path, profile = small_capture
    assert profile.n_bins >= 3 and np.all(np.isfinite(profile.value))
    assert Capture.from_json(path).pixel_pitch_mm > 0


@_settings(400)
@given(data=st.data())
def test_mutated_capture_file_raises_only_value_error(small_capture, capture_doc, data):
    m = data.draw(mutated(capture_doc))
    _read_only_value_error(Capture.from_json, small_capture[0].parent / "mutated.json", m, "Capture.from_json")


#: numbers a capture's fields may plausibly be set to that its reader may still accept
NUMBERS = [0, 1, -1, 0.5, 1e-300, 1e-12, 1e-6, 1e6, 1e12, 1e300, 89.0, 88.999, 1000.0, 0.25, 255, 65535, 3]


@st.composite
def numeric_mutation(draw, base: dict):
    """Set 1-3 numbers of the capture (not its free-form provenance) to odd but often acceptable values."""
    doc = copy.deepcopy(base)
    doc.pop("synthetic", None)
    numeric = [p for p in _paths(doc)
               if isinstance(_get(doc, p), (int, float)) and not isinstance(_get(doc, p), bool)]  # fmt: skip
    log = []
    extra = {"analysis": ["r_max_mm", "min_bin_px", "max_bin_px", "log_step", "min_coverage"],
             "camera": ["saturation_level", "black_level"], "white": ["power_ratio", "reflectance"]}  # fmt: skip
    targets = numeric + [(k, f) for k, fs in extra.items() for f in fs]
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(targets))
        v = draw(st.one_of(st.sampled_from(NUMBERS), st.lists(st.sampled_from(NUMBERS), min_size=3, max_size=3)))
        node = doc
        for k in path[:-1]:
            node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
        node[path[-1]] = v
        log.append(f"{_name(path)} = {_short(v)}")
    if draw(st.booleans()):
        doc.setdefault("analysis", {})["centre_px"] = draw(st.sampled_from([[0, 0], [63, 47], [63.5, 47.5], [31.5, 23.5],
                                                                           [-0.0, 1e-300]]))  # fmt: skip
        log.append(f".analysis.centre_px = {doc['analysis']['centre_px']}")
    return Mutated(doc, log)


@_settings(100)
@given(data=st.data())
def test_mutated_capture_measured_raises_only_value_error(small_capture, capture_doc, data):
    """Numbers set to odd values that the reader accepts must be measured, or refused with ValueError."""
    m = data.draw(numeric_mutation(capture_doc))
    cap = _read_only_value_error(Capture.from_json, small_capture[0].parent / "mutated_measure.json", m,
                                 "Capture.from_json")  # fmt: skip
    if cap is not None:
        with Recorder(AcquireWarning) as rec:
            prof = _only_value_error(lambda: measure(cap), f"measure after {m!r}")
            if prof is not None:
                assert np.all(np.isfinite(prof.value)) and np.all(prof.stderr >= 0), f"measure after {m!r}"
        rec.check(f"from measure after {m!r}")


@_settings(400)
@given(data=st.data())
def test_mutated_profile_file_raises_only_value_error(workdir, profile_doc, data):
    m = data.draw(mutated(profile_doc))
    _read_only_value_error(RadialProfile.from_json, workdir / "profile.json", m, "RadialProfile.from_json")


@_settings(300)
@given(data=st.data())
def test_mutated_profile_accepted_is_well_typed(workdir, profile_doc, data):
    """What the profile reader accepts is what RadialProfile documents: the scalars are floats (NaN where
    unknown), the counts pixel counts (integers >= 0), the coverage a fraction.  (Exceptions other than
    ValueError are the business of the test above: here such a document counts as refused, so that this
    property is checked independently of that one.)"""
    m = data.draw(mutated(profile_doc))
    path = workdir / "profile_typed.json"
    _write(path, m.doc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            prof = RadialProfile.from_json(path)
        except Exception:  # noqa: BLE001 - refused (see the docstring)
            return
    for name in ("view_angle_deg", "incidence_angle_deg", "pixel_pitch_mm", "scale_rel_stderr"):
        v = getattr(prof, name)
        assert isinstance(v, float), f"RadialProfile.from_json accepted {name} = {v!r} after {m!r}"
    counts = np.asarray(m.doc["count"])
    assert counts.dtype.kind in "iu" and np.all(counts >= 0), f"RadialProfile.from_json accepted count {_short(m.doc['count'])} after {m!r}"
    assert np.all((prof.coverage >= 0) & (prof.coverage <= 1)), f"RadialProfile.from_json accepted coverage {prof.coverage.tolist()} after {m!r}"


#: per-bin values are given as a function of the bin count n
PROFILE_INVALID = [
    ("view_angle_deg", "x"), ("view_angle_deg", {}), ("view_angle_deg", [1.0]), ("incidence_angle_deg", "x"),
    ("pixel_pitch_mm", -1.0), ("pixel_pitch_mm", "x"), ("pixel_pitch_mm", 0.0),
    ("scale_rel_stderr", "a"), ("scale_rel_stderr", -1.0),
    ("count", lambda n: [-5] * n), ("count", lambda n: [1.5] * n),
    ("coverage", lambda n: [5.0] * n), ("coverage", lambda n: [-0.5] * n),
    ("sample_eta", 10**400), ("warnings", "abc"),
]  # fmt: skip


def _pid(case) -> str:
    field, value = case
    return f"{field}={value(3)!r}" if callable(value) else f"{field}={_id(value)}"


@pytest.mark.parametrize("field,value", PROFILE_INVALID, ids=[_pid(c) for c in PROFILE_INVALID])
def test_invalid_profile_fields_raise_value_error_naming_the_field(workdir, profile_doc, field, value):
    """One field of a valid profile file set to an invalid value: ValueError naming it (not accepted, not
    another exception).  ``warnings`` must be a list of strings: a string would be read letter by letter."""
    doc = copy.deepcopy(profile_doc)
    doc[field] = value(len(doc["r_mm"])) if callable(value) else value
    path = workdir / "profile_field.json"
    _write(path, doc)
    try:
        RadialProfile.from_json(path)
    except ValueError as exc:
        assert field in str(exc), f"the message does not name {field!r}: {exc}"
    except Exception as exc:  # noqa: BLE001
        pytest.fail(f"{type(exc).__name__} escaped (only ValueError may): {exc!r}")
    else:
        pytest.fail(f"RadialProfile.from_json accepted {field} = {_short(doc[field])}")


# -- odd images in a capture ----------------------------------------------------------------------
H, W = 48, 64
SHAPES = [(H, W), (H, W, 3), (H, W, 4), (0, 0, 3), (H, W, 1), (H, W, 2), (H, W, 3, 1), (3, H, W), (H + 2, W, 3),
          (4, 4, 3), (8, 8, 3), (H,), ()]  # fmt: skip
DTYPES = [np.bool_, np.int8, np.uint8, np.int16, np.uint16, np.int32, np.int64, np.float16, np.float32, np.float64,
          np.complex64, np.complex128, object, np.dtype("U3"), np.dtype([("r", "f4"), ("g", "f4")])]  # fmt: skip
CONTENTS = ["like", "zeros", "ones", "random", "nan", "inf", "negative", "huge", "max"]


def _image(shape, dtype, content, like: np.ndarray, rng) -> np.ndarray:
    dtype = np.dtype(dtype)
    n = int(np.prod(shape)) if shape else 1
    if content == "like":  # the real picture, resized, in the new dtype
        flat = np.resize(like.astype(np.float64).ravel(), n)
    elif content == "zeros":
        flat = np.zeros(n)
    elif content == "ones":
        flat = np.ones(n)
    elif content == "random":
        flat = rng.uniform(0, 255, n)
    elif content == "nan":
        flat = np.full(n, np.nan)
    elif content == "inf":
        flat = np.full(n, np.inf)
    elif content == "negative":
        flat = -rng.uniform(0, 100, n)
    elif content == "huge":
        flat = np.full(n, 1e300)
    else:
        flat = np.full(n, 1e4)
    if dtype.kind == "V":
        arr = np.zeros(n, dtype)
    elif dtype.kind == "U":
        arr = flat.astype(str).astype(dtype)
    elif dtype.kind in "iub":
        with np.errstate(invalid="ignore", over="ignore"):
            info = np.iinfo(dtype) if dtype.kind != "b" else None
            vals = np.nan_to_num(flat, nan=0, posinf=1e30, neginf=-1e30)
            arr = (vals != 0) if info is None else np.clip(vals, info.min, info.max).astype(dtype)
    elif dtype.kind == "O":
        arr = flat.astype(object)
    else:
        with np.errstate(over="ignore"):
            arr = flat.astype(dtype)
    return arr.reshape(shape)


@_settings(150)
@given(
    which=st.sampled_from(["sample.npy", "white.npy", "flat.npy"]),
    # half the draws readable (RGB(A), float or 8/16-bit), so that the pipeline behind the reader is reached too
    shape=st.one_of(st.sampled_from([(H, W, 3), (H, W, 4)]), st.sampled_from(SHAPES)),
    dtype=st.one_of(st.sampled_from([np.float16, np.float32, np.float64, np.uint8, np.uint16]), st.sampled_from(DTYPES)),
    content=st.sampled_from(CONTENTS),
    seed=st.integers(0, 2**16),
)
def test_odd_images_through_the_pipeline_raise_only_value_error(small_capture, workdir, which, shape, dtype, content,
                                                                seed):  # fmt: skip
    src = small_capture[0].parent
    dst = workdir / "odd"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    like = np.load(src / which)
    arr = _image(shape, dtype, content, like, np.random.default_rng(seed))
    np.save(dst / which, arr, allow_pickle=True)
    what = f"{which} = {arr.dtype} array of shape {arr.shape} ({content})"
    with Recorder(AcquireWarning) as rec:
        cap = _only_value_error(lambda: Capture.from_json(dst / "capture.json"), f"Capture.from_json with {what}")
        if cap is not None:
            _only_value_error(lambda: measure(cap), f"measure with {what}")
    rec.check(f"measuring with {what}")
