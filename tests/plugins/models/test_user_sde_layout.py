"""The user mixed barrier kernel's layout helpers (issue 23, item 4, round 4): transpositions
between particle-minor and row-major states, and D^T R summed column by column in the order of
the scatter over rows."""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.models._user_sde_numba import (
    _column_entries,
    _minor_from_rows,
    _rows_from_minor,
)


@pytest.mark.parametrize("n", [1, 7, 8, 13, 64])
@pytest.mark.parametrize("d", [1, 5, 40])
def test_the_transpositions_are_exact_for_any_block(n, d):
    XT = np.random.default_rng(n * 100 + d).standard_normal((d, n))
    X = np.full((n, d), np.nan)
    _rows_from_minor(XT, X)
    np.testing.assert_array_equal(X, XT.T)
    back = np.full((d, n), np.nan)
    _minor_from_rows(X, back)
    np.testing.assert_array_equal(back, XT)


def test_column_entries_list_each_columns_rows_in_order():
    col = np.array([3, 0, 3, 5, 3, 0], dtype=np.int64)  # columns 0 and 3 repeated, 1, 2, 4 empty
    ptr, order = _column_entries(col, 6)
    for m in range(6):
        np.testing.assert_array_equal(order[ptr[m] : ptr[m + 1]], np.flatnonzero(col == m))
    assert ptr[-1] == col.size


def test_d_transpose_r_by_columns_is_the_scatters_sum_bit_for_bit():
    """Summed column by column through ``_column_entries`` as the kernel does, D^T R equals the
    scatter over o in order o, on values where the order of the sum changes the rounding."""
    rng = np.random.default_rng(3)
    d, d_o, n = 7, 12, 5
    col = rng.integers(0, d, size=d_o).astype(np.int64)
    dval = rng.standard_normal(d_o) * 10.0 ** rng.integers(-8, 8, size=d_o)
    R = rng.standard_normal((d_o, n)) * 10.0 ** rng.integers(-8, 8, size=(d_o, 1))
    base = rng.standard_normal((d, n)).astype(np.float32)
    scatter = base.astype(np.float64)
    for o in range(d_o):
        scatter[col[o]] += dval[o] * R[o]
    ptr, order = _column_entries(col, d)
    by_column = base.astype(np.float64)
    for m in range(d):
        for e in range(ptr[m], ptr[m + 1]):
            by_column[m] += dval[order[e]] * R[order[e]]
    np.testing.assert_array_equal(by_column, scatter)
    reversed_sum = base.astype(np.float64)
    for o in reversed(range(d_o)):
        reversed_sum[col[o]] += dval[o] * R[o]
    assert np.any(reversed_sum != scatter)  # the order matters on these values
