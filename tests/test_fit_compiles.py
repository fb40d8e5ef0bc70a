"""Steady state compiles nothing (issue 8): a second fit of data of the same shape reuses
the compiled programs. A program that lost its ``jit`` (it then runs op by op, and every
``while_loop``/``scan`` inside is traced and compiled again on each call) fails here; the
batch program did once, at 40× the time per fit, with every test still green.
"""

import jax
import numpy as np
import pytest

import brdffit
from tests.helpers import cook_torrance_batch

_EVENTS: list[str] = []
_LISTENING = [False]


def _listen(name: str, *_args, **_kwargs) -> None:
    if _LISTENING[0] and name == "/jax/core/compile/backend_compile_duration":
        _EVENTS.append(name)


jax.monitoring.register_event_duration_secs_listener(_listen)


def _compiles(fn) -> int:
    """Backend compilations while ``fn()`` runs (any thread)."""
    _EVENTS.clear()
    _LISTENING[0] = True
    try:
        fn()
    finally:
        _LISTENING[0] = False
    return len(_EVENTS)


@pytest.mark.parametrize("kwargs", [
    {},  # pool of lanes, two worker threads
    {"lanes": 0},  # one fit after another
])
def test_fit_many_compiles_once(kwargs):
    base, vals = cook_torrance_batch(6, seed=5)
    run = lambda: brdffit.fit_many(base, "cook-torrance", values=vals, loss="relative",  # noqa: E731
                                   **kwargs)
    assert _compiles(run) > 0  # the listener sees compilations
    assert _compiles(run) == 0


@pytest.mark.parametrize("subsample", [4096, 64])  # one stage; starts on a subsample
def test_fit_compiles_once(subsample):
    base, vals = cook_torrance_batch(2, seed=6)
    meas = brdffit.Measurement(wi=base.wi, wo=base.wo, values=vals[1])
    run = lambda: brdffit.fit(meas, "cook-torrance", loss="relative", subsample=subsample)  # noqa: E731
    run()
    assert _compiles(run) == 0
    assert np.isfinite(run().cost)
