"""A float32 matrix product with the fixed factor packed once (docs/performance.md#packed-products).

The mixed barrier kernels multiply a fixed matrix A (the E part of H = D + E, or its transpose)
by a varying block B (the particles' states or residuals, particle-minor) twice per Euler step.
A BLAS ``sgemm`` repacks A on every call (OpenBLAS's ``sgemm_itcopy``) and runs its kernels
over K in one pass, so the panel of B it reuses falls out of the L1 cache. Here A is packed once
(:func:`pack_rows`: row blocks of ``MR`` rows, K-major), and :func:`gemm_packed` runs a
register-blocked micro-kernel over it: an ``MR`` x ``16 NV`` block of C held in vector registers,
one broadcast of A and ``NV`` loads of B per step k (B row-major, its columns the vector lanes,
the last panel masked), K in blocks of ``KC`` so that the B panel stays in L1. A last panel of at
most ``NARROW`` columns (N = 100: 48 + 48 + 4) is computed with the last full panel, its 8 rows x
4 columns in two vectors, instead of 8 masked vectors with 4 of 16 lanes each. For an A larger
than ``AHEAD_BYTES`` (d = 1600's, which does not stay in L2) a full panel's call prefetches the A
block of the next call into L1 while it runs (one line every two steps k).

The micro-kernel is written as LLVM vector IR (``<16 x float>`` and ``llvm.fma``) through a numba
intrinsic, so it compiles where numba compiles, cached with the kernel. Every C entry is one
chain of float32 fused multiply-adds over k = 0, 1, ..., K - 1 in order, whatever the block sizes,
the panel or the number of columns (a block of K continues the previous block's chain from its
float32 value in C): particle i's column of C depends only on its own column of B, and its error
is within the sequential float32 bound K eps sum_k |a_k b_k| (plus one rounding per product).

:data:`AVAILABLE` is False where the CPU has no AVX-512 (the 24 accumulators of the micro-kernel
fit AVX-512's 32 vector registers, not AVX2's 16); callers then use BLAS.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from cpfw._jitcache import njit_cached

#: Rows of A in a packed block (broadcast), vectors of 16 columns of B in a panel, the K block
#: and the row blocks of a chunk of C. Measured on the 2-core Intel Xeon kind (AVX-512), float32,
#: N = 100 columns: 8 x 48 with KC = 64 beat 8 x 32, 12 x 32 and 6 x 48 and KC = 32, 96, 128 at
#: d = 400; chunks of 16 blocks (128 rows) keep d = 1600's C in L2 and change nothing at 400.
MR = 8
NV = 3
KC = 64
MC = 16
_W = 16 * NV
#: Widest last panel (N mod 16 NV columns) computed with the last full panel (``narrow`` in
#: :func:`_micro_kernel`) rather than in masked 16-lane vectors: N = 100 leaves 4 columns, which
#: in a masked vector took a fifth of the product's time (d = 400, measured).
NARROW = 4
#: Packed A above this size (bytes) runs the full panels with the next call's A block prefetched:
#: such an A does not stay in the L2 (1 MiB a core here) between calls. Measured, the two products
#: of d = 1600 (6.1 MB each) 0.93x with the prefetch, those of d = 400 (0.38 MB) 1.02x, so not there.
AHEAD_BYTES = 1 << 20

_F32 = ir.FloatType()
_I64 = ir.IntType(64)
_I32 = ir.IntType(32)
_VEC = ir.VectorType(_F32, 16)
_MASK = ir.VectorType(ir.IntType(1), 16)
_VEC4 = ir.VectorType(_F32, 4)
_MASK4 = ir.VectorType(ir.IntType(1), 4)
_IDX8 = ir.VectorType(_I32, 8)
_IDX16 = ir.VectorType(_I32, 16)
_SPREAD = [lane // 4 for lane in range(16)]  # lane 4 c + i takes entry c
_COLMAJOR = [4 * (lane % 4) + lane // 4 for lane in range(16)]  # lane 4 c + i takes 4 i + c


def _host_has_avx512() -> bool:
    from numba.core import config

    if config.CPU_FEATURES:  # numba told to compile for other features than the host's
        return "+avx512f" in config.CPU_FEATURES
    if config.CPU_NAME and config.CPU_NAME not in ("host", "native"):
        return False
    import llvmlite.binding as llvm

    return bool(llvm.get_host_cpu_features().get("avx512f", False))


AVAILABLE = _host_has_avx512()


def _masked_load_store(mod, vec, mask, suffix: str):
    """LLVM's masked load and store of the vector type ``vec`` (lanes chosen by ``mask``), as
    declared in ``mod``; ``suffix`` names the pointer type (``p0`` or ``p0v16f32``)."""
    vptr, name = vec.as_pointer(), f"v{vec.count}f32.{suffix}"
    load = cgutils.get_or_insert_function(
        mod, ir.FunctionType(vec, [vptr, _I32, mask, vec]), f"llvm.masked.load.{name}"
    )
    store = cgutils.get_or_insert_function(
        mod, ir.FunctionType(ir.VoidType(), [vec, vptr, _I32, mask]), f"llvm.masked.store.{name}"
    )
    return load, store


def _micro_kernel(
    nv: int, masked: bool, accumulate: bool, narrow: bool = False, ahead: bool = False
):
    """The intrinsic C[0:MR, 0:16 nv] (=|+=) Ap[0:K, 0:MR]^T B[0:K, 0:16 nv].

    Arguments (all intp): addresses of Ap (K x MR floats, K-major), B and C (row strides ``ldb``
    and ``ldc`` floats), K, ldb, ldc, ``mask``: with ``masked``, the lanes of the last vector
    that exist (bit l for lane l), and ``pf``: with ``ahead``, the A block of the next call,
    prefetched into L1 (a hint only: the results do not depend on it), else unused;
    ``accumulate`` starts from C instead of 0.

    With ``narrow`` (and not ``masked``), the kernel also computes the t <= NARROW columns
    C[0:MR, 16 nv : 16 nv + t] after the panel (``mask``: bit c for column c < t), in two
    vectors whose lane 4 q + c holds row q (q < 4) and column c: per step k, A's 8 entries
    spread four lanes each over them (two permutes), B[k, 16 nv : 16 nv + 4] repeated four
    times, two fused multiply-adds instead of the 8 of a masked 16-lane panel for 4 columns.
    """

    @intrinsic
    def kernel(typingctx, ap, b, c, k, ldb, ldc, mask, pf):
        sig = types.void(*(types.intp,) * 8)

        def codegen(context, builder, signature, args):
            ap_, b_, c_, k_, ldb_, ldc_, mask_, pf_ = args
            # typed-pointer style (float*, <16 x float>*), which llvmlite prints as ``ptr``
            # where LLVM has only opaque pointers: the same IR for old and new numba
            fptr, vptr = _F32.as_pointer(), _VEC.as_pointer()
            suffix = "p0" if str(vptr) == "ptr" else "p0v16f32"
            mod = builder.module
            fma = cgutils.get_or_insert_function(
                mod, ir.FunctionType(_VEC, [_VEC, _VEC, _VEC]), "llvm.fma.v16f32"
            )
            mload, mstore = _masked_load_store(mod, _VEC, _MASK, suffix)
            apf, bf, cf = (builder.inttoptr(v, fptr) for v in (ap_, b_, c_))
            lanes = builder.bitcast(builder.trunc(mask_, ir.IntType(16)), _MASK)
            zero = ir.Constant(_VEC, [0.0] * 16)
            align = ir.Constant(_I32, 4)
            if narrow:
                v4ptr = _VEC4.as_pointer()
                s4 = "p0" if str(vptr) == "ptr" else "p0v4f32"
                mload4, mstore4 = _masked_load_store(mod, _VEC4, _MASK4, s4)
                cols = builder.bitcast(builder.trunc(mask_, ir.IntType(4)), _MASK4)
                zero4 = ir.Constant(_VEC4, [0.0] * 4)
                toff = ir.Constant(_I64, 16 * nv)

                def c_tail(r):
                    off = builder.add(builder.mul(ir.Constant(_I64, r), ldc_), toff)
                    return builder.bitcast(builder.gep(cf, [off]), v4ptr)

                def rows4(q):  # rows 4 q .. 4 q + 3 of C's narrow columns as one vector
                    if not accumulate:
                        return zero
                    r = [builder.call(mload4, [c_tail(4 * q + i), align, cols, zero4])
                         for i in range(4)]  # fmt: skip
                    lo = builder.shuffle_vector(r[0], r[1], ir.Constant(_IDX8, list(range(8))))
                    hi = builder.shuffle_vector(r[2], r[3], ir.Constant(_IDX8, list(range(8))))
                    rowmajor = builder.shuffle_vector(lo, hi, ir.Constant(_IDX16, _COLMAJOR))
                    return rowmajor

            def c_ptr(r, v):
                off = builder.add(
                    builder.mul(ir.Constant(_I64, r), ldc_), ir.Constant(_I64, 16 * v)
                )
                return builder.bitcast(builder.gep(cf, [off]), vptr)

            def load(p, last):
                if masked and last:
                    return builder.call(mload, [p, align, lanes, zero])
                return builder.load(p, align=4)

            init = [
                [load(c_ptr(r, v), v == nv - 1) if accumulate else zero for v in range(nv)]
                for r in range(MR)
            ]
            tinit = [rows4(0), rows4(1)] if narrow else []
            pre = builder.block
            loop = builder.append_basic_block("mk.loop")
            done = builder.append_basic_block("mk.done")
            builder.cbranch(builder.icmp_signed(">", k_, ir.Constant(_I64, 0)), loop, done)
            builder.position_at_end(loop)
            kk = builder.phi(_I64)
            kk.add_incoming(ir.Constant(_I64, 0), pre)
            acc = [[builder.phi(_VEC) for _ in range(nv)] for _ in range(MR)]
            for r in range(MR):
                for v in range(nv):
                    acc[r][v].add_incoming(init[r][v], pre)
            tacc = [builder.phi(_VEC) for _ in tinit]
            for q, phi in enumerate(tacc):
                phi.add_incoming(tinit[q], pre)
            brow = builder.mul(kk, ldb_)
            bv = [
                load(
                    builder.bitcast(
                        builder.gep(bf, [builder.add(brow, ir.Constant(_I64, 16 * v))]), vptr
                    ),
                    v == nv - 1,
                )
                for v in range(nv)
            ]
            arow = builder.mul(kk, ir.Constant(_I64, MR))
            if ahead:
                i8p = ir.IntType(8).as_pointer()
                prefetch = cgutils.get_or_insert_function(
                    mod,
                    ir.FunctionType(ir.VoidType(), [i8p, _I32, _I32, _I32]),
                    "llvm.prefetch.p0" if str(i8p) == "ptr" else "llvm.prefetch.p0i8",
                )
                nxt = builder.gep(builder.inttoptr(pf_, fptr), [arow])  # read, into L1, data
                hint = [ir.Constant(_I32, v) for v in (0, 3, 1)]
                builder.call(prefetch, [builder.bitcast(nxt, i8p), *hint])
            splat = ir.Constant(ir.VectorType(_I32, 16), [0] * 16)
            new = []
            for r in range(MR):
                pa = builder.gep(apf, [builder.add(arow, ir.Constant(_I64, r))])
                a = builder.insert_element(
                    ir.Constant(_VEC, ir.Undefined), builder.load(pa, align=4),
                    ir.Constant(_I32, 0),
                )  # fmt: skip
                a = builder.shuffle_vector(a, ir.Constant(_VEC, ir.Undefined), splat)
                new.append([builder.call(fma, [a, bv[v], acc[r][v]]) for v in range(nv)])
            tnew = []
            if narrow:  # lane 4 c + i: row 4 q + i, column c
                pb4 = builder.bitcast(builder.gep(bf, [builder.add(brow, toff)]), v4ptr)
                b4 = builder.call(mload4, [pb4, align, cols, zero4])
                undef4 = ir.Constant(_VEC4, ir.Undefined)
                b16 = builder.shuffle_vector(b4, undef4, ir.Constant(_IDX16, _SPREAD))
                for q in range(2):
                    pa4 = builder.gep(apf, [builder.add(arow, ir.Constant(_I64, 4 * q))])
                    a4 = builder.load(builder.bitcast(pa4, v4ptr), align=4)
                    a16 = builder.shuffle_vector(a4, undef4, ir.Constant(_IDX16, [0, 1, 2, 3] * 4))
                    tnew.append(builder.call(fma, [a16, b16, tacc[q]]))
            knext = builder.add(kk, ir.Constant(_I64, 1))
            kk.add_incoming(knext, loop)
            for r in range(MR):
                for v in range(nv):
                    acc[r][v].add_incoming(new[r][v], loop)
            for q, phi in enumerate(tacc):
                phi.add_incoming(tnew[q], loop)
            builder.cbranch(builder.icmp_signed("<", knext, k_), loop, done)
            builder.position_at_end(done)
            out = [[builder.phi(_VEC) for _ in range(nv)] for _ in range(MR)]  # phis first
            for r in range(MR):
                for v in range(nv):
                    out[r][v].add_incoming(init[r][v], pre)
                    out[r][v].add_incoming(new[r][v], loop)
            tout = [builder.phi(_VEC) for _ in tinit]
            for q, phi in enumerate(tout):
                phi.add_incoming(tinit[q], pre)
                phi.add_incoming(tnew[q], loop)
            for r in range(MR):
                for v in range(nv):
                    if masked and v == nv - 1:
                        builder.call(mstore, [out[r][v], c_ptr(r, v), align, lanes])
                    else:
                        builder.store(out[r][v], c_ptr(r, v), align=4)
            for q, vec in enumerate(tout):
                for i in range(4):
                    row = builder.shuffle_vector(
                        vec, ir.Constant(_VEC, ir.Undefined),
                        ir.Constant(ir.VectorType(_I32, 4), [4 * c + i for c in range(4)]),
                    )  # fmt: skip
                    builder.call(mstore4, [row, c_tail(4 * q + i), align, cols])
            return context.get_dummy_value()

        return sig, codegen

    return kernel


_full = _micro_kernel(NV, False, False)
_full_acc = _micro_kernel(NV, False, True)
_tail1 = _micro_kernel(1, True, False)
_tail1_acc = _micro_kernel(1, True, True)
_tail2 = _micro_kernel(2, True, False)
_tail2_acc = _micro_kernel(2, True, True)
_tail3 = _micro_kernel(3, True, False)
_tail3_acc = _micro_kernel(3, True, True)
_full_narrow = _micro_kernel(NV, False, False, narrow=True)
_full_narrow_acc = _micro_kernel(NV, False, True, narrow=True)
# the same with the next call's A prefetched, for an A larger than AHEAD_BYTES
_full_ahead = _micro_kernel(NV, False, False, ahead=True)
_full_acc_ahead = _micro_kernel(NV, False, True, ahead=True)
_full_narrow_ahead = _micro_kernel(NV, False, False, narrow=True, ahead=True)
_full_narrow_acc_ahead = _micro_kernel(NV, False, True, narrow=True, ahead=True)


def pack_rows(A: np.ndarray) -> np.ndarray:
    """A (M, K) packed for :func:`gemm_packed`: (ceil(M / MR), K, MR) float32, block b holding
    rows b MR .. b MR + MR - 1 K-major, the rows past M zero."""
    A = np.asarray(A, dtype=np.float32)
    m, k = A.shape
    nb = -(-m // MR)
    Ap = np.zeros((nb * MR, k), dtype=np.float32)
    Ap[:m] = A
    return np.ascontiguousarray(Ap.reshape(nb, MR, k).transpose(0, 2, 1))


def padded_rows(m: int) -> int:
    """Rows of the C that :func:`gemm_packed` writes for an A of ``m`` rows (m rounded up to MR)."""
    return -(-m // MR) * MR


@njit_cached
def _rows_contiguous(a):
    """Rows of ``a`` (2-D float32) adjacent and each contiguous (a size-1 axis's stride is free)."""
    m, n = a.shape
    return (n <= 1 or a.strides[1] == 4) and (m <= 1 or a.strides[0] == 4 * n)


@njit_cached
def gemm_packed(Ap, B, C):
    """C = A B in float32 for A packed by :func:`pack_rows`: Ap (nb, K, MR), B (K, N) and C
    (nb MR, N) C-contiguous float32 (C's rows past A's are written too). Raises on other shapes."""
    nb, K, mr = Ap.shape
    N = B.shape[1]
    if mr != MR or B.shape[0] != K or C.shape[0] != nb * MR or C.shape[1] != N:
        raise ValueError("gemm_packed: shapes do not match")
    if K == 0:
        C[:] = 0.0
        return
    if not (_rows_contiguous(B) and _rows_contiguous(C)):
        raise ValueError("gemm_packed: B and C must be C-contiguous")
    ldb = B.shape[1]
    ldc = C.shape[1]
    a0 = Ap.ctypes.data
    b0 = B.ctypes.data
    c0 = C.ctypes.data
    nfull = N // _W
    rem = N - _W * nfull
    tv = (rem + 15) // 16  # vectors of the last, partial panel
    mask = (1 << (rem - 16 * (tv - 1))) - 1 if rem else 0
    # a last panel of at most NARROW columns goes with the last full one (_micro_kernel, narrow)
    narrow = nfull > 0 and 0 < rem <= NARROW
    panels = nfull + (rem > 0 and not narrow)
    ahead = nb * K * MR * 4 > AHEAD_BYTES
    for first in range(0, nb, MC):  # row chunks: the chunk of C stays in L2
        for k0 in range(0, K, KC):
            kc = min(KC, K - k0)
            for j in range(panels):
                pb = b0 + (k0 * ldb + j * _W) * 4
                last = min(nb, first + MC)
                for blk in range(first, last):
                    pa = a0 + (blk * K + k0) * MR * 4
                    # the next call's A block: the next row block, else the chunk's first one
                    # for the next panel, else for the next K block
                    nxt, knxt = blk + 1, k0
                    if nxt == last:
                        nxt = first
                        if j + 1 == panels and k0 + KC < K:
                            knxt = k0 + KC
                    pf = a0 + (nxt * K + knxt) * MR * 4
                    pc = c0 + (blk * MR * ldc + j * _W) * 4
                    if narrow and j == nfull - 1:
                        if ahead:
                            if k0 == 0:
                                _full_narrow_ahead(pa, pb, pc, kc, ldb, ldc, mask, pf)
                            else:
                                _full_narrow_acc_ahead(pa, pb, pc, kc, ldb, ldc, mask, pf)
                        elif k0 == 0:
                            _full_narrow(pa, pb, pc, kc, ldb, ldc, mask, pf)
                        else:
                            _full_narrow_acc(pa, pb, pc, kc, ldb, ldc, mask, pf)
                    elif j < nfull:
                        if ahead:
                            if k0 == 0:
                                _full_ahead(pa, pb, pc, kc, ldb, ldc, 0, pf)
                            else:
                                _full_acc_ahead(pa, pb, pc, kc, ldb, ldc, 0, pf)
                        elif k0 == 0:
                            _full(pa, pb, pc, kc, ldb, ldc, 0, pf)
                        else:
                            _full_acc(pa, pb, pc, kc, ldb, ldc, 0, pf)
                    elif tv == 1:
                        if k0 == 0:
                            _tail1(pa, pb, pc, kc, ldb, ldc, mask, pf)
                        else:
                            _tail1_acc(pa, pb, pc, kc, ldb, ldc, mask, pf)
                    elif tv == 2:
                        if k0 == 0:
                            _tail2(pa, pb, pc, kc, ldb, ldc, mask, pf)
                        else:
                            _tail2_acc(pa, pb, pc, kc, ldb, ldc, mask, pf)
                    elif k0 == 0:
                        _tail3(pa, pb, pc, kc, ldb, ldc, mask, pf)
                    else:
                        _tail3_acc(pa, pb, pc, kc, ldb, ldc, mask, pf)
