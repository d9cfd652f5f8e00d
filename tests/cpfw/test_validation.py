"""Bad input to the Python API raises ParameterError naming the parameter, before any work."""

import numpy as np
import pytest
import xarray as xr

import cpfw
from cpfw.errors import ParameterError
from cpfw.validation import (
    STD_MAX,
    STD_MIN,
    as_float_array,
    check_float,
    check_int,
    check_matrix,
    check_model,
    check_plugin_name,
    check_positive,
    check_states,
    check_std,
    check_vector,
    check_window,
)

L96 = dict(d_x=8, n_obs=3, spinup=0.5)


@pytest.fixture(scope="module")
def model():
    return cpfw.make_model("lorenz96", **L96)


@pytest.fixture(scope="module")
def data(model):
    return cpfw.simulate(model, rng=1)


def raises_naming(parameter, fn, *args, **kwargs):
    with pytest.raises(ParameterError) as info:
        fn(*args, **kwargs)
    assert info.value.parameter == parameter, str(info.value)
    assert str(info.value).startswith(f"{parameter}: ")
    return info.value


# -- the helpers -------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [None, "1.5", True, np.bool_(False), 1j, float("nan"), [1.0]])
def test_check_float_refuses_non_numbers(bad):
    raises_naming("a", check_float, "a", bad)


def test_check_float_accepts_real_numbers():
    assert check_float("a", 2) == 2.0 and check_float("a", np.float32(0.5)) == 0.5
    assert check_float("a", np.array(3.0)) == 3.0
    assert check_float("a", float("inf"), finite=False) == float("inf")
    raises_naming("a", check_float, "a", float("inf"))
    raises_naming("a", check_float, "a", 10**400)


def test_check_std_bounds_its_square():
    assert check_std("s", 1e-150) == 1e-150 and check_std("s", 1e150) == 1e150
    assert np.isfinite(STD_MAX**2) and STD_MIN**2 >= np.finfo(float).tiny
    assert np.isfinite(1.0 / STD_MIN**2)
    for bad in (1e-300, 1e200, 0.0, -1.0):
        raises_naming("s", check_std, "s", bad)
    assert check_std("s", 0.0, allow_zero=True) == 0.0


@pytest.mark.parametrize(
    "bad,needle",
    [
        ([["a", 1], [0, 1]], "strings"),
        ([[1, 2], [3]], "rectangular"),
        ([[True, False]], "booleans"),
        ([[1 + 2j]], "complex"),
        (None, "real numbers"),
        ("abc", "real numbers"),
        ([[np.nan, 1.0]], "finite"),
        ([[1.0, np.inf]], "finite"),
        (np.zeros((0, 2)), "at least one row"),
        (np.zeros((2, 0)), "at least one row"),
        (np.zeros((2, 2, 2)), "2-D"),
    ],
)
def test_check_matrix_refuses(bad, needle):
    err = raises_naming("H", check_matrix, "H", bad, (None, None))
    assert needle in str(err)


def test_as_float_array_lets_missing_values_through_when_asked():
    a = as_float_array("zs", [[np.nan, 1.0]], finite=False)
    assert a.dtype == np.float64 and np.isnan(a[0, 0])
    raises_naming("zs", as_float_array, "zs", [[1j]], finite=False)


def test_check_vector_and_int():
    raises_naming("m0", check_vector, "m0", [])
    raises_naming("m0", check_vector, "m0", [1, 2], 3)
    assert check_int("N", 8.0) == 8
    for bad in (True, 8.5, "8", None, float("inf")):
        raises_naming("N", check_int, "N", bad)
    raises_naming("N", check_int, "N", 0, minimum=1)
    raises_naming("p", check_positive, "p", -0.0)


def test_check_states_and_window(model):
    x = np.zeros((3, 8))
    assert check_states("x", x, 8) is x  # no copy on the hot path
    assert check_states("x", np.zeros((0, 8)), 8).shape == (0, 8)
    raises_naming("x", check_states, "x", np.zeros((3, 5)), 8)
    raises_naming("x", check_states, "x", np.zeros(8), 8)
    raises_naming("x", check_states, "x", np.zeros((3, 8), dtype=complex), 8)
    assert check_window(0, 0.1) == (0.0, 0.1) and check_window(0.1, 0.1) == (0.1, 0.1)
    raises_naming("t1", check_window, 0.1, 0.0)
    raises_naming("t0", check_window, np.nan, 0.0)


def test_check_model_and_plugin_name(model):
    assert check_model("model", model) is model
    err = raises_naming("model", check_model, "model", "lorenz96")
    assert "make_model" in str(err)
    assert check_plugin_name("scheme", "rk4", "schemes") == "rk4"
    err = raises_naming("scheme", check_plugin_name, "scheme", "rk5", "schemes")
    assert "euler_maruyama" in str(err)


# -- the API -------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [None, "lorenz96", 3, np.zeros(3)])
def test_a_non_model_is_named_before_any_work(bad):
    raises_naming("model", cpfw.make_filter, "bootstrap", bad, N=5)
    raises_naming("model", cpfw.make_filter, "enkf", bad, N=5)
    raises_naming("model", cpfw.simulate, bad, rng=1)
    raises_naming("model", cpfw.make_kernel, "euler_maruyama", bad)


def test_observations_are_checked(model, data):
    f = lambda: cpfw.make_filter("bootstrap", model, N=5, rng=0)  # noqa: E731
    raises_naming("zs", f().batch_filter, data[["truth"]])
    y = data["y"].values[1:]
    raises_naming("zs", f().batch_filter, y * (1 + 1j))
    raises_naming("zs", f().batch_filter, y.astype(str))
    raises_naming("zs", f().batch_filter, [list(r) for r in y[:-1]] + [[1.0]])
    raises_naming("zs", f().batch_filter, y[:, :2])
    raises_naming("z", f().update, np.full(model.d_y, 1j))
    out = f().batch_filter(data)  # a whole Dataset with y is accepted
    assert out["mean"].shape == (3, 8)


@pytest.mark.parametrize(
    "name,params,parameter",
    [
        ("lorenz96", dict(F="x"), "F"),
        ("lorenz96", dict(sigma_y="1"), "sigma_y"),
        ("lorenz96", dict(sigma_y=True), "sigma_y"),
        ("lorenz96", dict(sigma_y=1e-300), "sigma_y"),
        ("lorenz96", dict(sigma_y=1e200), "sigma_y"),
        ("lorenz96", dict(sigma_x=1e200), "sigma_x"),
        ("lorenz96", dict(dt_obs=1e300), "dt_obs"),
        ("lorenz96", dict(dt_obs=1e307, n_obs=100), "dt_obs"),
        ("lorenz96", dict(times=[0.0, 1e300]), "times"),
        ("lorenz96", dict(spinup=1e300), "spinup"),
        ("lorenz96", dict(d_x=0), "d_x"),
        ("lorenz96", dict(n_obs=True), "n_obs"),
        ("lorenz96", dict(observed=[[0, 1], [2]]), "observed"),
        ("lorenz96", dict(scheme="eulr"), "scheme"),
        ("lorenz96", dict(scheme=None), "scheme"),
        ("lorenz96", dict(rng=-1), "rng"),
        ("linear_gaussian", dict(A=[["a", 1], [0, 1]]), "A"),
        ("linear_gaussian", dict(A=[[1, 2], [0]]), "A"),
        ("linear_gaussian", dict(A=np.zeros((0, 0))), "A"),
        ("linear_gaussian", dict(H=np.zeros((0, 2))), "H"),
        ("linear_gaussian", dict(m0=["a", 1]), "m0"),
        ("linear_gaussian", dict(R=[[1j]]), "R"),
        ("linear_gaussian", dict(scheme="eulr"), "scheme"),
        ("linear_gaussian", dict(h=False), "h"),
    ],
)
def test_model_parameters_are_named(name, params, parameter):
    base = dict(L96) if name == "lorenz96" else {"n_obs": 3}
    raises_naming(parameter, cpfw.make_model, name, **{**base, **params})


@pytest.mark.parametrize(
    "name,params,parameter",
    [
        ("bootstrap", dict(rng=-1), "rng"),
        ("bootstrap", dict(N="10"), "N"),
        ("bootstrap", dict(resampler="sytematic"), "resampler"),
        ("bootstrap", dict(kernel="rk5"), "kernel"),
        ("bootstrap", dict(constraint="barier"), "constraint"),
        ("bootstrap", dict(ess_threshold=True), "ess_threshold"),
        ("constrained", dict(muu=3), "muu"),
        ("constrained", dict(mu="big"), "mu"),
        ("enkf", dict(constraint="truncate_likelihood"), "constraint"),
        ("etkf", dict(constraint=cpfw.make_constraint("barrier", as_proposal=True)), "constraint"),
        ("enkf", dict(infl=True), "infl"),
    ],
)
def test_filter_parameters_are_named(model, name, params, parameter):
    raises_naming(parameter, cpfw.make_filter, name, model, **{"N": 5, **params})


def test_ensemble_filters_keep_constraints_on_the_dynamics(model):
    f = cpfw.make_filter("enkf", model, N=5, constraint="barrier")
    assert f.constraint.name == "barrier"


SCHEMES = sorted(e.name for e in cpfw.plugins()["schemes"])


@pytest.mark.parametrize("kernel", SCHEMES)
def test_kernels_check_shape_and_window(model, kernel):
    """Every registered scheme that integrates the model checks x and the window (the class)."""
    rng = np.random.default_rng(0)
    try:
        k = cpfw.make_kernel(kernel, model)
    except cpfw.ParameterError as exc:  # a scheme for another class of model (exact_linear)
        assert exc.parameter in ("scheme", "model"), exc
        assert kernel == "exact_linear"
        return
    raises_naming("x", k.propagate, np.zeros((3, 5)), 0.0, 0.1, rng)
    raises_naming("x", k.propagate, [["a"] * 8], 0.0, 0.1, rng)
    raises_naming("t1", k.propagate, np.zeros((3, 8)), 0.1, 0.0, rng)
    assert k.propagate(np.zeros((3, 8)), 0.0, 0.1, rng).shape == (3, 8)


def test_fused_kernels_check_shape_and_window(model):
    rng = np.random.default_rng(0)
    k = model.fused_kernel("euler_maruyama")
    raises_naming("x", k.propagate, np.zeros((3, 5)), 0.0, 0.1, rng)
    raises_naming("t1", k.propagate, np.zeros((3, 8)), 0.1, 0.0, rng)
    kw = dict(H=model.H, w=np.ones(model.d_y), c_start=np.zeros(model.d_y))
    kw.update(c_end=np.zeros(model.d_y), mu=1.0, k=1.0, p=1.0)
    raises_naming("x", k.propagate_barrier, np.zeros((3, 5)), 0.0, 0.1, rng, **kw)


def test_exact_linear_kernel_checks_shape():
    m = cpfw.make_model("linear_gaussian", n_obs=3)
    k = cpfw.make_kernel("exact_linear", m)
    raises_naming("x", k.propagate, np.zeros((3, 5)), 0.0, 0.1, np.random.default_rng(0))


def test_a_dataarray_of_strings_is_named(model):
    y = xr.DataArray(
        np.full((4, model.d_y), "a"), dims=("time", "obs"), coords={"time": model.times}
    )
    f = cpfw.make_filter("bootstrap", model, N=5, rng=0)
    raises_naming("zs", f.batch_filter, y)


def test_symmetry_check_is_allclose():
    """check_spd's symmetry test accepts and refuses exactly what np.allclose(a, a.T, rtol=1e-10,
    atol=1e-12) does, including perturbations on either side of the tolerance."""
    from cpfw.validation import check_spd

    rng = np.random.default_rng(0)
    for scale in (1e-14, 1e-12, 1e-11, 1e-10, 1e-9):
        for _ in range(20):
            b = rng.standard_normal((4, 4))
            a = b @ b.T + 4 * np.eye(4)
            a[0, 1] += scale * rng.standard_normal() * (1 + abs(a[0, 1]))
            want = np.allclose(a, a.T, rtol=1e-10, atol=1e-12)
            try:
                check_spd("P", a)
                got = True
            except cpfw.ParameterError as exc:
                assert "symmetric" in str(exc)
                got = False
            assert got == want, (scale, a[0, 1] - a[1, 0])


def test_check_float_fast_path_keeps_the_answers_and_messages():
    """A float or numpy float64 (the fast path, issue 23 round 6) gives the float, or the same
    ParameterError as before: NaN always refused, +-inf only when finite."""
    for kind in (float, np.float64):
        assert type(check_float("a", kind(0.25))) is float and check_float("a", kind(-3.0)) == -3.0
        for value, finite in ((np.nan, True), (np.nan, False), (np.inf, True), (-np.inf, True)):
            with pytest.raises(ParameterError, match=r"^a: must be a finite number, got "):
                check_float("a", kind(value), finite=finite)
        assert check_float("a", kind(-np.inf), finite=False) == -np.inf
