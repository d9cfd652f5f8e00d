"""The user drift inlined into the fused kernels (issue 23, item 4, round 5): which drifts are
inlined, one kernel per drift and d_x, and the fallback to the called drift when the inlined form
does not compile. The fused kernels' numbers (the generic kernel's, bit for bit, with the drift
inlined) are tested in test_user_sde_fused.py and test_user_sde_barrier.py."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from cpfw_plugins.models import _user_sde_numba as un
from numba.core.errors import NumbaError
from user_drifts import l96_ring as ring


def test_a_plain_njit_drift_is_inlined_with_its_python_function():
    for fn in (numba.njit(ring), numba.njit(cache=False)(ring), numba.njit(nogil=True)(ring)):
        got = un.inlined_drift(fn)
        assert got is not None and got is not fn and got.py_func is ring
        assert got.targetoptions["inline"] == "always"


@pytest.mark.parametrize(
    "options",
    [{"fastmath": True}, {"parallel": True}, {"error_model": "numpy"}, {"boundscheck": True}],
)
def test_a_drift_with_options_inlining_would_drop_is_called(options):
    assert un.inlined_drift(numba.njit(**options)(ring)) is None
    assert un.inlined_drift(ring) is None  # not jitted: no inlined form


def test_one_kernel_per_drift_and_state_dimension():
    fn = numba.njit(ring)
    assert un.user_em_kernel(fn, 5) is un.user_em_kernel(fn, 5)
    assert un.user_em_kernel(fn, 5) is not un.user_em_kernel(fn, 6)
    assert un.user_em_kernel(fn, 5, serial=True) is not un.user_em_kernel(fn, 5)
    assert un.user_barrier_kernels(fn, 5) is un.user_barrier_kernels(fn, 5)
    assert un.user_barrier_kernels(fn, 5) is not un.user_barrier_kernels(fn, 6)


def _build(drift):
    """A small kernel over rows, as the fused kernels call a drift: x += h drift(x, t)."""

    @numba.njit
    def step(x, h):
        x += h * drift(x, 0.0)

    return (step,)


def test_a_drift_whose_inlined_form_does_not_compile_is_called(monkeypatch):
    fn = numba.njit(ring)
    broken = numba.njit(inline="always")(lambda x, t: x + "not a number")
    monkeypatch.setattr(un, "inlined_drift", lambda drift: broken)
    with pytest.raises(NumbaError):  # the inlined form alone does not compile
        _build(broken)[0](np.ones((2, 4)), 0.1)
    kernels = un.InlineOrCall(fn, _build)
    x = np.random.default_rng(0).standard_normal((3, 7))
    a, b = x.copy(), x.copy()
    kernels.kernel(0)(a, 0.1)  # falls back to the called drift
    _build(fn)[0](b, 0.1)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, x + 0.1 * ring(x, 0.0))


def test_the_inlined_drift_gives_the_called_drifts_bits():
    fn = numba.njit(ring)
    x = np.random.default_rng(1).standard_normal((5, 9))
    a, b = x.copy(), x.copy()
    un.InlineOrCall(fn, _build).kernel(0)(a, 0.1)
    _build(fn)[0](b, 0.1)
    np.testing.assert_array_equal(a, b)
