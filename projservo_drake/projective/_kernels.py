"""Compiled kernels (numba) of the control loop's projective math: one per stage.

Each kernel is the numpy / Python-float reference of its public function written as loops, in
the same order of operations where the reference fixes one, so that both agree to rounding and
take the same branches: triangulation of all markers (stereo.triangulate_linear), forward
kinematics and operators at Q (kinematics.forward_and_operators [10], [25]), the partition with
its three mechanisms (partition.partition [14]-[22]), the visibility thresholds (visibility, 4.2),
the fusion of the rotations (lie.fuse_rotations [30]-[32], control.direct.fused_rotation), the
batched point and image Jacobians ([12]-[13]), the generator's prediction gate and the
pseudo-inverse solve of the classical laws, the reconstruction's triangulation of all markers
with its outlier test (stereo.reconstruct_points), and the marker structure's fit
(structure_fit.MarkerStructure.fit: the triangulated Kabsch start, Levenberg-Marquardt with its
6 x 6 solve by partial-pivoting LU as LAPACK's, the outlier rounds). The public functions
dispatch here unless ``PROJSERVO_JIT=0`` (projective/_jit.py) and keep their signatures; their
wrappers turn these plain arrays back into result objects.

Small dense linear algebra is done here rather than through LAPACK: the symmetric eigenproblems
(the partition's 4 x 4 and 6 x 6 Grams, the DLT's normal matrix) by Householder
tridiagonalization and implicit QL, the pseudo-inverse's singular vectors by one-sided Jacobi,
the fused operator's joint coordinates by Householder QR. On these
sizes that is as fast as LAPACK without a Python call per matrix, and it keeps the first compile
short (numba's LAPACK bindings take seconds each to compile).

Written for a short compile: loops over plain indexing and small shared helpers with run-time
sizes, no slice assignment, array arithmetic or sorting (each drags in numba overloads that cost
seconds of compilation). What else the compile time depends on (issue 18, measured): every
subscript costs milliseconds of typing and lowering (sums as loops, entries read once); each
helper is compiled once per distinct argument types, so its call sites pass the same ones (no
constant where another site passes a variable, no counter that starts as the literal 0, which
type inference tries first); helpers have no Python wrapper (``_PY_IN``, ``_NP_IN``); Python's
``max``, ``min``, ``int(bool)``, ``np.full`` are one more overload each (``_pymax``, ``_pymin``,
explicit code instead); and a kernel's LLVM module holds every helper it calls, optimized again
there, so a run-time loop nested in fixed 4 x 4 loops (unrolled 16 times) is put outermost.

Second pass (issue 18, numba 0.68, measured in one cold process): about 1 ms per operation
whatever it is, 2-4 ms per array subscript. Typing a subscript tries the seven overloads of
``operator.getitem`` that do not apply (strings, lists, dicts, ...) twice each before the array
one, and lowering types it once more; each try looks up a cache keyed by the compile flags,
whose hash ignores their values, so flags are compared option by option (a seventh of the
whole compile). Type inference re-runs every statement until no type changes: a counter or flag
that a loop updates and that starts as a Python literal (``0``, ``True``: Literal types) is
widened only in the second run and costs a third, so such variables start from ``_I0``,
``_TRUE``, ... (numpy scalars; every function is typed in two runs). ``np.zeros``, ``** 2``,
``min``/``max``, slices and reshapes are more overloads, each compiled again per set of flags
(the kernels use none); ``np.empty`` takes its dtype positionally everywhere (a keyword is
another overload). No kernel has a C wrapper (``no_cfunc_wrapper``). Tried and not kept:
``inline="always"`` on the helpers called once (numba's IR inliner made the untyped passes of
structure_fit and partition_fused several times slower), Python wrappers on the helpers (so
that kernels and helpers share two sets of flags instead of four: no gain), ``NUMBA_OPT`` 1
or 2 (no change: LLVM's optimization level is not where the time goes).

Error semantics follow the references: kernels mirroring Python-float code use numba's
``error_model="python"`` (a float division by zero raises ZeroDivisionError, as the reference
does); where the reference divides numpy arrays (inf / NaN, no exception) they call ``_ndiv``.
``_pymax`` / ``_pymin`` are Python's ``max`` / ``min`` of two floats (the first argument is kept
unless the second compares greater / smaller), which fixes what a NaN does.

No Drake import; nothing here is public API.
"""

import math

import numpy as np
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError  # noqa: F401  (raised for arguments of a wrong type)
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from projservo_drake.projective._jit import kernel

# No kernel is called through a C function pointer (numba.cfunc, first-class function
# arguments): none needs the C wrapper numba would otherwise compile beside the Python one.
_PY = {"error_model": "python", "no_cfunc_wrapper": True}
_NP = {"error_model": "numpy", "no_cfunc_wrapper": True}
# The helpers (a leading underscore) are called by kernels only, never from Python: compiled
# without the Python and C wrappers that a kernel called from Python needs (about a third of a
# small helper's compile time, and less code for every kernel that links it in).
_INNER = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}
_PY_IN = dict(_PY, **_INNER)
_NP_IN = dict(_NP, **_INNER)

# Mechanism status codes, in the order of partition._STATUS_NAMES.
OK, NOT_REACHABLE, SINGULAR, DEGENERATE = 0, 1, 2, 3

_PARALLEL_PLANES = 1e-12  # partition._PARALLEL_PLANES
# Starting values of loop-carried counters, indices and flags: numpy scalars (int64, bool), not
# Python literals. A literal 0 or True is typed Literal[int](0) / Literal[bool](True) first and
# widened only when the loop's back edge is seen, which costs numba's type inference one more
# pass over every statement of the function (issue 18).
_I0 = np.int64(0)
_I1M = np.int64(-1)
_TRUE = np.bool_(True)
_FALSE = np.bool_(False)
_TWO_PI = 2.0 * math.pi


# --- scratch arrays on the stack ---------------------------------------------------------------
# ``np.empty`` of a fixed shape costs a heap allocation and its release (about 30 ns each, about
# 90 a frame in the partition's kernel alone, issue 18). A scratch array that stays in its
# function (not returned, not aliased: every helper here writes into the arrays it is given and
# returns none of them) is taken from the function's stack frame instead: ``_local1(4)``,
# ``_local2(4, 4)``, ``_local3(3, 4, 4)`` are ``np.empty`` of those shapes (float64, C order,
# uninitialized) with the same numba type, so the helpers they are passed to are compiled once
# for both. The shape must be integer literals. (A kernel of control/_kernels.py that uses them
# is not recompiled by numba when only these change: clear numba's cache then.)


def _stack_array(shape):
    """The signature's return type and the codegen of a (shape) float64 array on the stack."""
    arrty = types.Array(types.float64, len(shape), "C")

    def codegen(context, builder, signature, args):
        size = 1
        for d in shape:
            size *= d
        data = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=size)
        strides, step = [], 8
        for d in reversed(shape):
            strides.insert(0, step)
            step *= d
        ary = make_array(arrty)(context, builder)
        intp = [context.get_constant(types.intp, v) for v in (*shape, *strides, 8)]
        populate_array(ary, data=data, shape=intp[: len(shape)], strides=intp[len(shape) : -1],
                       itemsize=intp[-1], meminfo=None)  # fmt: skip
        return ary._getvalue()

    return arrty, codegen


def _dims(*dims):
    """The literal values of integer-literal types, all > 0; None otherwise."""
    if all(isinstance(d, types.IntegerLiteral) and d.literal_value > 0 for d in dims):
        return tuple(d.literal_value for d in dims)
    return None


@intrinsic(prefer_literal=True)
def _local1(typingctx, a):
    shape = _dims(a)
    if shape is not None:
        arrty, codegen = _stack_array(shape)
        return arrty(a), codegen
    return None


@intrinsic(prefer_literal=True)
def _local2(typingctx, a, b):
    shape = _dims(a, b)
    if shape is not None:
        arrty, codegen = _stack_array(shape)
        return arrty(a, b), codegen
    return None


@intrinsic(prefer_literal=True)
def _local3(typingctx, a, b, c):
    shape = _dims(a, b, c)
    if shape is not None:
        arrty, codegen = _stack_array(shape)
        return arrty(a, b, c), codegen
    return None


# --- scalar and 4-vector helpers ------------------------------------------------------------


@kernel(**_PY_IN)
def _pymax(a, b):
    return b if b > a else a


@kernel(**_PY_IN)
def _pymin(a, b):
    return b if b < a else a


@kernel(**_PY_IN)
def _ndiv(a, b):
    """a / b with numpy's semantics (inf or NaN for b == 0, no exception)."""
    if b == 0.0:
        if a == 0.0 or a != a:
            return math.nan
        return math.copysign(math.inf, a) * math.copysign(1.0, b)
    return a / b


@kernel(**_PY_IN)
def _dot(x, y):
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * y[i]
    return acc


@kernel(**_PY_IN)
def _mv(H, x, out):
    """out = H x (the order of projective._floats.mat_vec)."""
    for i in range(H.shape[0]):
        acc = 0.0
        for k in range(H.shape[1]):
            acc += H[i, k] * x[k]
        out[i] = acc


@kernel(**_PY_IN)
def _vm(x, H, out):
    """out = x^T H (projective._floats.vec_mat)."""
    for j in range(H.shape[1]):
        acc = 0.0
        for k in range(H.shape[0]):
            acc += x[k] * H[k, j]
        out[j] = acc


@kernel(**_PY_IN)
def _mm(A, B, out):
    """out = A B (out distinct from A and B)."""
    for r in range(A.shape[0]):
        for c in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[r, k] * B[k, c]
            out[r, c] = acc


@kernel(**_PY_IN)
def _copy(x, out):
    for i in range(x.shape[0]):
        out[i] = x[i]


@kernel(**_PY_IN)
def _eye(out):
    # Zeros, then the diagonal: LLVM keeps this small where it is linked in (the loop with a
    # select on r == c grew to 70 kB of IR in the kernels that link it, re-optimized each time).
    n0, n1 = out.shape
    for r in range(n0):
        for c in range(n1):
            out[r, c] = 0.0
    for r in range(n0 if n0 < n1 else n1):
        out[r, r] = 1.0


@kernel(**_PY_IN)
def _rotation_exp(s, c1, H, H2, out):
    """out = I + s Ĥ + c1 Ĥ² (lie.rotation_exp with s = sin θ, c1 = 1 - cos θ) [8]."""
    for r in range(4):
        for c in range(4):
            out[r, c] = (1.0 if r == c else 0.0) + s * H[r, c] + c1 * H2[r, c]


@kernel(**_PY_IN)
def _gcross(x, y, z, out):
    """Generalized cross product of three 4-vectors (partition._gcross_l)."""
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]  # each entry read once: fewer subscripts to compile
    y0, y1, y2, y3 = y[0], y[1], y[2], y[3]
    z0, z1, z2, z3 = z[0], z[1], z[2], z[3]
    m01 = y0 * z1 - y1 * z0
    m02 = y0 * z2 - y2 * z0
    m03 = y0 * z3 - y3 * z0
    m12 = y1 * z2 - y2 * z1
    m13 = y1 * z3 - y3 * z1
    m23 = y2 * z3 - y3 * z2
    out[0] = -(x1 * m23 - x2 * m13 + x3 * m12)
    out[1] = x0 * m23 - x2 * m03 + x3 * m02
    out[2] = -(x0 * m13 - x1 * m03 + x3 * m01)
    out[3] = x0 * m12 - x1 * m02 + x2 * m01


@kernel(**_PY_IN)
def _unit(x):
    """x / |x| in place (partition._unit_l)."""
    k = 1.0 / math.sqrt(_dot(x, x))
    for i in range(x.shape[0]):
        x[i] = x[i] * k


# --- small dense linear algebra -------------------------------------------------------------


@kernel(**_NP_IN)
def _eigh(G, w, V):
    """Eigenvalues w (ascending) and eigenvectors V (columns) of a small symmetric G (kept).

    Householder tridiagonalization and the QL algorithm with implicit shifts (tred2 and tqli of
    Numerical Recipes; LAPACK's dsyev, which the references call, is the same method: dsytrd,
    dorgtr, dsteqr). Returns False if an eigenvalue needs more than 30 QL iterations (then the
    caller defers to the reference).
    """
    n = G.shape[0]
    z = V  # works in place: V <- G, then the accumulated transformations
    for i in range(n):
        for j in range(n):
            z[i, j] = G[i, j]
    d = w
    e = np.empty(n)
    # tred2: z <- Q, d, e the tridiagonal.
    for i in range(n - 1, 0, -1):
        l = i - 1
        h = 0.0
        if l > 0:
            scale = 0.0
            for k in range(i):
                scale += abs(z[i, k])
            if scale == 0.0:
                e[i] = z[i, l]
            else:
                for k in range(i):
                    z[i, k] /= scale
                    h += z[i, k] * z[i, k]
                f = z[i, l]
                g = -math.sqrt(h) if f >= 0.0 else math.sqrt(h)
                e[i] = scale * g
                h -= f * g
                z[i, l] = f - g
                f = 0.0
                for j in range(i):
                    z[j, i] = z[i, j] / h
                    g = 0.0
                    for k in range(j + 1):
                        g += z[j, k] * z[i, k]
                    for k in range(j + 1, i):
                        g += z[k, j] * z[i, k]
                    e[j] = g / h
                    f += e[j] * z[i, j]
                hh = f / (h + h)
                for j in range(i):
                    f = z[i, j]
                    g = e[j] - hh * f
                    e[j] = g
                    for k in range(j + 1):
                        z[j, k] -= f * e[k] + g * z[i, k]
        else:
            e[i] = z[i, l]
        d[i] = h
    d[0] = 0.0
    e[0] = 0.0
    for i in range(n):
        if d[i] != 0.0:
            for j in range(i):
                g = 0.0
                for k in range(i):
                    g += z[i, k] * z[k, j]
                for k in range(i):
                    z[k, j] -= g * z[k, i]
        d[i] = z[i, i]
        z[i, i] = 1.0
        for j in range(i):
            z[j, i] = 0.0
            z[i, j] = 0.0
    # tqli: QL with implicit shifts on (d, e), rotations accumulated into z.
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    eps = 2.220446049250313e-16
    for l in range(n):
        it = _I0
        while True:
            m = l
            while m < n - 1:
                dd = abs(d[m]) + abs(d[m + 1])
                if abs(e[m]) <= eps * dd:
                    break
                m += 1
            if m == l:
                break
            it += 1
            if it > 30:
                return False
            g = (d[l + 1] - d[l]) / (2.0 * e[l])
            r = math.sqrt(g * g + 1.0)  # hypot: no overflow on these sizes
            g = d[m] - d[l] + e[l] / (g + math.copysign(r, g))
            s = 1.0
            c = 1.0
            p = 0.0
            underflow = False
            for i in range(m - 1, l - 1, -1):
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[m] = 0.0
                    underflow = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                for k in range(n):
                    f = z[k, i + 1]
                    z[k, i + 1] = s * z[k, i] + c * f
                    z[k, i] = c * z[k, i] - s * f
            if underflow:
                continue
            d[l] -= p
            e[l] = g
            e[m] = 0.0
    # Selection sort, ascending (n <= 6), swapping the eigenvalues and their columns.
    for k in range(n - 1):
        best = k
        for i in range(k + 1, n):
            if d[i] < d[best]:
                best = i
        if best != k:
            d[k], d[best] = d[best], d[k]
            for i in range(n):
                z[i, k], z[i, best] = z[i, best], z[i, k]
    return True


@kernel(**_NP_IN)
def _svd_columns(A, V):
    """One-sided Jacobi (Hestenes) in place: A (m, n) becomes A V with orthogonal columns.

    V (n, n) must come in as the identity and leaves as the right singular vectors; the singular
    values are the column norms of the result. Sweeps until every pair of columns is orthogonal
    to ``1e-15`` of their norms (relative accuracy, as LAPACK's dgesvj).
    """
    m, n = A.shape
    for _sweep in range(80):
        rotated = _FALSE
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for k in range(m):
                    x, y = A[k, p], A[k, q]
                    alpha += x * x
                    beta += y * y
                    gamma += x * y
                if gamma == 0.0 or abs(gamma) <= 1e-15 * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                if zeta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for k in range(m):
                    x, y = A[k, p], A[k, q]
                    A[k, p] = c * x - s * y
                    A[k, q] = s * x + c * y
                for k in range(n):
                    x, y = V[k, p], V[k, q]
                    V[k, p] = c * x - s * y
                    V[k, q] = s * x + c * y
        if not rotated:
            break


@kernel(**_NP)
def pinv_solve(J, e, rcond):
    """``pinv(J) e`` (n,) with singular values up to ``rcond * s_max`` dropped, as numpy's pinv.

    J: (m, n), e: (m,). The SVD by one-sided Jacobi on J (on J^T when m < n). Returns
    (x, finite): finite is False when J or e holds a non-finite value (the caller then defers
    to numpy, which raises as the reference does).
    """
    m, n = J.shape
    x = np.empty(n)
    for j in range(n):
        x[j] = 0.0
    finite = _TRUE
    for i in range(m):
        if not math.isfinite(e[i]):
            finite = False
        for j in range(n):
            if not math.isfinite(J[i, j]):
                finite = False
    if not finite or m == 0 or n == 0:
        return x, finite
    tall = m >= n
    B = J.copy() if tall else J.T.copy()
    r, c = B.shape
    W = np.empty((c, c))
    _eye(W)
    _svd_columns(B, W)
    s2 = np.empty(c)
    smax = 0.0
    for k in range(c):
        acc = 0.0
        for i in range(r):
            acc += B[i, k] * B[i, k]
        s2[k] = acc
        smax = _pymax(smax, math.sqrt(acc))  # max(): one compiled helper serves all
    cut = rcond * smax
    for k in range(c):
        if not math.sqrt(s2[k]) > cut:
            continue
        f = 0.0
        if tall:
            # (J V)_k = s_k u_k: x += v_k (u_k . e) / s_k.
            for i in range(m):
                f += B[i, k] * e[i]
            f /= s2[k]
            for j in range(n):
                x[j] += f * W[j, k]
        else:
            # J^T W = U' S, so J = W S U'^T: x += u'_k (w_k . e) / s_k.
            for i in range(m):
                f += W[i, k] * e[i]
            f /= s2[k]
            for j in range(n):
                x[j] += f * B[j, k]
    return x, finite


@kernel(**_NP_IN)
def _qr_lstsq(W, y):
    """Least squares ``min |W x - y|`` by Householder QR (LAPACK's dgels): (x (n,), |R_jj| (n,)).

    W: (m, n) with m >= n; y: (m,); neither is modified. A zero column gives R_jj = 0 and an
    undefined x: the caller checks the |R_jj| before using x.
    """
    m, n = W.shape
    R = W.copy()
    b = y.copy()
    rdiag = np.empty(n)
    v = np.empty(m)
    for k in range(n):
        rdiag[k] = 0.0
        norm = 0.0
        for i in range(k, m):
            norm += R[i, k] * R[i, k]
        norm = math.sqrt(norm)
        if norm == 0.0:
            continue
        alpha = -math.copysign(norm, R[k, k])
        for i in range(k, m):
            v[i] = R[i, k]
        v[k] -= alpha
        vv = 0.0
        for i in range(k, m):
            vv += v[i] * v[i]
        R[k, k] = alpha
        for i in range(k + 1, m):
            R[i, k] = 0.0
        for j in range(k + 1, n):
            f = 0.0
            for i in range(k, m):
                f += v[i] * R[i, j]
            f = 2.0 * f / vv
            for i in range(k, m):
                R[i, j] -= f * v[i]
        f = 0.0
        for i in range(k, m):
            f += v[i] * b[i]
        f = 2.0 * f / vv
        for i in range(k, m):
            b[i] -= f * v[i]
        rdiag[k] = abs(alpha)
    x = np.empty(n)
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for j in range(k + 1, n):
            acc -= R[k, j] * x[j]
        x[k] = acc / R[k, k]
    return x, rdiag


# --- triangulation (stereo.triangulate_linear) ------------------------------------------------


@kernel(**_NP_IN)
def _null_vector(A, LU, v):
    """v = the right singular vector of the 4 x 4 A's smallest singular value, by inverse
    iteration: (A^T A)^-1 = A^-1 A^-T with one LU of A (partial pivoting), as accurate as an SVD
    of A. Each step divides the error by (s3 / s4)²; returns False when the steps do not settle
    to 1e-14 within 16 (s4 close to s3), a pivot is 0 or anything overflows, and the caller
    uses one-sided Jacobi instead."""
    piv = np.empty(4, np.int64)
    for r in range(4):
        piv[r] = r
        for c in range(4):
            LU[r, c] = A[r, c]
    for k in range(4):
        p, big = k, abs(LU[k, k])
        for i in range(k + 1, 4):
            if abs(LU[i, k]) > big:
                p, big = i, abs(LU[i, k])
        if big == 0.0:
            return False
        if p != k:
            for c in range(4):
                LU[k, c], LU[p, c] = LU[p, c], LU[k, c]
            piv[k], piv[p] = piv[p], piv[k]
        for i in range(k + 1, 4):
            f = LU[i, k] / LU[k, k]
            LU[i, k] = f
            for c in range(k + 1, 4):
                LU[i, c] -= f * LU[k, c]
    # A = P^T L U with (P b)_i = b[piv_i]. v holds the iterate; start from A^-1 b, b fixed.
    i0, i1, i2, i3 = 1.0 / LU[0, 0], 1.0 / LU[1, 1], 1.0 / LU[2, 2], 1.0 / LU[3, 3]
    # The factors as scalars, each read once (fewer subscripts to compile, none in the loop).
    u01, u02, u03, u12, u13, u23 = LU[0, 1], LU[0, 2], LU[0, 3], LU[1, 2], LU[1, 3], LU[2, 3]
    l10, l20, l30, l21, l31, l32 = LU[1, 0], LU[2, 0], LU[3, 0], LU[2, 1], LU[3, 1], LU[3, 2]
    p0, p1, p2, p3 = piv[0], piv[1], piv[2], piv[3]
    b = _local1(4)
    b[0], b[1], b[2], b[3] = 0.5, -0.3, 0.7, 0.4
    for r in range(4):
        v[r] = b[r]
    for step in range(17):
        if step > 0:
            # b = A^-T v: U^T z = v, L^T w = z, b = P^T w (b[piv_i] = w_i).
            z0 = v[0] * i0
            z1 = (v[1] - u01 * z0) * i1
            z2 = (v[2] - u02 * z0 - u12 * z1) * i2
            z3 = (v[3] - u03 * z0 - u13 * z1 - u23 * z2) * i3
            z2 -= l32 * z3
            z1 -= l21 * z2 + l31 * z3
            z0 -= l10 * z1 + l20 * z2 + l30 * z3
            b[p0], b[p1], b[p2], b[p3] = z0, z1, z2, z3
        # x = A^-1 b: L c = P b, U x = c.
        c0 = b[p0]
        c1 = b[p1] - l10 * c0
        c2 = b[p2] - l20 * c0 - l21 * c1
        c3 = b[p3] - l30 * c0 - l31 * c1 - l32 * c2
        n3 = c3 * i3
        n2 = (c2 - u23 * n3) * i2
        n1 = (c1 - u12 * n2 - u13 * n3) * i1
        n0 = (c0 - u01 * n1 - u02 * n2 - u03 * n3) * i0
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
        if not (nn > 0.0 and math.isfinite(nn)):
            return False
        nn = 1.0 / nn
        n0, n1, n2, n3 = n0 * nn, n1 * nn, n2 * nn, n3 * nn
        if n0 * v[0] + n1 * v[1] + n2 * v[2] + n3 * v[3] < 0.0:
            n0, n1, n2, n3 = -n0, -n1, -n2, -n3
        d = _pymax(_pymax(_pymax(abs(n0 - v[0]), abs(n1 - v[1])), abs(n2 - v[2])), abs(n3 - v[3]))
        v[0], v[1], v[2], v[3] = n0, n1, n2, n3
        if step > 0 and d <= 1e-14:
            return True
    return False


@kernel(**_NP_IN)
def _triangulate_point(P1, P2, u1, v1, u2, v2, X, k, A, G, V, w, v, x1, x2):
    """X[:, k] = the oriented unit DLT point of pixels (u1, v1), (u2, v2); returns the larger
    reprojection miss of the two cameras, px (NaN propagates as np.max's). A, G, V (4, 4), w, v
    (4,), x1, x2 (3,): scratch."""
    for c in range(4):
        A[0, c] = u1 * P1[2, c] - P1[0, c]
        A[1, c] = v1 * P1[2, c] - P1[1, c]
        A[2, c] = u2 * P2[2, c] - P2[0, c]
        A[3, c] = v2 * P2[2, c] - P2[1, c]
    if not _null_vector(A, G, v):
        _eye(V)
        _svd_columns(A, V)
        best, kb = math.inf, _I0
        for c in range(4):
            s = A[0, c] * A[0, c] + A[1, c] * A[1, c] + A[2, c] * A[2, c] + A[3, c] * A[3, c]
            if s < best:
                best, kb = s, c
        for r in range(4):
            v[r] = V[r, kb]
    _mv(P1, v, x1)
    _mv(P2, v, x2)
    scale = math.copysign(1.0 / math.sqrt(_dot(v, v)), x1[2])
    for r in range(4):
        X[r, k] = v[r] * scale
    du1 = x1[0] / x1[2] - u1
    dv1 = x1[1] / x1[2] - v1
    du2 = x2[0] / x2[2] - u2
    dv2 = x2[1] / x2[2] - v2
    e1 = du1 * du1 + dv1 * dv1
    e2 = du2 * du2 + dv2 * dv2
    return math.sqrt(e1 if (e1 >= e2 or e1 != e1) else e2)


@kernel(**_NP)
def triangulate(P1, P2, m1, m2, valid, max_px, t_capture, packed):
    """The DLT of every marker: stereo.triangulate_linear (packed False) or the points vector of
    stereo.reconstruct_points (packed True), as one flat array.

    The DLT is OpenCV's triangulatePoints': the smallest right singular vector of each point's
    4 x 4 system A = [u1 p3 - p1; v1 p3 - p2; u2 p3' - p1'; v2 p3' - p2'], here by inverse
    iteration on the LU of A (_null_vector: s4 << s3 on this project's rigs, a few steps reach
    rounding) or, when that does not settle, by one-sided Jacobi; both as accurate as the SVD.

    m1, m2: (2, N) pixels. packed False: all N (finite) pixels; returns [M (4, N) row by row,
    residual (N,), t_capture], M oriented (zeta1 > 0) with unit columns, residual the larger
    reprojection miss of the two cameras, px. packed True: valid (N,) bool, the markers seen by
    both cameras; a marker is triangulated when valid with finite pixels and kept when its
    residual is <= max_px; returns [M (4 N, marker-major), valid (N), t_capture], NaN for the
    others.
    """
    N = m1.shape[1]
    shapes = m1.shape[0] == 2 and m2.shape[0] == 2 and m2.shape[1] == N
    shapes = shapes and P1.shape[0] == 3 and P1.shape[1] == 4 and P2.shape[0] == 3
    shapes = shapes and P2.shape[1] == 4 and (valid.shape[0] == N or not packed)
    if not shapes:
        return np.empty(0)  # the caller runs the reference
    out = np.empty(5 * N + 1)
    X = _local2(4, 1)
    A, G, V = _local2(4, 4), _local2(4, 4), _local2(4, 4)
    w, v, x1, x2 = _local1(4), _local1(4), _local1(3), _local1(3)
    for k in range(N):
        u1, v1, u2, v2 = m1[0, k], m1[1, k], m2[0, k], m2[1, k]
        if not packed:
            out[4 * N + k] = _triangulate_point(P1, P2, u1, v1, u2, v2, X, 0, A, G, V, w, v, x1, x2)
            for r in range(4):
                out[r * N + k] = X[r, 0]
            continue
        for r in range(4):
            out[4 * k + r] = math.nan
        out[4 * N + k] = 0.0
        finite = math.isfinite(u1) and math.isfinite(v1) and math.isfinite(u2)
        if not (valid[k] and finite and math.isfinite(v2)):
            continue
        if _triangulate_point(P1, P2, u1, v1, u2, v2, X, 0, A, G, V, w, v, x1, x2) <= max_px:
            for r in range(4):
                out[4 * k + r] = X[r, 0]
            out[4 * N + k] = 1.0
    out[5 * N] = t_capture
    return out


# --- kinematics [10], [25], [12]-[13] ---------------------------------------------------------


@kernel(**_NP)
def forward_and_operators(q, q_home, H_hat, H_hat2, prismatic):
    """(H̄(q) (4, 4), Ĥ_j|Q (n, 4, 4)) at joints q (n,), dq = q - q_home [10], [25].

    H_hat2: Ĥ_j² (0 for prismatic joints); prismatic: (n,) bool. The chain and its exact
    inverse advance together: G_j = G_{j-1} exp(dq Ĥ), G_j^-1 = exp(-dq Ĥ) G_{j-1}^-1, and
    Ĥ_j|Q = G_{j-1} Ĥ_j G_{j-1}^-1.
    """
    n = q_home.shape[0]
    ops = np.empty((n, 4, 4))
    G = np.empty((4, 4))
    Gi = np.empty((4, 4))
    _eye(G)
    _eye(Gi)
    E = _local2(4, 4)
    Ei = _local2(4, 4)
    T = np.empty((4, 4))
    T2 = np.empty((4, 4))
    for j in range(n):
        _mm(G, H_hat[j], T)
        _mm(T, Gi, ops[j])
        dq = q[j] - q_home[j]
        if prismatic[j]:
            al, be = dq, 0.0
        else:
            al, be = math.sin(dq), 1.0 - math.cos(dq)
        _rotation_exp(al, be, H_hat[j], H_hat2[j], E)
        _rotation_exp(-al, be, H_hat[j], H_hat2[j], Ei)
        _mm(G, E, T)
        _mm(Ei, Gi, T2)
        G, T = T, G
        Gi, T2 = T2, Gi
    return G, ops


@kernel(**_NP)
def point_jacobians(ops_q, M):
    """(N, 4, n): J[k, :, j] = Ĥ_j|Q M[:, k] [12]."""
    n = ops_q.shape[0]
    N = M.shape[1]
    J = np.empty((N, 4, n))
    for k in range(N):
        for j in range(n):
            for r in range(4):
                acc = 0.0
                for c in range(4):
                    acc += ops_q[j, r, c] * M[c, k]
                J[k, r, j] = acc
    return J


@kernel(**_NP_IN)
def _image_rows_of(P, M, JM, out, row):
    """out[row], out[row + 1] = J_G(P M) P JM for a point M (4,), its Jacobian JM (4, n) [13]."""
    n = JM.shape[1]
    m0 = m1 = m2 = 0.0
    for c in range(4):
        m0 += P[0, c] * M[c]
        m1 += P[1, c] * M[c]
        m2 += P[2, c] * M[c]
    u, v = m0 / m2, m1 / m2
    for j in range(n):
        p0 = p1 = p2 = 0.0
        for c in range(4):
            p0 += P[0, c] * JM[c, j]
            p1 += P[1, c] * JM[c, j]
            p2 += P[2, c] * JM[c, j]
        out[row, j] = (p0 - u * p2) / m2
        out[row + 1, j] = (p1 - v * p2) / m2


@kernel(**_NP)
def image_jacobians(P, M, J):
    """(N, 2, n): J_G(P M_k) P J[k] for points M (4, N), point Jacobians J (N, 4, n) [13]."""
    N = M.shape[1]
    n = J.shape[2]
    rows = np.empty((2 * N, n))
    Mk = _local1(4)
    for k in range(N):
        for r in range(4):
            Mk[r] = M[r, k]
        # The rows' index is never a constant, as in stacked_image_rows: one signature of
        # _image_rows_of (a literal 0 here would compile a second one).
        _image_rows_of(P, Mk, J[k], rows, 2 * k)
    out = np.empty((N, 2, n))
    for k in range(N):
        for j in range(n):
            out[k, 0, j] = rows[2 * k, j]
            out[k, 1, j] = rows[2 * k + 1, j]
    return out


@kernel(**_NP)
def stacked_image_rows(H_bar, ops_q, M_home, P1, P2, m1, m2, g1, g2, use1, use2):
    """Stacked image Jacobians and errors of both cameras from the projective model [12]-[13].

    M_home: (4, N) markers at Q0 (M(q) = H̄(q) M_home); P1, P2: (3, 4); m1, m2 and g1, g2:
    (2, N) current and goal pixels; use1, use2: (N,) bool, the markers used by each camera.
    Returns J (2 K1 + 2 K2, n), e (2 K1 + 2 K2,) and 2 K1: camera 1's rows first, marker by
    marker (u then v), e = current - goal.
    """
    n = ops_q.shape[0]
    N = M_home.shape[1]
    K = _I0
    K1 = _I0
    for k in range(N):
        if use1[k]:  # (no int(bool): its overload is one more compile)
            K += 1
            K1 += 1
        if use2[k]:
            K += 1
    J = np.empty((2 * K, n))
    e = np.empty(2 * K)
    Mh = _local1(4)
    M = _local1(4)
    JM = np.empty((4, n))
    row = _I0  # not a literal: see image_jacobians
    for cam in range(2):
        P = P1 if cam == 0 else P2
        use = use1 if cam == 0 else use2
        m = m1 if cam == 0 else m2
        g = g1 if cam == 0 else g2
        for k in range(N):
            if not use[k]:
                continue
            for r in range(4):
                Mh[r] = M_home[r, k]
            _mv(H_bar, Mh, M)
            for j in range(n):
                for r in range(4):
                    acc = 0.0
                    for c in range(4):
                        acc += ops_q[j, r, c] * M[c]
                    JM[r, j] = acc
            _image_rows_of(P, M, JM, J, row)
            e[row] = m[0, k] - g[0, k]
            e[row + 1] = m[1, k] - g[1, k]
            row += 2
    return J, e, 2 * K1


@kernel(**_NP)
def prediction_gate(P1, P2, A, H_bar, M_home, use, gate2):
    """(use without the markers whose pixels miss their prediction by more than the gate, ok).

    The prediction of marker c is H̄ M_home[:, c]; the miss is the squared pixel distance in the
    worse camera (np.max: NaN propagates, and a NaN miss is not above the gate). A, M_home:
    (4, N); use: (N,) bool; gate2: squared gate, px². ok is False when the shapes do not fit
    (nothing computed).
    """
    N = use.shape[0]
    out = use.copy()
    shapes = A.shape[0] == 4 and A.shape[1] == N and M_home.shape[0] == 4 and M_home.shape[1] == N
    shapes = shapes and H_bar.shape[0] == 4 and H_bar.shape[1] == 4
    shapes = shapes and P1.shape[0] == 3 and P1.shape[1] == 4 and P2.shape[0] == 3
    if not (shapes and P2.shape[1] == 4):
        return out, False
    X = _local1(4)
    Y = _local1(4)
    Yh = _local1(4)
    x = _local1(3)
    y = _local1(3)
    for c in range(N):
        if not use[c]:
            continue
        for r in range(4):
            X[r] = A[r, c]
            Yh[r] = M_home[r, c]
        _mv(H_bar, Yh, Y)
        worst = 0.0
        for cam in range(2):
            P = P1 if cam == 0 else P2
            _mv(P, X, x)
            _mv(P, Y, y)
            du = x[0] / x[2] - y[0] / y[2]
            dv = x[1] / x[2] - y[1] / y[2]
            s = du * du + dv * dv
            if cam == 0:
                worst = s
            elif worst == worst and (s > worst or s != s):
                worst = s
        if worst > gate2:
            out[c] = False
    return out, True


# --- the partition [14]-[22] ------------------------------------------------------------------


@kernel(**_PY)
def face_side(A, face, ai, centre):
    """(F (4, K) unit face markers, oriented plane (4,), centre A_c (4,), ok): partition.face_side.

    centre: a marker index, or -1 for the centroid in the chart of ``ai`` (the plane at infinity).
    ok: False if the plane's eigenproblem did not converge (then the caller runs the reference).
    """
    K = face.shape[0]
    F = np.empty((4, K))
    for k in range(K):
        c = face[k]
        s = 0.0
        for r in range(4):
            s += A[r, c] * A[r, c]
        s = math.sqrt(s)
        for r in range(4):
            F[r, k] = _ndiv(A[r, c], s)
    G = _local2(4, 4)
    for r in range(4):
        for c in range(4):
            G[r, c] = 0.0
    for k in range(K):  # k outermost, the sums in the same order (see _mechanisms)
        for r in range(4):
            for c in range(4):
                G[r, c] += F[r, k] * F[c, k]
    w = _local1(4)
    V = _local2(4, 4)
    ok = _eigh(G, w, V)
    p = np.empty(4)
    for r in range(4):
        p[r] = V[r, 0]
    x = _local1(4)
    y = _local1(4)
    z = _local1(4)
    for r in range(4):
        x[r], y[r], z[r] = F[r, 0], F[r, 1], F[r, 2]
    _gcross(x, y, z, w)
    if _dot(w, p) < 0.0:
        for r in range(4):
            p[r] = -p[r]
    c4 = np.empty(4)
    if centre < 0:
        for r in range(4):
            c4[r] = 0.0
        for k in range(K):
            for r in range(4):
                x[r] = F[r, k]
            iw = 1.0 / _dot(ai, x)
            for r in range(4):
                c4[r] = c4[r] + x[r] * iw
        for r in range(4):
            x[r] = F[r, 0]
        k0 = math.copysign(1.0, _dot(ai, x)) / math.sqrt(_dot(c4, c4))
        for r in range(4):
            c4[r] = c4[r] * k0
    else:
        for r in range(4):
            c4[r] = A[r, centre]
        _unit(c4)
    return F, p, c4, ok


@kernel(**_PY_IN)
def _pixel_gap2(P1, P2, x, y):
    """partition._pixel_gap2: the larger squared pixel distance of x, y over both cameras."""
    worst = 0.0
    for cam in range(2):
        P = P1 if cam == 0 else P2
        zx = zy = ux = uy = vx = vy = 0.0
        for k in range(4):
            xk, yk = x[k], y[k]
            zx += P[2, k] * xk
            zy += P[2, k] * yk
            ux += P[0, k] * xk
            uy += P[0, k] * yk
            vx += P[1, k] * xk
            vy += P[1, k] * yk
        du = ux / zx - uy / zy
        dv = vx / zx - vy / zy
        worst = _pymax(worst, du * du + dv * dv)
    return worst


@kernel(**_PY_IN)
def _axis_planes(x, y, p1, p2):
    """partition._axis_planes_l: two orthonormal planes p1, p2 through the line of x, y."""
    c = _dot(x, y)
    yo = _local1(4)
    for i in range(4):
        yo[i] = y[i] - c * x[i]
    _unit(yo)
    kmin, vmin = _I0, math.inf
    for i in range(4):
        v = x[i] * x[i] + yo[i] * yo[i]
        if v < vmin:
            kmin, vmin = i, v
    e = _local1(4)
    for i in range(4):
        e[i] = 1.0 if i == kmin else 0.0
    _gcross(x, yo, e, p1)
    _unit(p1)
    _gcross(x, yo, p1, p2)
    _unit(p2)


@kernel(**_PY_IN)
def _hinge_root(p0, ps, pc, g0, g1, g2):
    """partition._hinge_root."""
    R = math.hypot(ps, pc)
    phi = math.atan2(ps, pc)
    d = math.acos(_pymin(1.0, _pymax(-1.0, -p0 / R)))
    theta = phi + d
    best, best_dot = 0.0, -math.inf
    dot = g0 - math.sin(theta) * g1 + (1.0 - math.cos(theta)) * g2
    if dot > best_dot:
        best, best_dot = theta, dot
    theta = phi - d
    dot = g0 - math.sin(theta) * g1 + (1.0 - math.cos(theta)) * g2
    if dot > best_dot:
        best, best_dot = theta, dot
    return math.pi - (math.pi - best) % _TWO_PI  # wrapped to (-π, π]


@kernel(**_PY_IN)
def _planar_angle(Hp, Hp2, A, At):
    """partition._planar_angle: θp pooled over the columns of A, At (4, K); Hp, Hp2 (4, 4)."""
    K = A.shape[1]
    sc = 0.0
    ss = 0.0
    x = _local1(4)
    xt = _local1(4)
    v = _local1(4)
    u = _local1(4)
    t = _local1(4)
    for k in range(K):
        for r in range(4):
            x[r], xt[r] = A[r, k], At[r, k]
        _mv(Hp, x, v)
        _mv(Hp2, x, u)
        _mv(Hp2, xt, t)
        g11, g12, g22 = _dot(u, u), -_dot(u, v), _dot(v, v)
        b1, b2 = _dot(u, t), -_dot(v, t)
        c = g22 * b1 - g12 * b2
        s = g11 * b2 - g12 * b1
        h = math.hypot(c, s)
        if h > 0.0:
            sc += g11 * c / h
            ss += g11 * s / h
    return math.atan2(ss, sc)


@kernel(**_PY_IN)
def _mechanisms(ops_q, a, p1, p2, A_c, X2, rtol, singular_rtol, S, VL, Hf, status, rows):
    """The three mechanisms [14]-[16] of the partition from their 8 x n Jacobians' Grams.

    Fills, per mechanism (translation: planes p1, p2; hinge: points A_c, X2; planar: plane a and
    point A_c): S (3, n) descending singular values of the equilibrated Jacobian, VL (3, n) its
    kernel vector times the equilibration, Hf (3, 4, 4) the kernel's operator Σ_j (D v)_j Ĥ_j|Q,
    status (3,) and rows (3,) the scale of a mechanism that is ok (signed as the reference).
    Returns False if an eigenproblem did not converge.
    """
    n = ops_q.shape[0]
    d = np.empty(n)
    opsd = np.empty((n, 4, 4))
    for j in range(n):
        s = 0.0
        for r in range(4):
            for c in range(4):
                s += ops_q[j, r, c] * ops_q[j, r, c]
        d[j] = _ndiv(1.0, math.sqrt(s))
        for r in range(4):
            for c in range(4):
                opsd[j, r, c] = ops_q[j, r, c] * d[j]
    # Rows of the five primitives: planes a, p1, p2 (Ĥ^T z), points A_c, X2 (Ĥ z).
    Y = np.empty((5, n, 4))
    for j in range(n):
        for r in range(4):
            ya = 0.0
            y1 = 0.0
            y2 = 0.0
            yc = 0.0
            yx = 0.0
            for c in range(4):
                ya += opsd[j, c, r] * a[c]
                y1 += opsd[j, c, r] * p1[c]
                y2 += opsd[j, c, r] * p2[c]
                yc += opsd[j, r, c] * A_c[c]
                yx += opsd[j, r, c] * X2[c]
            Y[0, j, r] = ya
            Y[1, j, r] = y1
            Y[2, j, r] = y2
            Y[3, j, r] = yc
            Y[4, j, r] = yx
    G = np.empty((n, n))
    w = np.empty(n)
    V = np.empty((n, n))
    converged = _TRUE
    for i in range(3):
        u0, u1 = (1, 2) if i == 0 else ((3, 4) if i == 1 else (0, 3))
        for j in range(n):
            for l in range(j, n):
                g = 0.0
                h = 0.0
                for r in range(4):
                    g += Y[u0, j, r] * Y[u0, l, r]
                for r in range(4):
                    h += Y[u1, j, r] * Y[u1, l, r]
                G[j, l] = g + h
                G[l, j] = g + h
        converged = _eigh(G, w, V) and converged
        for j in range(n):
            S[i, j] = math.sqrt(_pymax(w[n - 1 - j], 0.0))
            VL[i, j] = V[j, 0] * d[j]
        # The sums over j in the same order, j outermost (a runtime loop inside the 4 x 4 ones
        # is unrolled 16 times by LLVM: much more code to compile).
        for r in range(4):
            for c in range(4):
                Hf[i, r, c] = 0.0
        for j in range(n):
            vj = V[j, 0]
            for r in range(4):
                for c in range(4):
                    Hf[i, r, c] += vj * opsd[j, r, c]
    for i in range(3):
        fro = 0.0
        tr2 = 0.0
        for r in range(4):
            for c in range(4):
                fro += Hf[i, r, c] * Hf[i, r, c]
                tr2 += Hf[i, r, c] * Hf[i, c, r]
        # mechanisms.classify on the descending singular values S[i]
        fixing = math.sqrt(fro)
        if S[i, n - 1] > rtol * S[i, 0]:
            st = NOT_REACHABLE
        elif (n > 1 and S[i, n - 2] <= singular_rtol * S[i, 0]) or fixing <= singular_rtol:
            st = SINGULAR
        else:
            st = OK
        k = 0.0
        if st == OK:
            if i == 0:
                vv = 0.0
                for j in range(n):
                    vv += VL[0, j] * VL[0, j]
                k = 1.0 / math.sqrt(vv)
            else:
                s2 = -0.5 * tr2
                if s2 > 0.0:
                    k = 1.0 / math.sqrt(s2)
                else:  # the kernel is no rotation
                    st = NOT_REACHABLE
            # max(v, key=abs) < 0: the first entry of largest magnitude.
            big = VL[i, 0]
            for j in range(1, n):
                if abs(VL[i, j]) > abs(big):
                    big = VL[i, j]
            if big < 0.0:
                k = -k
        status[i] = st
        rows[i] = k
    return converged


@kernel(**_PY_IN)
def _hinge_angle(F, a, a_t, cos_planes, Hr):
    """θr [19]-[21] on the face marker of F (4, K), projected on a, with the widest circle."""
    K = F.shape[1]
    tH = _local1(4)
    tH2 = _local1(4)
    aH = np.empty(4)
    aH2 = np.empty(4)
    x = np.empty(4)
    _vm(a_t, Hr, tH)
    _vm(tH, Hr, tH2)
    _vm(a, Hr, aH)
    c1, c2, c3 = _dot(tH, a), _dot(tH2, a), cos_planes
    best, kb, ps, pc = -1.0, _I0, 0.0, 0.0
    for j in range(K):
        for r in range(4):
            x[r] = F[r, j]
        Pa = _dot(a, x)
        psj = _dot(tH, x) - c1 * Pa
        pcj = _dot(tH2, x) - c2 * Pa
        r2 = psj * psj + pcj * pcj
        if r2 > best:
            best, kb, ps, pc = r2, j, psj, pcj
    for r in range(4):
        x[r] = F[r, kb]
    _vm(aH, Hr, aH2)
    return _hinge_root(
        _dot(a_t, x) - c3 * _dot(a, x) + pc, ps, -pc, cos_planes, _dot(aH, a_t), _dot(aH2, a_t)
    )


@kernel(**_PY_IN)
def _pixel_motion(P1, P2, F, R):
    """Largest squared pixel displacement, either camera, of the columns of F (4, K) under R
    (4, 4) (np.max over cameras and markers: NaN propagates)."""
    K = F.shape[1]
    x = _local1(4)
    y = _local1(4)
    px = _local1(3)
    py = _local1(3)
    worst = -math.inf
    for k in range(K):
        for r in range(4):
            x[r] = F[r, k]
        _mv(R, x, y)
        for cam in range(2):
            P = P1 if cam == 0 else P2
            _mv(P, x, px)
            _mv(P, y, py)
            du = _ndiv(py[0], py[2]) - _ndiv(px[0], px[2])
            dv = _ndiv(py[1], py[2]) - _ndiv(px[1], px[2])
            s = du * du + dv * dv
            if worst == worst and (s > worst or s != s):
                worst = s
    return worst


# --- visibility (section 4.2) -----------------------------------------------------------------


@kernel(**_PY_IN)
def _translation_threshold(a, HtO, O):
    den = _dot(a, HtO)
    num = _dot(a, O)
    if den == 0.0:
        return math.inf
    t = num / den
    return t if math.isfinite(t) else math.inf


@kernel(**_PY_IN)
def _hinge_thresholds(a, Hr, O):
    """visibility._hinge_thresholds: (θ0^-, θ0^+)."""
    HO = _local1(4)
    H2O = _local1(4)
    _mv(Hr, O, HO)
    _mv(Hr, HO, H2O)
    aH2O = _dot(a, H2O)
    p0 = _dot(a, O) + aH2O
    ps = -_dot(a, HO)
    pc = -aH2O
    R = math.hypot(ps, pc)
    if R == 0.0 or abs(p0) >= R:
        return -math.inf, math.inf
    phi = math.atan2(ps, pc)
    dd = math.acos(-p0 / R)
    r1, r2 = (phi + dd) % _TWO_PI, (phi - dd) % _TWO_PI
    return _pymax(r1, r2) - _TWO_PI, _pymin(r1, r2)


@kernel(**_PY)
def visibility_thresholds(a, Ht, Hr, theta_r, tau, hinge_deg, O):
    """visibility.visibility_thresholds: ((6,) τ0, τ0 hinged, θ0^-, θ0^+ here, θ0^-, θ0^+ after
    the translation; (k,) reference signs). a: (4,); Ht, Hr: (4, 4); O: (k, 4)."""
    kc = O.shape[0]
    aH = _local1(4)
    aH2 = _local1(4)
    _vm(a, Hr, aH)
    _vm(aH, Hr, aH2)
    s, c1 = math.sin(theta_r), 1.0 - math.cos(theta_r)
    a_h = _local1(4)
    for i in range(4):
        a_h[i] = a[i] - s * aH[i] + c1 * aH2[i]
    signs = np.empty(kc)
    HtO = _local1(4)
    Ok = _local1(4)
    Ot = _local1(4)
    th = _local1(4)
    out = np.empty(6)
    out[0], out[1] = math.inf, math.inf
    for k in range(kc):
        for i in range(4):
            Ok[i] = O[k, i]
        _mv(Ht, Ok, HtO)
        aO = _dot(a, Ok)
        signs[k] = 1.0 if aO > 0.0 else (-1.0 if aO < 0.0 else aO)  # np.sign
        # _first_positive: the smallest positive value, else inf.
        v = _translation_threshold(a, HtO, Ok)
        if v > 0.0:
            out[0] = _pymin(out[0], v)
        v = _translation_threshold(a_h, HtO, Ok)
        if v > 0.0:
            out[1] = _pymin(out[1], v)
        if hinge_deg:
            th[0], th[1], th[2], th[3] = -math.inf, math.inf, -math.inf, math.inf
        else:
            th[0], th[1] = _hinge_thresholds(a, Hr, Ok)
            for i in range(4):
                Ot[i] = Ok[i] - tau * HtO[i]
            th[2], th[3] = _hinge_thresholds(a, Hr, Ot)
        if k == 0:
            out[2], out[3], out[4], out[5] = th[0], th[1], th[2], th[3]
        else:
            out[2], out[3] = _pymax(out[2], th[0]), _pymin(out[3], th[1])
            out[4], out[5] = _pymax(out[4], th[2]), _pymin(out[5], th[3])
    return out, signs


@kernel(**_PY_IN)
def _rotation_threshold(aO, aHO, aH2O, sign, level):
    q0 = sign * (aO + aH2O) - level
    qs = -sign * aHO
    qc = -sign * aH2O
    if not q0 + qc > 0.0:
        return 0.0
    R = math.hypot(qs, qc)
    if R == 0.0 or q0 > R:
        return math.inf
    phi = math.atan2(qs, qc)
    dd = math.acos(_pymax(-1.0, _pymin(1.0, -q0 / R)))
    return _pymin((phi + dd) % _TWO_PI, (phi - dd) % _TWO_PI)


@kernel(**_PY)
def fused_rotation_thresholds(a, Hs, Ht, tau, O, margin):
    """visibility.fused_rotation_thresholds: (θs0, θs0 after the translation, levels (k,)).

    a: (4,); Hs, Ht: (4, 4); O: (k, 4).
    """
    kc = O.shape[0]
    aH = _local1(4)
    aH2 = _local1(4)
    y = _local1(4)
    _vm(a, Hs, aH)
    _vm(aH, Hs, aH2)
    # The same rows times H_t(-τ) = I - τ Ĥt (the camera moved back by the translation).
    t0 = _local1(4)
    t1 = _local1(4)
    t2 = _local1(4)
    _vm(a, Ht, y)
    for i in range(4):
        t0[i] = a[i] - tau * y[i]
    _vm(aH, Ht, y)
    for i in range(4):
        t1[i] = aH[i] - tau * y[i]
    _vm(aH2, Ht, y)
    for i in range(4):
        t2[i] = aH2[i] - tau * y[i]
    levels = np.empty(kc)
    Ok = _local1(4)
    here = math.inf
    there = math.inf
    for k in range(kc):
        for i in range(4):
            Ok[i] = O[k, i]
        aO = _dot(a, Ok)
        s = 1.0 if aO > 0.0 else (-1.0 if aO < 0.0 else aO)  # np.sign
        level = margin * abs(aO)
        h = _rotation_threshold(aO, _dot(aH, Ok), _dot(aH2, Ok), s, level)
        t = _rotation_threshold(_dot(t0, Ok), _dot(t1, Ok), _dot(t2, Ok), s, level)
        here = h if k == 0 else _pymin(here, h)
        there = t if k == 0 else _pymin(there, t)
        levels[k] = level
    return here, there, levels


# --- fusion of the rotations [30]-[32] --------------------------------------------------------


@kernel(**_PY)
def fuse_rotations(Hr, theta_r, Hp, theta_p):
    """lie.fuse_rotations: (Ĥs (4, 4), θs) with exp(θr Ĥr) exp(θp Ĥp) = exp(θs Ĥs)."""
    sr, cr = math.sin(0.5 * theta_r), math.cos(0.5 * theta_r)
    sp, cp = math.sin(0.5 * theta_p), math.cos(0.5 * theta_p)
    a, b, c = sr * cp, cr * sp, sr * sp
    RP = _local2(4, 4)
    PR = _local2(4, 4)
    _mm(Hr, Hp, RP)
    _mm(Hp, Hr, PR)
    X = np.empty((4, 4))
    tr = 0.0
    for i in range(4):
        tr += RP[i, i]
        for j in range(4):
            X[i, j] = a * Hr[i, j] + b * Hp[i, j] + c * (RP[i, j] - PR[i, j])
    cos_half = cr * cp + sr * sp * 0.5 * tr
    xx = 0.0
    for i in range(4):
        for j in range(4):
            xx += X[i, j] * X[j, i]
    sin_half = math.sqrt(_pymax(-0.5 * xx, 0.0))
    theta_s = 2.0 * math.atan2(sin_half, cos_half)
    if sin_half < 1e-14 or theta_s >= _TWO_PI:
        return Hr.copy(), 0.0
    for i in range(4):
        for j in range(4):
            X[i, j] = X[i, j] / sin_half
    return X, theta_s


@kernel(**_PY)
def fused_rotation(theta_r, theta_p, q_r, H_r, q_p, H_p, ops_q, rank_rtol):
    """control.direct.fused_rotation: (q_hat_s (n,), Ĥs (4, 4), θs, code).

    code 0: done; 1: the operators' QR is rank deficient (|R_jj| <= rank_rtol max |R_jj|) or the
    solve is not finite, so the caller solves for q_hat_s by numpy's minimum-norm lstsq, as the
    reference does; 2: shapes that do not fit (nothing computed, the caller runs the reference).
    """
    n = ops_q.shape[0]
    q = np.empty(n)
    Hs = np.empty((4, 4))
    for j in range(n):  # (np.empty and loops: np.zeros is three more overloads to compile)
        q[j] = 0.0
    for r in range(4):
        for c in range(4):
            Hs[r, c] = 0.0
    shapes = ops_q.shape[1] == 4 and ops_q.shape[2] == 4 and q_r.shape[0] == n
    shapes = shapes and q_p.shape[0] == n and H_r.shape[0] == 4 and H_r.shape[1] == 4
    if not (shapes and H_p.shape[0] == 4 and H_p.shape[1] == 4 and n > 0):
        return q, Hs, 0.0, 2
    if theta_r == 0.0 and theta_p == 0.0:
        return q, Hs, 0.0, 0
    if theta_r == 0.0 or theta_p == 0.0:
        th = theta_p if theta_r == 0.0 else theta_r
        s = 1.0
        if not th >= 0.0:  # control.direct._positive
            s, th = -1.0, -th
        for j in range(n):
            q[j] = s * (q_p[j] if theta_r == 0.0 else q_r[j])
        for r in range(4):
            for c in range(4):
                Hs[r, c] = s * (H_p[r, c] if theta_r == 0.0 else H_r[r, c])
        return q, Hs, th, 0
    Hf, ts = fuse_rotations(H_r, theta_r, H_p, theta_p)
    if ts == 0.0:
        return q, Hs, 0.0, 0
    W = np.empty((16, n))
    b = _local1(16)
    for r in range(4):
        for c in range(4):
            b[4 * r + c] = Hf[r, c]
    for j in range(n):  # (j outermost: a runtime loop inside the 4 x 4 ones is unrolled 16 times)
        for r in range(4):
            for c in range(4):
                W[4 * r + c, j] = ops_q[j, r, c]
    x, rd = _qr_lstsq(W, b)
    rmin, rmax = rd[0], rd[0]
    for j in range(1, n):
        rmin = _pymin(rmin, rd[j])
        rmax = _pymax(rmax, rd[j])
    code = 0 if rmin > rank_rtol * rmax else 1
    for j in range(n):
        if not math.isfinite(x[j]):
            code = 1
    return x, Hf, ts, code


@kernel(**_NP)
def generator_inputs(A, valid, valid_target, q, q_home, H_hat, H_hat2, prismatic, P1, P2, M_home,
                     on_face, gate, gate2, centre):  # fmt: skip
    """What the TrajectoryGenerator checks and computes before the partition, in one call.

    The markers used are those valid in both images (valid, valid_target (N,) bool); the input
    is NaN (code 1) when a used column of A (4, N) or a joint of q (n,) is not finite; then
    (H̄(q), Ĥ_j|Q) (forward_and_operators with q_home, H_hat, H_hat2, prismatic), and with
    ``gate`` the prediction gate (prediction_gate, squared gate gate2, px²) drops the markers
    that miss their prediction H̄ M_home; face: the used markers with on_face (N,) set, in
    index order; code 2 when fewer than 3 remain or the centre marker (>= 0) is not used.
    Returns (code, H̄ (4, 4), ops (n, 4, 4), use (N,), face (K,) int64); code 3 when the shapes
    do not fit (nothing computed: the caller runs the reference).
    """
    N = valid.shape[0]
    n = q_home.shape[0]
    use = np.empty(N, np.bool_)
    face = np.empty(0, np.int64)
    H_bar = np.empty((4, 4))
    ops = np.empty((n, 4, 4))
    for r in range(4):
        for c in range(4):
            H_bar[r, c] = 0.0
    for j in range(n):
        for r in range(4):
            for c in range(4):
                ops[j, r, c] = 0.0
    shapes = A.shape[0] == 4 and A.shape[1] == N and valid_target.shape[0] == N
    shapes = shapes and on_face.shape[0] == N and q.shape[0] == n and centre < N
    shapes = shapes and M_home.shape[0] == 4 and M_home.shape[1] == N and H_hat.shape[0] == n
    if not shapes:
        return 3, H_bar, ops, use, face
    finite = _TRUE
    for k in range(N):
        use[k] = valid[k] and valid_target[k]
        if use[k]:
            for r in range(4):
                if not math.isfinite(A[r, k]):
                    finite = False
    for j in range(n):
        if not math.isfinite(q[j]):
            finite = False
    if not finite:
        return 1, H_bar, ops, use, face
    H_bar, ops = forward_and_operators(q, q_home, H_hat, H_hat2, prismatic)
    if gate:
        use, ok = prediction_gate(P1, P2, A, H_bar, M_home, use, gate2)
        if not ok:
            return 3, H_bar, ops, use, face
    K = _I0
    for k in range(N):
        if use[k] and on_face[k]:
            K += 1
    face = np.empty(K, np.int64)
    K = _I0
    for k in range(N):
        if use[k] and on_face[k]:
            face[K] = k
            K += 1
    if K < 3 or (centre >= 0 and not use[centre]):
        return 2, H_bar, ops, use, face
    return 0, H_bar, ops, use, face


# --- the generator's stages in one call -------------------------------------------------------


def partition_layout(n: int) -> tuple:
    """Offsets of the fields of the partition in partition_fused's output, n joints: codes,
    angles, Q, H, S, VL, vecs, end (see partition_fused)."""
    return 0, 10, 13, 13 + 3 * n, 61 + 3 * n, 61 + 6 * n, 61 + 9 * n, 81 + 9 * n


def fused_layout(n: int, k: int) -> tuple:
    """Offsets in partition_fused's output after the partition's 81 + 9 n, k cameras: fused
    code, θs, q_hat_s, Ĥs, thresholds, reference signs, guard (branch, θs0, θs0 translated),
    levels, end."""
    b = 81 + 9 * n
    return (b, b + 1, b + 2, b + 2 + n, b + 18 + n, b + 24 + n, b + 24 + n + k, b + 27 + n + k,
            b + 27 + n + 2 * k)  # fmt: skip


@kernel(**_PY)
def partition_fused(A, face, ops_q, P1, P2, centre, pixel_tol, rtol, singular_rtol, ai, Fs, target,
                    positive_angles, extras, O, rank_rtol, guard, margin):  # fmt: skip
    """The partition [17]-[22] with its mechanisms [14]-[16] (partition.partition); then, when
    ``extras`` and the partition is ok, fused_rotation, visibility_thresholds for the optical
    centres O (k, 4) and (if guard) directTWO's guard with that margin on the operator
    Σ_j q_hat_sj Ĥ_j|Q the joints perform: one flat array (one array to box is cheaper than
    several), laid out as partition_layout(n) then fused_layout(n, k).

    The fused code is -1 when nothing after the partition was computed, else that of
    fused_rotation; the guard is computed only for code 0 (the caller solves a rank-deficient
    q_hat_s and guards it itself). Branch codes as control.direct.FusedBranch.

    A: (4, N) current markers; face: (K,) int indices; ops_q: (n, 4, 4); centre: marker index
    or -1; ai: (4,) plane at infinity; Fs (4, K) and target (2, 4) = (a*, A_c*): the target's
    face_side. The partition's fields (partition_layout(n)): codes (10: worst status, the three
    mechanisms' statuses, the zero-component flags of the translation and the hinge mechanisms,
    the three degenerate flags of the Partition, bad input), angles (τ, θr, θp), Q (3, n) and
    H (3, 4, 4) the scaled q_hat and Ĥ (meaningful where the status is ok), S (3, n) descending
    singular values, VL (3, n) the equilibrated kernel vectors (the basis of a mechanism that is
    not ok), vecs (5, 4) A_c, A_c*, a, a*, a_t. Bad input (out[9] = 1: shapes, face indices or
    centre out of range, fewer than 3 face markers) returns at once, and so does an eigenproblem
    that does not converge (out[9] = 2): the caller then runs the reference.
    """
    n = ops_q.shape[0]
    kc = O.shape[0]
    b0 = 81 + 9 * n  # fused_layout(n, kc)
    L = (b0, b0 + 1, b0 + 2, b0 + 2 + n, b0 + 18 + n, b0 + 24 + n, b0 + 24 + n + kc,
         b0 + 27 + n + kc, b0 + 27 + n + 2 * kc)  # fmt: skip
    out = np.empty(L[8] if extras else b0)
    for i in range(out.shape[0]):
        out[i] = 0.0
    if extras:
        out[L[0]] = -1.0
    # The partition. Codes and angles go to out[:13] at once; Q, H, S, VL, vecs are arrays of
    # their own, copied into out (partition_layout) once complete: no slices or reshapes of out
    # (each is more overloads to compile).
    N = A.shape[1]
    K = face.shape[0]
    Q = np.empty((3, n))
    H = _local3(3, 4, 4)
    S = np.empty((3, n))
    VL = np.empty((3, n))
    vecs = _local2(5, 4)
    bad = A.shape[0] != 4 or ops_q.shape[1] != 4 or ops_q.shape[2] != 4 or K < 3 or n < 1
    bad = bad or P1.shape[0] != 3 or P1.shape[1] != 4 or P2.shape[0] != 3 or P2.shape[1] != 4
    bad = bad or ai.shape[0] != 4 or Fs.shape[0] != 4 or Fs.shape[1] != K or centre >= N
    bad = bad or target.shape[0] != 2 or target.shape[1] != 4
    for k in range(K):
        if face[k] < 0 or face[k] >= N:
            bad = True
    if bad:
        out[9] = 1
        return out
    a_s = target[0]
    A_cs = target[1]
    F, a, A_c, ok = face_side(A, face, ai, centre)
    if not ok:
        out[9] = 2
        return out
    tol2 = pixel_tol * pixel_tol

    # a_t [18]: the plane of the pencil (a*, a_∞) through A_c.
    k_t = _dot(a_s, A_c) / _dot(ai, A_c)
    a_t = _local1(4)
    for i in range(4):
        a_t[i] = a_s[i] - k_t * ai[i]
    _unit(a_t)
    cos_planes = _dot(a, a_t)
    exact_parallel = 1.0 - abs(cos_planes) < _PARALLEL_PLANES
    X2 = _local1(4)
    if not exact_parallel:
        # A_c plus the hinge axis' point at infinity a ∩ a_t ∩ a_∞.
        D = _local1(4)
        _gcross(a, a_t, ai, D)
        _unit(D)
        w_c = _dot(ai, A_c)
        for i in range(4):
            X2[i] = A_c[i] / w_c + D[i]
        _unit(X2)
        if w_c < 0.0:
            for i in range(4):
                X2[i] = -X2[i]
    else:
        # The face marker farthest from A_c (the first of the farthest).
        best = -math.inf
        for k in range(K):
            s = 0.0
            for i in range(4):
                d = F[i, k] - A_c[i]
                s += d * d  # (** 2 is one more overload to compile; the same product)
            if k == 0 or s > best:
                best = s
                for i in range(4):
                    X2[i] = F[i, k]
    cc = _dot(A_c, A_cs)
    trans_zero = _pixel_gap2(P1, P2, A_c, A_cs) <= tol2
    p1 = _local1(4)
    p2 = _local1(4)
    if trans_zero:
        _copy(A_c, p1)
        _copy(A_c, p2)
    else:
        _axis_planes(A_c, A_cs, p1, p2)

    Hf = _local3(3, 4, 4)
    status = _local1(3)  # float codes: no int64 array to compile here
    rows = _local1(3)
    if not _mechanisms(ops_q, a, p1, p2, A_c, X2, rtol, singular_rtol, S, VL, Hf, status, rows):
        out[9] = 2
        return out

    hinge_zero = exact_parallel and cos_planes > 0.0
    for i in range(4):
        vecs[0, i] = A_c[i]
        vecs[1, i] = A_cs[i]
        vecs[2, i] = a[i]
        vecs[3, i] = a_s[i]
        vecs[4, i] = a_t[i]
    worst = _I0  # OK
    for i in range(3):
        if (i == 0 and trans_zero) or (i == 1 and hinge_zero):
            continue
        if status[i] == NOT_REACHABLE:
            worst = NOT_REACHABLE
        elif status[i] == SINGULAR and worst != NOT_REACHABLE:
            worst = SINGULAR
    out[0] = worst
    out[1] = status[0]
    out[2] = status[1]
    out[3] = status[2]
    out[4] = trans_zero
    out[5] = hinge_zero
    tau = 0.0
    theta_r = 0.0
    theta_p = 0.0
    if worst == OK:
        # [17]: τ on the transversal plane A_c - (A_c . A_c*) A_c* through A_c*; τ >= 0.
        tmp = _local1(4)
        if not trans_zero:
            a_cs = _local1(4)
            for i in range(4):
                a_cs[i] = A_c[i] - cc * A_cs[i]
            _mv(Hf[0], A_c, tmp)
            tau = -_dot(a_cs, A_c) / (rows[0] * _dot(a_cs, tmp))
            if tau < 0.0:
                rows[0], tau = -rows[0], -tau
        # The scaled operators and their squares.
        Hs = _local3(3, 4, 4)
        Hs2 = _local3(3, 4, 4)
        for i in range(3):
            for r in range(4):
                for c in range(4):
                    Hs[i, r, c] = Hf[i, r, c] * rows[i]
            _mm(Hs[i], Hs[i], Hs2[i])
        if not hinge_zero:
            theta_r = math.pi if exact_parallel else _hinge_angle(F, a, a_t, cos_planes, Hs[1])
        # Targets translated and hinged back [18], [22]: H_r(-θr) (I - τ Ĥt) Fs.
        sr, cr1 = math.sin(theta_r), 1.0 - math.cos(theta_r)
        M0 = _local2(4, 4)
        M1 = _local2(4, 4)
        Z = _local2(4, 4)
        for r in range(4):
            for c in range(4):
                Z[r, c] = 0.0
        _rotation_exp(-tau, 0.0, Hs[0], Z, M0)
        _rotation_exp(-sr, cr1, Hs[1], Hs2[1], M1)
        T = np.empty((4, K))
        Fr = np.empty((4, K))
        _mm(M0, Fs, T)
        _mm(M1, T, Fr)
        theta_p = _planar_angle(Hs[2], Hs2[2], F, Fr)
        # Degenerate parts, judged by the pixel motion they cause in either camera.
        sp, cp1 = math.sin(theta_p), 1.0 - math.cos(theta_p)
        _rotation_exp(sr, cr1, Hs[1], Hs2[1], M0)
        _rotation_exp(sp, cp1, Hs[2], Hs2[2], M1)
        hinge_deg = hinge_zero or _pixel_motion(P1, P2, F, M0) <= tol2
        planar_deg = _pixel_motion(P1, P2, F, M1) <= tol2
        if hinge_deg:
            theta_r = 0.0
        if planar_deg:
            theta_p = 0.0
        if positive_angles:
            if theta_r < 0.0:
                theta_r, rows[1] = -theta_r, -rows[1]
            if theta_p < 0.0:
                theta_p, rows[2] = -theta_p, -rows[2]
        out[5] = hinge_deg
        out[6] = trans_zero
        out[7] = hinge_deg
        out[8] = planar_deg
    # Q, H, S, VL, vecs into out at partition_layout(n).
    for i in range(3):
        kq = 13 + i * n
        ks = 61 + 3 * n + i * n
        for j in range(n):
            x = VL[i, j]
            q = x * rows[i]
            Q[i, j] = q
            out[kq + j] = q
            out[ks + j] = S[i, j]
            out[ks + 3 * n + j] = x
        kh = 13 + 3 * n + 16 * i
        for r in range(4):
            for c in range(4):
                h = Hf[i, r, c] * rows[i]
                H[i, r, c] = h
                out[kh + 4 * r + c] = h
    for i in range(5):
        for r in range(4):
            out[61 + 9 * n + 4 * i + r] = vecs[i, r]
    out[10] = tau
    out[11] = theta_r
    out[12] = theta_p
    if not extras or out[0] != 0.0:
        return out
    q_s, Hs, ts, code = fused_rotation(theta_r, theta_p, Q[1], H[1], Q[2], H[2], ops_q,
                                       rank_rtol)  # fmt: skip
    out[L[0]] = code
    out[L[1]] = ts
    for j in range(n):
        out[L[2] + j] = q_s[j]
    for r in range(4):
        for c in range(4):
            out[L[3] + 4 * r + c] = Hs[r, c]
    v, signs = visibility_thresholds(vecs[2], H[0], H[1], theta_r, tau, out[7] == 1.0, O)
    for i in range(6):
        out[L[4] + i] = v[i]
    for k in range(kc):
        out[L[5] + k] = signs[k]
    if guard and code == 0:
        Hj = _local2(4, 4)
        for r in range(4):
            for c in range(4):
                Hj[r, c] = 0.0
        for j in range(n):
            for r in range(4):
                for c in range(4):
                    Hj[r, c] += q_s[j] * ops_q[j, r, c]
        here, there, levels = fused_rotation_thresholds(vecs[2], Hj, H[0], tau, O, margin)
        if ts < here and ts < there:
            branch = 0  # FUSED
        else:
            hinge_here = v[2] < theta_r < v[3]
            translation = tau < v[0] or tau == 0.0
            hinge_there = translation and v[4] < theta_r < v[5]
            if hinge_here and hinge_there:
                branch = 1  # SPLIT
            elif hinge_here:
                branch = 2  # ROTATION_FIRST
            elif translation:
                branch = 3  # TRANSLATION_FIRST
            else:
                branch = 4  # UNCERTIFIED
        out[L[6]] = branch
        out[L[6] + 1] = here
        out[L[6] + 2] = there
        for k in range(kc):
            out[L[7] + k] = levels[k]
    return out


# --- the structure fit (structure_fit.MarkerStructure.fit) ----------------------------------

# structure_fit's status codes (out[0]); structure_fit.py raises its errors from them.
FIT_OK, FIT_NAN_PIXELS, FIT_SIGMA, FIT_START, FIT_PIXELS = 0, 1, 2, 3, 4
FIT_SINGULAR, FIT_UNDETERMINED, FIT_REFERENCE = 5, 6, 7


def fit_layout(N: int) -> tuple:
    """Offsets in structure_fit's output (not packed), N markers: head (code, count,
    iterations, rejected, rms), T, H, points (4, N), used (2, N), residual (2, N),
    information (6, 6), end."""
    return 0, 5, 21, 37, 37 + 4 * N, 37 + 6 * N, 37 + 8 * N, 73 + 8 * N


@kernel(**_NP_IN)
def _se3_exp(xi, T):
    """T (4, 4) = exp(ξ^) of ξ = (ω, v) (6,), Rodrigues (structure_fit.se3_exp)."""
    w0, w1, w2 = xi[0], xi[1], xi[2]
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    if t2 < 1e-16:
        a, b, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        th = math.sqrt(t2)
        s, co = math.sin(th), math.cos(th)
        a, b, c = s / th, (1.0 - co) / t2, (th - s) / (t2 * th)
    W = _local2(3, 3)
    for r in range(3):
        W[r, r] = 0.0
    W[0, 1], W[0, 2], W[1, 0], W[1, 2], W[2, 0], W[2, 1] = -w2, w1, w2, -w0, -w1, w0
    W2 = _local2(3, 3)
    _mm(W, W, W2)
    for r in range(3):
        acc = 0.0
        for k in range(3):
            x = (1.0 if r == k else 0.0) + b * W[r, k]
            acc += (x + c * W2[r, k]) * xi[3 + k]
            T[r, k] = (1.0 if r == k else 0.0) + (a * W[r, k] + b * W2[r, k])
        T[r, 3] = acc
        T[3, r] = 0.0
    T[3, 3] = 1.0


@kernel(**_NP_IN)
def _solve(A, b, x, LU, piv):
    """x = A^-1 b by LU with partial pivoting (LAPACK's dgesv: the first largest pivot);
    returns False on an exactly zero pivot (numpy's LinAlgError)."""
    n = A.shape[0]
    for r in range(n):
        piv[r] = r
        x[r] = b[r]
        for c in range(n):
            LU[r, c] = A[r, c]
    for k in range(n):
        p, big = k, abs(LU[k, k])
        for i in range(k + 1, n):
            if abs(LU[i, k]) > big:
                p, big = i, abs(LU[i, k])
        if LU[p, k] == 0.0:
            return False
        if p != k:
            for c in range(n):
                LU[k, c], LU[p, c] = LU[p, c], LU[k, c]
            x[k], x[p] = x[p], x[k]
        for i in range(k + 1, n):
            f = LU[i, k] / LU[k, k]
            LU[i, k] = f
            for c in range(k + 1, n):
                LU[i, c] -= f * LU[k, c]
            x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        acc = x[k]
        for c in range(k + 1, n):
            acc -= LU[k, c] * x[c]
        x[k] = acc / LU[k, k]
    return True


@kernel(**_NP_IN)
def _fit_linearize(T, X0, Pg, m, w, u, A, b):
    """Pixels u (2, 2, N) of the markers X0 (3, N) moved by T; J^T W J into A (6, 6), J^T W e
    into b (6,) for the left perturbation (ω, v), e = u - m; returns the cost Σ w e²
    (structure_fit.MarkerStructure._linearize). Pixels of weight 0 are left out of the sums."""
    N = X0.shape[1]
    for p in range(6):
        b[p] = 0.0
        for q in range(6):
            A[p, q] = 0.0
    J = _local1(6)
    cost = 0.0
    for i in range(N):
        X_0 = T[0, 0] * X0[0, i] + T[0, 1] * X0[1, i] + T[0, 2] * X0[2, i] + T[0, 3]
        X_1 = T[1, 0] * X0[0, i] + T[1, 1] * X0[1, i] + T[1, 2] * X0[2, i] + T[1, 3]
        X_2 = T[2, 0] * X0[0, i] + T[2, 1] * X0[1, i] + T[2, 2] * X0[2, i] + T[2, 3]
        for cam in range(2):
            o = 3 * cam
            x0 = Pg[o, 0] * X_0 + Pg[o, 1] * X_1 + Pg[o, 2] * X_2 + Pg[o, 3]
            x1 = Pg[o + 1, 0] * X_0 + Pg[o + 1, 1] * X_1 + Pg[o + 1, 2] * X_2 + Pg[o + 1, 3]
            x2 = Pg[o + 2, 0] * X_0 + Pg[o + 2, 1] * X_1 + Pg[o + 2, 2] * X_2 + Pg[o + 2, 3]
            inv3 = 1.0 / x2
            u[cam, 0, i] = x0 * inv3
            u[cam, 1, i] = x1 * inv3
            wc = w[cam, i]
            if wc == 0.0:
                continue
            for a in range(2):
                ua = u[cam, a, i]
                e = ua - m[cam, a, i]
                cost += wc * e * e
                r0 = (Pg[o + a, 0] - ua * Pg[o + 2, 0]) * inv3
                r1 = (Pg[o + a, 1] - ua * Pg[o + 2, 1]) * inv3
                r2 = (Pg[o + a, 2] - ua * Pg[o + 2, 2]) * inv3
                J[0] = X_1 * r2 - X_2 * r1
                J[1] = X_2 * r0 - X_0 * r2
                J[2] = X_0 * r1 - X_1 * r0
                J[3], J[4], J[5] = r0, r1, r2
                for p in range(6):
                    wj = wc * J[p]
                    b[p] += wj * e
                    for q in range(p, 6):
                        A[p, q] += wj * J[q]
    for p in range(6):
        for q in range(p):
            A[p, q] = A[q, p]
    return cost


@kernel(**_NP_IN)
def _kabsch(X0, idx, K, X, T):
    """T (4, 4) the rigid motion minimizing Σ |R X0[:, idx_j] + t - X[:, j]|² (j < K; X0 (3, N),
    X (3, K)) (structure_fit.kabsch): the SVD of the cross-covariance by one-sided Jacobi, the
    singular vector of the smallest singular value completed as the cross product of the two
    others (defined when the points are coplanar too)."""
    c0 = _local1(3)  # (np.empty and loops: np.zeros is two more overloads to compile here)
    c = _local1(3)
    H = _local2(3, 3)
    for r in range(3):
        c0[r] = 0.0
        c[r] = 0.0
        for q in range(3):
            H[r, q] = 0.0
    for j in range(K):
        for r in range(3):
            c0[r] += X0[r, idx[j]]
            c[r] += X[r, j]
    for r in range(3):
        c0[r] /= K
        c[r] /= K
    for j in range(K):
        for r in range(3):
            d = X[r, j] - c[r]
            for s in range(3):
                H[r, s] += d * (X0[s, idx[j]] - c0[s])
    V = _local2(3, 3)
    _eye(V)
    _svd_columns(H, V)  # H <- U S
    s = _local1(3)
    for k in range(3):
        s[k] = math.sqrt(H[0, k] * H[0, k] + H[1, k] * H[1, k] + H[2, k] * H[2, k])
    km = _I0
    for k in range(1, 3):
        if s[k] < s[km]:
            km = k
    ka = 1 if km == 0 else 0  # the two others, ascending (scalars: no tuple to iterate)
    kb = 1 if km == 2 else 2
    U = _local2(3, 3)
    inv_a = 1.0 / s[ka]
    inv_b = 1.0 / s[kb]
    for r in range(3):
        U[r, ka] = H[r, ka] * inv_a
        U[r, kb] = H[r, kb] * inv_b
    U[0, km] = U[1, ka] * U[2, kb] - U[2, ka] * U[1, kb]
    U[1, km] = U[2, ka] * U[0, kb] - U[0, ka] * U[2, kb]
    U[2, km] = U[0, ka] * U[1, kb] - U[1, ka] * U[0, kb]
    det_u = (U[0, 0] * (U[1, 1] * U[2, 2] - U[1, 2] * U[2, 1])
             - U[0, 1] * (U[1, 0] * U[2, 2] - U[1, 2] * U[2, 0])
             + U[0, 2] * (U[1, 0] * U[2, 1] - U[1, 1] * U[2, 0]))  # fmt: skip
    det_v = (V[0, 0] * (V[1, 1] * V[2, 2] - V[1, 2] * V[2, 1])
             - V[0, 1] * (V[1, 0] * V[2, 2] - V[1, 2] * V[2, 0])
             + V[0, 2] * (V[1, 0] * V[2, 1] - V[1, 1] * V[2, 0]))  # fmt: skip
    d = 1.0 if det_u * det_v >= 0.0 else -1.0
    for r in range(3):
        for q in range(3):
            T[r, q] = U[r, ka] * V[q, ka] + U[r, kb] * V[q, kb] + d * U[r, km] * V[q, km]
    for r in range(3):
        T[r, 3] = c[r] - (T[r, 0] * c0[0] + T[r, 1] * c0[1] + T[r, 2] * c0[2])
        T[3, r] = 0.0
    T[3, 3] = 1.0


@kernel(**_NP_IN)
def _fit_start(P1, P2, G, X0, m1, m2, use, T):
    """The triangulated start (structure_fit.MarkerStructure.start) into T; returns the number
    of markers it used (fewer than 3: no start)."""
    N = m1.shape[1]
    idx = np.empty(N, np.int64)
    X = np.empty((3, N))
    Xp = _local2(4, 1)
    A, LU, V = _local2(4, 4), _local2(4, 4), _local2(4, 4)
    w, v, x1, x2 = _local1(4), _local1(4), _local1(3), _local1(3)
    Y = _local1(4)
    both = _I0
    for i in range(N):
        if use[0, i] and use[1, i]:
            both += 1
    # int64 from the start: a literal 0 would have type inference compile _kabsch once more for
    # K's first type, Literal[int](0), before the loop widens it.
    K = _I0
    for i in range(N):
        if not (use[0, i] and use[1, i]):
            continue
        if both >= 3:
            res = _triangulate_point(P1, P2, m1[0, i], m1[1, i], m2[0, i], m2[1, i], Xp, 0, A, LU,
                                     V, w, v, x1, x2)  # fmt: skip
            if not res <= 3.0:  # structure_fit.OUTLIER_PX
                continue
            for r in range(4):
                acc = 0.0
                for k in range(4):
                    acc += G[r, k] * Xp[k, 0]
                Y[r] = acc
            for r in range(3):
                X[r, K] = Y[r] / Y[3]
        idx[K] = i
        K += 1
    if K >= 3:
        _kabsch(X0, idx, K, X, T)
    return K


@kernel(**_NP_IN)
def _fit_lm(T, X0, Pg, m, w, rows, max_iterations, u, A, b, Tn, un, An, bn, S, delta, E, LU,
            piv, ev, EV):  # fmt: skip
    """Levenberg-Marquardt on T in place (structure_fit.MarkerStructure._levenberg_marquardt);
    u, A: the pixels and J^T W J at the end. Returns (code, iterations)."""
    N = X0.shape[1]
    cost = _fit_linearize(T, X0, Pg, m, w, u, A, b)
    mu = 1e-3
    it = _I0
    while it < max_iterations:
        it += 1
        tr = 0.0
        for p in range(6):
            tr += A[p, p]
        floor = 1e-12 * _pymax(tr, 1e-300)
        for p in range(6):
            for q in range(6):
                S[p, q] = A[p, q]
            S[p, p] = A[p, p] + mu * _pymax(A[p, p], floor)
        if not _solve(S, b, delta, LU, piv):
            return FIT_SINGULAR, it
        for p in range(6):
            delta[p] = -delta[p]
        _se3_exp(delta, E)
        _mm(E, T, Tn)
        cost_new = _fit_linearize(Tn, X0, Pg, m, w, un, An, bn)
        if cost_new <= cost:
            step = 0.0
            for i in range(N):
                if not rows[i]:
                    continue
                for cam in range(2):
                    for a in range(2):
                        d = abs(un[cam, a, i] - u[cam, a, i])
                        if step == step and (d > step or d != d):  # np.max: NaN wins
                            step = d
            for r in range(4):
                for c in range(4):
                    T[r, c] = Tn[r, c]
            for i in range(N):
                for cam in range(2):
                    for a in range(2):
                        u[cam, a, i] = un[cam, a, i]
            for p in range(6):
                b[p] = bn[p]
                for q in range(6):
                    A[p, q] = An[p, q]
            cost = cost_new
            mu = _pymax(mu / 3.0, 1e-9)
            if step < 1e-3:  # structure_fit.STEP_TOL_PX
                break
        else:
            mu *= 4.0
            if mu > 1e8:
                break
    if not _eigh(A, ev, EV):
        return FIT_REFERENCE, it
    if not ev[0] > 1e-12 * ev[5]:
        return FIT_UNDETERMINED, it
    return FIT_OK, it


@kernel(**_NP)
def structure_fit(P1, P2, G, G_inv, Pg, X0, M_home, modelled, m1, m2, valid1, valid2, sigma,
                  T0, has_T0, outlier_px, max_iterations, packed, t_capture):  # fmt: skip
    """The marker structure's displacement fitted to both images (structure_fit.MarkerStructure
    .fit, same steps and rejections), one flat array.

    P1, P2 (3, 4); G, G_inv (4, 4) the upgrade and its inverse; Pg (6, 4) the cameras of the G
    frame stacked; X0 (3, N) the markers at home in the G frame (0 where not modelled); M_home
    (4, N) (0 where not modelled); modelled (N,) bool; m1, m2 (2, N) pixels; valid1, valid2 (N,)
    bool; sigma (2, N), or (1, 1) for one value; T0 (4, 4) the start when has_T0.

    packed False: the fit's fields at fit_layout(N) (code FIT_OK or the error's code; count: the
    markers or pixels of a FIT_START or FIT_PIXELS error); NaN pixels marked valid are an error.
    packed True (the reconstruction's points): a pixel is used where valid and finite, and the
    result is the points vector [M (4 N, marker-major), valid (N), t_capture] of the markers used
    by both cameras; when the fit fails, [code] (one entry: the caller then triangulates, as
    stereo.reconstruct_points; calling triangulate from here would add its compilation to this
    kernel's); empty when the reference must decide (an eigenproblem that does not converge).
    """
    N = m1.shape[1]
    shapes = m1.shape[0] == 2 and m2.shape[0] == 2 and m2.shape[1] == N and N > 0
    shapes = shapes and valid1.shape[0] == N and valid2.shape[0] == N
    shapes = shapes and modelled.shape[0] == N and X0.shape[0] == 3 and X0.shape[1] == N
    shapes = shapes and M_home.shape[0] == 4 and M_home.shape[1] == N
    shapes = shapes and P1.shape[0] == 3 and P1.shape[1] == 4 and P2.shape[0] == 3
    shapes = shapes and P2.shape[1] == 4 and Pg.shape[0] == 6 and Pg.shape[1] == 4
    shapes = shapes and G.shape[0] == 4 and G.shape[1] == 4 and G_inv.shape[0] == 4
    shapes = shapes and G_inv.shape[1] == 4 and T0.shape[0] == 4 and T0.shape[1] == 4
    one = sigma.shape[0] == 1 and sigma.shape[1] == 1
    if not (shapes and (one or (sigma.shape[0] == 2 and sigma.shape[1] == N))):
        return np.empty(0)  # the caller runs the reference
    L = (0, 5, 21, 37, 37 + 4 * N, 37 + 6 * N, 37 + 8 * N, 73 + 8 * N)  # fit_layout(N)
    out = np.empty(L[7])
    for i in range(L[7]):
        out[i] = 0.0
    use = np.empty((2, N), np.bool_)
    m = np.empty((2, 2, N))
    code = _I0  # FIT_OK
    count = _I0
    for i in range(N):
        for cam in range(2):
            mc = m1 if cam == 0 else m2
            vc = valid1 if cam == 0 else valid2
            m[cam, 0, i] = mc[0, i]
            m[cam, 1, i] = mc[1, i]
            finite = math.isfinite(mc[0, i]) and math.isfinite(mc[1, i])
            use[cam, i] = vc[i] and modelled[i] and (finite or not packed)
            if use[cam, i] and not finite:
                code = FIT_NAN_PIXELS
    weight = np.empty((2, N))
    for cam in range(2):
        for i in range(N):
            s = sigma[0, 0] if one else sigma[cam, i]
            if use[cam, i] and not (math.isfinite(s) and s > 0.0) and code == FIT_OK:
                code = FIT_SIGMA
            weight[cam, i] = 1.0 / (s * s) if s != 0.0 else math.inf
    T = _local2(4, 4)
    if code == FIT_OK:
        if has_T0:
            for r in range(4):
                for c in range(4):
                    T[r, c] = T0[r, c]
        else:
            count = _fit_start(P1, P2, G, X0, m1, m2, use, T)
            if count < 3:
                code = FIT_START
    u, A, b = np.empty((2, 2, N)), _local2(6, 6), _local1(6)
    un, An, bn = np.empty((2, 2, N)), _local2(6, 6), _local1(6)
    Tn, S, E = _local2(4, 4), _local2(6, 6), _local2(4, 4)
    delta, LU, piv = _local1(6), _local2(6, 6), np.empty(6, np.int64)
    ev, EV = _local1(6), _local2(6, 6)
    mz = np.empty((2, 2, N))
    w = np.empty((2, N))
    rows = np.empty(N, np.bool_)
    miss = np.empty((2, N))
    rejected = _I0
    iterations = _I0
    while code == FIT_OK:
        used = _I0
        for i in range(N):
            rows[i] = use[0, i] or use[1, i]
            for cam in range(2):
                if use[cam, i]:
                    used += 1
                w[cam, i] = weight[cam, i] if use[cam, i] else 0.0
                for a in range(2):
                    mz[cam, a, i] = m[cam, a, i] if use[cam, i] else 0.0
        if used < 4:  # structure_fit.MIN_PIXELS
            code, count = FIT_PIXELS, used
            break
        code, iterations = _fit_lm(T, X0, Pg, mz, w, rows, max_iterations, u, A, b, Tn, un, An,
                                   bn, S, delta, E, LU, piv, ev, EV)  # fmt: skip
        if code != FIT_OK:
            break
        wc, wi, worst = _I1M, _I1M, -1.0
        for cam in range(2):
            for i in range(N):
                d0 = u[cam, 0, i] - m[cam, 0, i]
                d1 = u[cam, 1, i] - m[cam, 1, i]
                x = math.sqrt(d0 * d0 + d1 * d1)
                miss[cam, i] = x
                # np.argmax of the used misses: the first NaN, else the first largest
                if use[cam, i] and worst == worst and (x > worst or x != x):
                    wc, wi, worst = cam, i, x
        if worst <= outlier_px:
            break
        use[wc, wi] = False
        rejected += 1
    if code == FIT_REFERENCE:
        return np.empty(0)
    if packed and code != FIT_OK:
        res = np.empty(1)  # the caller triangulates (not here: compile time)
        res[0] = code
        return res
    out[0] = code
    out[1] = count
    if code != FIT_OK:
        return out
    GT = _local2(4, 4)
    H = _local2(4, 4)
    _mm(G_inv, T, GT)
    _mm(GT, G, H)
    M = _local1(4)
    Mh = _local1(4)
    if packed:
        res = np.empty(5 * N + 1)
        for i in range(N):
            ok = use[0, i] and use[1, i]
            res[4 * N + i] = 1.0 if ok else 0.0
            for r in range(4):
                res[4 * i + r] = math.nan
            if ok:
                for r in range(4):
                    Mh[r] = M_home[r, i]
                _mv(H, Mh, M)
                z = P1[2, 0] * M[0] + P1[2, 1] * M[1] + P1[2, 2] * M[2] + P1[2, 3] * M[3]
                k = math.copysign(1.0 / math.sqrt(_dot(M, M)), z)
                for r in range(4):
                    res[4 * i + r] = M[r] * k
        res[5 * N] = t_capture
        return res
    out[2] = iterations
    out[3] = rejected
    acc = 0.0
    for cam in range(2):
        for i in range(N):
            if use[cam, i]:
                acc += miss[cam, i] * miss[cam, i]
            out[L[4] + cam * N + i] = 1.0 if use[cam, i] else 0.0
            out[L[5] + cam * N + i] = miss[cam, i] if modelled[i] else math.nan
    used = _I0
    for cam in range(2):
        for i in range(N):
            if use[cam, i]:
                used += 1
    out[4] = math.sqrt(acc / used / 2.0)
    for r in range(4):
        for c in range(4):
            out[L[1] + 4 * r + c] = T[r, c]
            out[L[2] + 4 * r + c] = H[r, c]
    for i in range(N):
        for r in range(4):
            Mh[r] = M_home[r, i]
        _mv(H, Mh, M)
        z = P1[2, 0] * M[0] + P1[2, 1] * M[1] + P1[2, 2] * M[2] + P1[2, 3] * M[3]
        k = math.copysign(1.0 / math.sqrt(_dot(M, M)), z)
        for r in range(4):
            out[L[3] + r * N + i] = M[r] * k if modelled[i] else math.nan
    for p in range(6):
        for q in range(6):
            out[L[6] + 6 * p + q] = A[p, q]
    return out
