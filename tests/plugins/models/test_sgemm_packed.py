"""The float32 product with a packed fixed factor (``_sgemm_packed``) of the mixed barrier kernels.

Against the exact (float64) product within the sequential float32 bound, for shapes that take
every path of the driver: rows not a multiple of the block, K across several K blocks and row
chunks, the last panel of 1, 2 or 3 vectors (masked), a narrow last panel of 1 to 4 columns
computed with the last full panel (``NARROW``), a packed A above ``AHEAD_BYTES`` (the calls that
prefetch the next A block), a panel-free N < 16, K = 1 and K = 0.
Each entry must be one chain of fused multiply-adds over k in order: checked against the chain
computed in float64 (a product of two float32 is exact in float64), and through its
consequence, that a column of C depends only on its own column of B.
"""

from __future__ import annotations

import numpy as np
import pytest
from cpfw_plugins.models import _sgemm_packed as sg

pytestmark = pytest.mark.skipif(not sg.AVAILABLE, reason="the micro-kernel needs AVX-512")

EPS32 = 2.0**-24

SHAPES = [
    (240, 400, 100),  # d_x = 400's E X^T: 30 blocks (two row chunks), 7 K blocks, narrow tail 4
    (400, 240, 100),  # its E^T R^T
    (19, 130, 47),  # 3 blocks, rows padded; a 3-vector tail of 15 lanes
    (13, 65, 33),  # 2-vector tail of one lane
    (7, 5, 3),  # no full panel, N < 16
    (9, 1, 50),  # K = 1, a narrow tail of 2 columns
    (21, 70, 49),  # a narrow tail of 1 column, rows padded, two K blocks
    (30, 130, 99),  # a narrow tail of 3 columns after two full panels
    (300, 64, 96),  # 38 blocks (three chunks), exactly one K block, two full panels
    (520, 520, 100),  # A of 1.08 MB, above AHEAD_BYTES: the prefetching calls, a narrow tail
]


def _chain(A, B):
    """C[o, i] = fma(A[o, K-1], B[K-1, i], ... fma(A[o, 0], B[0, i], 0)) in float32, in order k.

    The product is exact in float64 and the sum is rounded once there, then to float32: the
    float32 fma's result unless the two roundings differ (a tie-breaking case of probability
    about 2^-29 a step, absent from these fixed data)."""
    acc = np.zeros((A.shape[0], B.shape[1]), dtype=np.float32)
    A64, B64 = A.astype(np.float64), B.astype(np.float64)
    for k in range(A.shape[1]):
        acc = (A64[:, k : k + 1] * B64[k] + acc.astype(np.float64)).astype(np.float32)
    return acc


@pytest.mark.parametrize("shape", SHAPES)
def test_packed_product_is_the_ordered_float32_chain(shape):
    m, k, n = shape
    rng = np.random.default_rng(m * 1000 + k + n)
    A = rng.standard_normal((m, k)).astype(np.float32)
    B = rng.standard_normal((k, n)).astype(np.float32)
    Ap = sg.pack_rows(A)
    assert Ap.shape == (-(-m // sg.MR), k, sg.MR) and sg.padded_rows(m) == Ap.shape[0] * sg.MR
    C = np.full((sg.padded_rows(m), n), np.nan, dtype=np.float32)
    sg.gemm_packed(Ap, B, C)
    exact = A.astype(np.float64) @ B.astype(np.float64)
    bound = (k + 1) * EPS32 * (np.abs(A).astype(np.float64) @ np.abs(B))
    assert np.all(np.abs(C[:m] - exact) <= bound)
    assert np.all(C[m:] == 0.0)  # the padded rows of A are zero
    np.testing.assert_array_equal(C[:m], _chain(A, B))
    cols = [0, n - 1, n // 2]  # a column's value does not depend on the other columns
    C2 = np.empty((sg.padded_rows(m), len(cols)), dtype=np.float32)
    sg.gemm_packed(Ap, np.ascontiguousarray(B[:, cols]), C2)
    np.testing.assert_array_equal(C2, C[:, cols])


def test_the_narrow_tails_take_the_fused_panel():
    """The shapes above with a last panel of 1 to 4 columns after a full one are the ones that
    the driver computes with the last full panel (so the chain test covers that path)."""
    tails = {n % (16 * sg.NV) for _, _, n in SHAPES if n >= 16 * sg.NV}
    assert {1, 2, 3, 4} <= tails and sg.NARROW == 4
    assert max(-(-m // sg.MR) * sg.MR * k * 4 for m, k, _ in SHAPES) > sg.AHEAD_BYTES


def test_empty_inner_dimension_gives_zeros():
    Ap = sg.pack_rows(np.zeros((10, 0), dtype=np.float32))
    C = np.full((16, 5), np.nan, dtype=np.float32)
    sg.gemm_packed(Ap, np.zeros((0, 5), dtype=np.float32), C)
    assert np.all(C == 0.0)


def test_mismatched_or_strided_operands_raise():
    A = np.ones((16, 8), dtype=np.float32)
    Ap = sg.pack_rows(A)
    B = np.ones((8, 20), dtype=np.float32)
    with pytest.raises(ValueError, match="shapes"):
        sg.gemm_packed(Ap, B, np.empty((8, 20), dtype=np.float32))  # C has too few rows
    with pytest.raises(ValueError, match="shapes"):
        sg.gemm_packed(Ap, np.ones((9, 20), dtype=np.float32), np.empty((16, 20), np.float32))
    with pytest.raises(ValueError, match="contiguous"):
        wide = np.ones((8, 40), dtype=np.float32)
        sg.gemm_packed(Ap, wide[:, ::2], np.empty((16, 20), dtype=np.float32))
