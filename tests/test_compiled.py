"""The compiled-and-cached CasADi path agrees with CasADi's VM."""

import casadi as ca
import numpy as np
import pytest

from dtrepro import compiled


def _example_function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    y = ca.vertcat(ca.sin(x[0]) * p[0], ca.exp(-(x[1] ** 2)) + p[1], ca.fmin(x[2], p[0]))
    return ca.Function("example_fn", [x, p], [y, ca.dot(x, x)]).map(4)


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
