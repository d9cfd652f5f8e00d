import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

import cpfw
from cpfw.errors import ParameterError


def test_exact_transition_by_van_loan_matches_quadrature():
    A = np.array([[-0.3, 1.0], [-1.0, -0.2]])
    B = np.array([[0.5, 0.0], [0.2, 0.3]])
    m = cpfw.make_model("linear_gaussian", A=A, B=B)
    F, Q = m.transition(0.0, 0.7)
    np.testing.assert_allclose(F, expm(0.7 * A), rtol=1e-12)
    Qref, _ = quad_vec(lambda s: expm(A * s) @ B @ B.T @ expm(A * s).T, 0.0, 0.7, epsabs=1e-13)
    np.testing.assert_allclose(Q, Qref, rtol=1e-9, atol=1e-12)


def test_irregular_times():
    m = cpfw.make_model("linear_gaussian", times=[0.0, 0.1, 0.35, 1.0], h=0.1)
    assert m.n_obs == 3
    assert [m.n_steps(a, b) for a, b in zip(m.times[:-1], m.times[1:], strict=True)] == [1, 3, 7]


@pytest.mark.parametrize(
    "params, name",
    [
        ({"A": np.eye(2), "B": np.eye(3)}, "B"),
        ({"H": np.eye(3)}, "H"),
        ({"R": [[-1.0]]}, "R"),
        ({"R": [[1.0, 0.0], [0.0, 1.0]]}, "R"),
        ({"P0": [[1.0, 2.0], [2.0, 1.0]]}, "P0"),
        ({"P0": np.eye(3)}, "P0"),
        ({"m0": [0.0]}, "m0"),
        ({"h": 0}, "h"),
        ({"times": [0.0, 1.0, 1.0]}, "times"),
        ({"A": [[1.0, 2.0]]}, "A"),
    ],
)
def test_bad_input_names_the_parameter(params, name):
    with pytest.raises(ParameterError) as err:
        cpfw.make_model("linear_gaussian", **params)
    assert err.value.parameter == name
