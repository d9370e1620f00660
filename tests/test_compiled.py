"""The compiled-and-cached CasADi path agrees with CasADi's VM."""


import casadi as ca
import numpy as np
import pytest

from dtrepro import compiled


def _example_function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    y = ca.vertcat(ca.sin(x[0]) * p[0], ca.exp(-(x[1] ** 2)) + p[1], ca.fmin(x[2], p[0]))
    return ca.Function("example_fn", [x, p], [y, ca.dot(x, x)], ["x", "p"], ["y", "n2"]).map(4)


def test_compiled_matches_vm_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("DTREPRO_CACHE_DIR", str(tmp_path))
    fn = _example_function()
    fast = compiled.compile_cached(fn)
    if fast is fn:
        pytest.skip("no C compiler on this machine: the VM is used")
    libs = list((tmp_path / "casadi").glob("*.so"))
    assert len(libs) == 1
    rng = np.random.default_rng(1)
    x, p = rng.normal(size=(3, 4)), rng.normal(size=(2, 4))
    for a, b in zip(fn(x, p), fast(x, p), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-14)
    compiled.compile_cached(fn)  # second call loads, never rebuilds
    assert list((tmp_path / "casadi").glob("*.so")) == libs


def test_buffered_function_equals_ordinary_call():
    fn = _example_function()
    buffered = compiled.BufferedFunction(fn)
    rng = np.random.default_rng(2)
    for _ in range(3):  # repeated calls reuse the buffers
        x, p = rng.normal(size=(3, 4)), rng.normal(size=(2, 4))
        y, n2 = buffered(x, p)
        y_ref, n2_ref = fn(x, p)
        np.testing.assert_array_equal(y, np.asarray(y_ref))
        np.testing.assert_array_equal(n2, np.asarray(n2_ref))
    # broadcasting a column over the mapped vehicles
    y, _ = buffered(x, np.array([[0.5], [2.0]]))
    np.testing.assert_array_equal(y, np.asarray(fn(x, np.tile([[0.5], [2.0]], (1, 4)))[0]))
    with pytest.raises(TypeError):
        buffered(x)


def test_compile_switch_off(monkeypatch):
    monkeypatch.setenv("DTREPRO_COMPILE", "0")
    compiled._compiler.cache_clear()
    try:
        fn = _example_function()
        assert compiled.compile_cached(fn) is fn
    finally:
        compiled._compiler.cache_clear()


def test_bound_inputs_are_kept_between_calls():
    fn = _example_function()
    buffered = compiled.BufferedFunction(fn)
    rng = np.random.default_rng(3)
    p = rng.normal(size=(2, 4))
    buffered.bind(1, p)
    for _ in range(2):
        x = rng.normal(size=(3, 4))
        y, _ = buffered(x, None)
        np.testing.assert_array_equal(y, np.asarray(fn(x, p)[0]))


def test_inputs_are_bound_and_given_by_name():
    fn = _example_function()
    buffered = compiled.BufferedFunction(fn)
    rng = np.random.default_rng(4)
    p = rng.normal(size=(2, 4))
    buffered.bind("p", p)
    for _ in range(2):
        x = rng.normal(size=(3, 4))
        y, n2 = buffered(x=x)  # p keeps its bound value
        np.testing.assert_array_equal(y, np.asarray(fn(x, p)[0]))
        np.testing.assert_array_equal(n2, np.asarray(fn(x, p)[1]))
    p2 = rng.normal(size=(2, 4))
    y, _ = buffered(p=p2)  # x keeps the previous call's value
    np.testing.assert_array_equal(y, np.asarray(fn(x, p2)[0]))
    with pytest.raises(KeyError, match="no input 'q'"):
        buffered(q=p)
    with pytest.raises(TypeError):
        buffered(x, p=p)


_BUILDS = []


def _counted_builder(n: int, scale: float) -> ca.Function:
    _BUILDS.append((n, scale))
    x = ca.SX.sym("x", n)
    return ca.Function("counted_fn", [x], [scale * ca.sin(x)])


def test_compiled_build_loads_without_building_the_graph(tmp_path, monkeypatch):
    monkeypatch.setenv("DTREPRO_CACHE_DIR", str(tmp_path))
    if compiled._compiler() is None:
        pytest.skip("no C compiler on this machine: the VM is used")
    _BUILDS.clear()
    first = compiled.compiled_build(_counted_builder, 3, 2.0)
    again = compiled.compiled_build(_counted_builder, 3, 2.0)
    other = compiled.compiled_build(_counted_builder, 3, 0.5)  # other arguments: other library
    assert _BUILDS == [(3, 2.0), (3, 0.5)]  # the second call only loaded the library
    assert len(list((tmp_path / "casadi").glob("counted_fn__*.so"))) == 2
    x = np.array([0.1, -0.4, 2.0])
    for fn, scale in ((first, 2.0), (again, 2.0), (other, 0.5)):
        assert fn.name() == "counted_fn"
        np.testing.assert_allclose(np.asarray(fn(x)).ravel(), scale * np.sin(x), atol=1e-15)


def test_compiled_build_falls_back_to_the_vm(monkeypatch):
    monkeypatch.setenv("DTREPRO_COMPILE", "0")
    compiled._compiler.cache_clear()
    try:
        fn = compiled.compiled_build(_counted_builder, 2, 1.0)
        assert fn.class_name() != "External"
        np.testing.assert_allclose(np.asarray(fn([0.3, 0.2])).ravel(), np.sin([0.3, 0.2]))
    finally:
        compiled._compiler.cache_clear()


def test_source_digest_follows_the_imports(tmp_path):
    source = "from dtrepro import dynamics as dyn, flow\nfrom dtrepro.twin import x\n"
    source += "    import dtrepro.survey\nfrom dtrepro import (\n    control,\n    irl,\n)\n"
    # annotation-only imports do not make the config part of a model's key
    source += "if TYPE_CHECKING:\n    from dtrepro.config import A\n\n"
    source += "    import dtrepro.cli\nx = 1\n"
    (tmp_path / "mod.py").write_text(source)
    assert compiled._imported_modules(tmp_path / "mod.py") == {
        "dynamics", "flow", "twin", "survey", "control", "irl"
    }
    # the simulate step's key covers the model it compiles, not the CLI or the figures
    closure = set(compiled.module_source_files("dtrepro.simulate"))
    assert {"dynamics", "flow", "control", "control.thrust", "simulate"} <= closure
    assert not {"cli", "runner"} & closure
    assert compiled.model_source_digest("dtrepro.simulate") != compiled.model_source_digest(
        "dtrepro.flow"
    )
