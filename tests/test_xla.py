"""brdffit's XLA compiler options: used on the CPU where this jaxlib accepts them, never forced."""

import threading
import time

import jax
import numpy as np
import pytest

from brdffit import _xla


@pytest.fixture
def fresh(monkeypatch):
    """``_xla`` deciding its options again (as a new process would)."""
    monkeypatch.setattr(_xla, "_CHOSEN", [])
    return monkeypatch


def test_cpu_options_are_used_on_the_cpu(fresh):
    assert jax.default_backend() == "cpu"
    assert _xla.compiler_options() == _xla.CPU_OPTIONS


def test_defaults_env_turns_them_off(fresh):
    fresh.setenv(_xla.DEFAULTS_ENV, "1")
    assert _xla.compiler_options() is None


def test_an_option_this_jaxlib_does_not_know_falls_back_to_defaults(fresh):
    fresh.setattr(_xla, "CPU_OPTIONS", {"xla_cpu_no_such_option_here": False})
    assert _xla.compiler_options() is None  # not an error: XLA's defaults


def test_lazy_jit_compiles_with_the_options_and_keeps_the_function(fresh):
    def cube(x):
        """x³"""
        return x * x * x

    f = _xla.jit(cube)
    assert f.__name__ == "cube" and f.__doc__ == "x³" and f.__wrapped__ is cube
    x = np.linspace(-2.0, 2.0, 7)
    np.testing.assert_allclose(np.asarray(f(x)), x**3, rtol=1e-15)
    text = f.lower(x).compile().as_text()  # the built jax.jit's attributes pass through
    assert "multiply" in text
    g = _xla.filter_jit(lambda m, x: m["a"] * x)  # equinox: non-arrays static
    assert float(g({"a": 3.0}, 2.0)) == 6.0
    # the options really reach XLA: one it does not know fails the compile
    fresh.setattr(_xla, "_CHOSEN", [{"xla_cpu_no_such_option_here": False}])
    with pytest.raises(Exception, match="xla_cpu_no_such_option_here"):
        _xla.jit(cube)(x)


def test_concurrent_first_calls_build_one_jitted_function():
    # fit_many's worker threads make their first calls at once: one jitted function (one
    # compile) for all of them, not one each.
    made = []

    def slow_make(fun, **kw):
        time.sleep(0.2)  # wide open for a race without the lock
        made.append(object())
        return made[-1]

    lazy = _xla._LazyJit(slow_make, lambda x: x, {})
    start = threading.Barrier(4)
    got = []

    def first_call():
        start.wait()
        got.append(lazy._get())

    threads = [threading.Thread(target=first_call) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(made) == 1 and all(g is made[0] for g in got) and len(got) == 4
