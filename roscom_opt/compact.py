"""The maps' generic linear algebra in the compact form: MX calls of Functions emitted once.

Unrolled into SX, the semi-definite Cholesky factorisations and their solves are O(m^3) and
O(m^2 k) instructions of straight-line code and the polar iterations O(nz k^2), and gcc's time
on one huge function grows faster than its size (``docs/architecture.md``, item 12). Here each
factorisation, solve, projection and polar decomposition is a Function of its own, emitted once
however often a map calls it, in one of two shapes by size:

- small (``KERNEL_UNROLLED_MAX``, ``POLAR_UNROLLED_MAX``): unrolled SX, the fastest code;
- large: a loop. The factorisation is a chain of calls of one right-looking step on the lower
  triangle of the Schur complement, kept with its current pivot at ``(0, 0)`` (the step shifts it
  up and left and pads with zeros, so that one fixed-size step serves every column); forward and
  back substitution are chains of one row each over the packed columns; products are ``ca.mtimes``
  on MX, which generate as sparse-aware loops. The steps are SX up to ``STEP_UNROLLED_MAX``.

The rules are the unrolled ones (``tangent.py``): the pivot floor, the smallest-pivot damping of
:class:`~roscom_opt.tangent.DampedPseudoInverse`, four Newton-Schulz iterations, the box share.
Only the order of the round-off differs, and where few rows meet a large basis (``rowspace``) the
iterations run on ``m x m`` matrices: the same iterates for an orthonormal previous basis.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca

from . import kernels
from .tangent import _PIVOT_FLOOR, POLAR_ITERATIONS, box_share_sym, cholesky_solve_sym, cholesky_sym


# A step of at most this many multiply-adds is unrolled SX (fastest); a larger one is MX, a loop:
# with the 5050 multiply-adds of 100 rows' step as SX, gcc -O2 took 96 s on 7 joints x 100 rows
# (the layer's Functions, measured while writing this module); as MX, 5 s. With 2500 here, 70 rows' step
# (2415, 360 kB of C) and a 5254-multiply-add solve kernel took 45 s (benchmarks/scaling.py).
STEP_UNROLLED_MAX = 1024
# A whole factorisation, solve or polar decomposition of at most this many multiply-adds is one
# unrolled SX Function, emitted once and called wherever the map needs it: straight-line code is
# the fastest, but gcc's time grows faster than a function's size: with 16000 here, 7 joints x 35
# rows took 54 s and 933 MB to compile (benchmarks/scaling.py), with 5000, 7 s and 190 MB; with
# 5000, 50 joints x 10 rows took 30.5 s, 320 kB of its C in two kernels of 4.8k and 5k.
KERNEL_UNROLLED_MAX = 4000
# The polar kernel's own limit: the 7-joint arm's is 4900 multiply-adds, most of its map's
# arithmetic, which MX products run slower than straight-line code.
POLAR_UNROLLED_MAX = 5000
# A low-rank kernel's definition (what the interpreted path evaluates, and what CasADi's MX common
# subexpression elimination and code generation walk before kernels.substitute replaces its C) of at
# most this many instructions is one SX expression; larger, a chain of MX calls of its per-row step.
# Each walk costs time in the definition's size: at 50 joints x 100 rows, with the 2.5M-instruction
# projection as SX, the velocity map's cse took 11 s and its code generation 9 s of a 29 s set-up, and
# 0.3 s each as chains (benchmarks/build_profile.py, with and without --definition-limit).
DEFINITION_UNROLLED_MAX = 50000
# Rows per joint above which the pseudo-inverse takes the low-rank form (``lowrank``).
LOWRANK_ROWS_PER_JOINT = 3
# A row of the low-rank factor joins its block (``_lowrank_factor``) where ``d_j + damping`` exceeds this share of
# ``1 + |u_j|^2``: each block row then adds at most ``1 / BLOCK_THRESHOLD`` to the condition of ``G``, so that
# ``G^{-1}``'s round-off stays near ``m * 1e-12`` of its scale at 100 rows; a row nearer its bound is held.
BLOCK_THRESHOLD = 1e-4


def thresholds() -> tuple[float, ...]:
    """The size limits that choose this module's code and the thresholds in its numbers; a built map's cache key
    must hold them."""
    return (STEP_UNROLLED_MAX, KERNEL_UNROLLED_MAX, POLAR_UNROLLED_MAX, LOWRANK_ROWS_PER_JOINT, DEFINITION_UNROLLED_MAX,
            BLOCK_THRESHOLD, SLACK_PRODUCT_UNROLLED_MAX)


def _step_type(multiply_adds: int):
    return ca.SX if multiply_adds <= STEP_UNROLLED_MAX else ca.MX


@lru_cache(maxsize=None)
def _factor_step(m: int) -> ca.Function:
    """One column of the factorisation: (lower-triangular Schur complement) -> (the next one, packed column).

    Packed column ``j`` holds ``L[j, j], L[j+1, j], ..., L[m-1, j]`` and then zeros.
    """
    T = _step_type(m * m // 2)
    S = T.sym("S", ca.Sparsity.lower(m))
    d = S[0, 0]
    kept = d > _PIVOT_FLOOR
    pivot = ca.sqrt(ca.fmax(d, _PIVOT_FLOOR))
    col = ca.vertcat(ca.if_else(kept, S[1:, 0] / pivot, T.zeros(m - 1)), 0.0) if m > 1 else T.zeros(1)
    shifted = ca.project(ca.diagcat(S[1:, 1:], T.zeros(1, 1)), ca.Sparsity.lower(m)) if m > 1 else T.zeros(1, 1)
    # Only the lower triangle is formed: mac keeps the sparsity of its accumulator.
    nxt = ca.project(ca.mac(-col, col.T, shifted), ca.Sparsity.lower(m))
    packed = ca.vertcat(pivot, col[:m - 1]) if m > 1 else pivot
    return ca.Function(f"chol_step_{m}", [S], [nxt, packed], ["S"], ["S_next", "L_col"])


@lru_cache(maxsize=None)
def _forward_step(m: int, k: int) -> ca.Function:
    """One row of forward substitution ``L Y = B``: (B, packed column) -> (B updated and shifted, y^T)."""
    T = _step_type(m * k)
    B = T.sym("B", m, k)
    col = T.sym("L_col", m)
    y = B[0, :] / col[0]
    nxt = ca.vertcat(B[1:, :] - ca.mtimes(_below(col), y), T.zeros(1, k))
    return ca.Function(f"forward_step_{m}_{k}", [B, col], [nxt, y.T], ["B", "L_col"], ["B_next", "y"])


@lru_cache(maxsize=None)
def _backward_step(m: int, k: int) -> ca.Function:
    """One row of back substitution ``L^T X = Y``, last row first: (rows solved, packed column, y) -> (.., x^T).

    The state holds the rows already solved, nearest first, so that row ``i`` needs only its own
    packed column: ``x_i = (y_i - L[i+1:, i] . X[i+1:]) / L[i, i]``.
    """
    T = _step_type(m * k)
    X = T.sym("X", m, k)
    col = T.sym("L_col", m)
    y = T.sym("y", k)
    x = (y.T - ca.mtimes(_below(col).T, X[:m - 1, :])) / col[0]
    nxt = ca.vertcat(x, X[:m - 1, :])
    return ca.Function(f"backward_step_{m}_{k}", [X, col, y], [nxt, x.T], ["X", "L_col", "y"], ["X_next", "x"])


def _below(col):
    """The entries below the pivot of a packed column, as a column (also when there are none)."""
    return ca.reshape(col[1:], col.numel() - 1, 1)


def _packed(L: ca.SX) -> ca.SX:
    m = L.size1()
    out = ca.SX.zeros(m, m)
    for j in range(m):
        for a in range(m - j):
            out[a, j] = L[j + a, j]
    return out


def _unpacked(packed: ca.SX) -> ca.SX:
    m = packed.size1()
    L = ca.SX.zeros(m, m)
    for j in range(m):
        for a in range(m - j):
            L[j + a, j] = packed[a, j]
    return L


@lru_cache(maxsize=None)
def _factor(m: int) -> ca.Function:
    """(lower triangle of A) -> (packed factor, m x m: column j is packed column j; smallest pivot).

    Small enough (``KERNEL_UNROLLED_MAX``), it is the unrolled :func:`tangent.cholesky_sym` itself.

    A chain of calls of one step, not a ``mapaccum``: CasADi's mapaccum keeps every intermediate
    state as an output (here ``m`` Schur complements, m^3/2 numbers), where a chain of calls lets
    the generated code reuse one work vector. Its own Function, so that its ``m`` calls are
    emitted once however often a map factorises.
    """
    if m ** 3 // 6 <= KERNEL_UNROLLED_MAX:
        A = ca.SX.sym("A", ca.Sparsity.lower(m))
        L, smallest = cholesky_sym(A)
        return ca.Function(f"chol_{m}", [A], [_packed(L), smallest], ["A"], ["L", "smallest_pivot"])
    step = _factor_step(m)
    A = ca.MX.sym("A", ca.Sparsity.lower(m))
    S, cols = A, []
    for _ in range(m):
        S, col = step(S)
        cols.append(col)
    packed = ca.horzcat(*cols)
    return ca.Function(f"chol_{m}", [A], [packed, ca.mmin(packed[0, :])], ["A"], ["L", "smallest_pivot"])


@lru_cache(maxsize=None)
def _solve(m: int, k: int) -> ca.Function:
    """(packed factor, B) -> X with ``L L^T X = B``; unrolled (:func:`tangent.cholesky_solve_sym`) when small."""
    if m * m * k <= KERNEL_UNROLLED_MAX:
        L, B = ca.SX.sym("L", m, m), ca.SX.sym("B", m, k)
        return ca.Function(f"chol_solve_{m}_{k}", [L, B], [cholesky_solve_sym(_unpacked(L), B)], ["L", "B"], ["X"])
    forward, backward = _forward_step(m, k), _backward_step(m, k)
    L, B = ca.MX.sym("L", m, m), ca.MX.sym("B", m, k)
    cols = ca.horzsplit(L)
    state, ys = B, []
    for col in cols:
        state, y = forward(state, col)
        ys.append(y)
    state, xs = ca.MX.zeros(m, k), []
    for col, y in zip(reversed(cols), reversed(ys)):
        state, x = backward(state, col, y)
        xs.append(x)
    return ca.Function(f"chol_solve_{m}_{k}", [L, B], [ca.horzcat(*reversed(xs)).T], ["L", "B"], ["X"])


def cholesky(A: ca.MX) -> tuple[ca.MX, ca.MX]:
    """Packed lower Cholesky factor (see :func:`_factor_step`) of symmetric PSD ``A`` and its smallest pivot."""
    m = A.size1()
    return _factor(m)(ca.project(ca.densify(A), ca.Sparsity.lower(m)))


def cholesky_solve(packed: ca.MX, B: ca.MX) -> ca.MX:
    """Solve ``L L^T X = B`` for the packed factor ``L`` (B may have several columns)."""
    return _solve(*B.shape)(packed, ca.densify(B))


def _key(sp: ca.Sparsity) -> tuple:
    return sp.size1(), sp.size2(), tuple(sp.colind()), tuple(sp.row())


def _from_key(key: tuple) -> ca.Sparsity:
    m, n, colind, row = key
    return ca.Sparsity(m, n, list(colind), list(row))


def _kernel_type(multiply_adds: int):
    return ca.SX if multiply_adds <= KERNEL_UNROLLED_MAX else ca.MX


@lru_cache(maxsize=None)
def _gram_factor(key: tuple) -> ca.Function:
    """(J, damping) -> (packed factor of ``J J^T + damping I``, its smallest pivot), for J of this sparsity."""
    sp = _from_key(key)
    m = sp.size1()
    T = _kernel_type(sp.nnz() * m + m ** 3 // 6)
    J, damping = T.sym("J", sp), T.sym("damping")
    A = ca.mtimes(J, J.T) + damping * ca.DM.eye(m)
    if T is ca.SX:
        L, smallest = cholesky_sym(A)
        L = _packed(L)
    else:
        L, smallest = cholesky(A)
    return ca.Function(f"gram_factor_{m}", [J, damping], [L, smallest], ["J", "damping"], ["L", "smallest_pivot"])


@lru_cache(maxsize=None)
def _apply(key: tuple, k: int) -> ca.Function:
    """(J, packed factor of J J^T + damping I, B) -> ``J^T (L L^T)^{-1} B``, for J of this sparsity."""
    sp = _from_key(key)
    m = sp.size1()
    T = _kernel_type((sp.nnz() + m * m) * k)
    J, L, B = T.sym("J", sp), T.sym("L", m, m), T.sym("B", m, k)
    X = cholesky_solve_sym(_unpacked(L), B) if T is ca.SX else cholesky_solve(L, B)
    return ca.Function(f"pinv_apply_{m}_{k}", [J, L, B], [ca.mtimes(J.T, X)], ["J", "L", "B"], ["out"])


@lru_cache(maxsize=None)
def _project(key: tuple, k: int) -> ca.Function:
    """(J, packed factor, N_prev) -> ``N_prev - J^+ J N_prev``, the previous basis on the new null space."""
    sp = _from_key(key)
    m, nz = sp.size1(), sp.size2()
    T = _kernel_type((2 * sp.nnz() + m * m) * k)
    J, L, N_prev = T.sym("J", sp), T.sym("L", m, m), T.sym("N_prev", nz, k)
    JN = ca.mtimes(J, N_prev)
    X = cholesky_solve_sym(_unpacked(L), JN) if T is ca.SX else cholesky_solve(L, JN)
    return ca.Function(f"project_{m}_{k}", [J, L, N_prev], [N_prev - ca.mtimes(J.T, X)], ["J", "L", "N_prev"], ["X"])



def lowrank(m: int, n: int) -> bool:
    """Whether ``J J^T = U U^T + diag(d)`` (``m`` rows, ``U`` with ``n`` columns) is factored in its
    low-rank form (``m n^2`` multiply-adds, hand-written C) rather than as a dense ``m x m`` matrix
    (``m^2 nz / 2 + m^3 / 6``): with more than ``LOWRANK_ROWS_PER_JOINT`` rows per joint, or with more rows
    than joints where the dense factor would not be one unrolled kernel (its MX loops are the slow part)."""
    dense = (m * n + m) * m + m ** 3 // 6
    return m > LOWRANK_ROWS_PER_JOINT * n or (m > n and dense > KERNEL_UNROLLED_MAX)


def _definition_type(instructions: int):
    """SX for a kernel's definition of at most ``DEFINITION_UNROLLED_MAX`` instructions, else MX (a chain of calls)."""
    return ca.SX if instructions <= DEFINITION_UNROLLED_MAX else ca.MX


@lru_cache(maxsize=None)
def _spd_inverse(n: int) -> ca.Function:
    """(G) -> G^{-1} for symmetric ``G >= I``: its lower Cholesky factor ``R``, ``Z = R^{-1}``, then ``Z^T Z`` (lower
    triangle, mirrored); every sum a dot product in index order. No pivot floor: every pivot is at least 1.
    C: ``rk_spd_inverse``, the same loops."""
    G = ca.SX.sym("G", n, n)
    R = ca.SX.zeros(n, n)
    for j in range(n):
        R[j, j] = ca.sqrt(G[j, j] - ca.dot(R[j, :j], R[j, :j])) if j else ca.sqrt(G[0, 0])
        for i in range(j + 1, n):
            R[i, j] = ((G[i, j] - ca.dot(R[i, :j], R[j, :j])) if j else G[i, 0]) / R[j, j]
    Z = ca.SX.zeros(n, n)
    for c in range(n):
        Z[c, c] = 1.0 / R[c, c]
        for i in range(c + 1, n):
            Z[i, c] = -ca.dot(R[i, c:i], Z[c:i, c].T) / R[i, i]
    out = ca.SX.zeros(n, n)
    for j in range(n):
        for i in range(j, n):
            out[i, j] = out[j, i] = ca.dot(Z[i:, i], Z[i:, j])
    return ca.Function(f"spd_inverse_{n}", [G], [out], ["G"], ["G_inverse"])


@lru_cache(maxsize=None)
def _lowrank_factor_row(n: int) -> ca.Function:
    """One row of :func:`_lowrank_factor`'s chain: (M_j, u_j, dl_j, blocked_j) -> (M_{j+1}, [w_j; c_j; blocked_j], pivot)
    with ``dl_j = d_j + damping``; a row of the block (``blocked_j``) leaves ``M`` as it is (``w_j = 0``), and
    ``c_j`` is its ``dl_j``, else the pivot ``p_j``."""
    M, u, dl, blocked = ca.SX.sym("M", n, n), ca.SX.sym("u", n), ca.SX.sym("dl"), ca.SX.sym("blocked")
    v = ca.mtimes(M, u)
    pivot2 = dl + ca.dot(u, v)
    p = ca.sqrt(ca.fmax(pivot2, _PIVOT_FLOOR))
    w = ca.if_else(ca.logic_and(pivot2 > _PIVOT_FLOOR, ca.logic_not(blocked)), v / p, ca.SX.zeros(n))
    column = ca.vertcat(w, ca.if_else(blocked, dl, p), blocked)
    pivot = ca.if_else(blocked, ca.sqrt(dl), p)
    return ca.Function(f"lowrank_factor_row_{n}", [M, u, dl, blocked], [M - ca.mtimes(w, w.T), column, pivot],
                       ["M", "u", "dl", "blocked"], ["M_next", "F_col", "pivot"])


def _block_weights(UT, dl):
    """(which rows the block takes, ``1 / dl`` on them and 0 elsewhere), rows as columns of ``U^T``."""
    norms = ca.sum1(UT * UT).T
    blocked = dl > BLOCK_THRESHOLD * (1.0 + norms)
    return blocked, ca.if_else(blocked, 1.0 / dl, type(dl).zeros(dl.numel()))


@lru_cache(maxsize=None)
def _lowrank_factor(m: int, n: int) -> ca.Function:
    """(U^T, d, damping) -> (F, smallest pivot): the factor of ``A = U U^T + diag(d) + damping I`` (``U`` is ``m x n``).

    The rows whose ``dl_j = d_j + damping`` exceeds ``BLOCK_THRESHOLD (1 + |u_j|^2)`` (most rows, most of the
    time: their slack keeps them off their bound) are eliminated first, as one block: Woodbury's identity needs
    only ``G = I + sum_block u_j u_j^T / dl_j`` (``n x n``, ``G >= I``) and its inverse. The other rows (on or
    near their bound, and the equality rows) then meet the Schur complement ``U_H G^{-1} U_H^T + diag(dl_H)``,
    factored row by row as the dense factor runs: with ``M_0 = G^{-1}``, ``v = M_j u_j``, the pivot is
    ``p_j = sqrt(dl_j + u_j . v)``, ``w_j = v / p_j`` and ``M_{j+1} = M_j - w_j w_j^T``; a pivot at or below the
    floor drops its column as it does there. The block is ``m n^2`` independent multiply-adds instead of a chain
    of ``m`` dependent rows; the chain is as long as the rows that are held.

    ``F`` (``n + 2`` rows) holds ``[w_j; c_j; blocked_j]`` in column ``j < m`` (``c_j``: ``dl_j`` in the block,
    else ``p_j``) and ``G^{-1}`` in its first ``n`` rows after them. The smallest pivot is the chain's smallest
    and ``sqrt(dl_j)`` for the block's rows (a lower bound of their pivots, and at least ``sqrt(BLOCK_THRESHOLD)``):
    the rank is lost only in the chain. C: ``rk_lowrank_factor``.
    """
    T = _definition_type(3 * m * n * n)
    UT, d, damping = T.sym("UT", n, m), T.sym("d", m), T.sym("damping")
    dl = d + damping
    blocked, weight = _block_weights(UT, dl)
    G = T(ca.DM.eye(n)) + ca.mtimes(UT * ca.repmat(weight.T, n, 1), UT.T)
    M0 = _spd_inverse(n)(G)
    row = _lowrank_factor_row(n)
    M, columns, pivots = M0, [], []
    for j in range(m):
        M, column, pivot = row(M, UT[:, j], dl[j], blocked[j])
        columns.append(column)
        pivots.append(pivot)
    F = ca.horzcat(*columns, ca.vertcat(M0, T.zeros(2, n)))
    return kernels.function("lowrank_factor", (m, n), [UT, d, damping], [F, ca.mmin(ca.vertcat(*pivots))],
                            ["UT", "d", "damping"], ["F", "smallest_pivot"])


@lru_cache(maxsize=None)
def _lowrank_substitution_row(n: int, k: int) -> ca.Function:
    """One row of either substitution of :func:`_lowrank_solve`: (s, a_j, c_j, p_j, b_j) -> (s + c_j x_j, x_j)
    with ``x_j = (b_j - a_j . s) / p_j``: forward ``(t, u_j, w_j)``, backward ``(r, w_j, u_j)``."""
    s, a, c, p, b = ca.SX.sym("s", n, k), ca.SX.sym("a", n), ca.SX.sym("c", n), ca.SX.sym("p"), ca.SX.sym("b", 1, k)
    x = (b - ca.mtimes(a.T, s)) / p
    return ca.Function(f"lowrank_substitution_row_{n}_{k}", [s, a, c, p, b], [s + ca.mtimes(c, x), x],
                       ["s", "a", "c", "p", "b"], ["s_next", "x"])


@lru_cache(maxsize=None)
def _lowrank_solve(m: int, n: int, k: int, project: bool) -> ca.Function:
    """(U^T, F, B) -> (X, U^T X) with ``(U U^T + diag(d) + damping I) X = B``, F from :func:`_lowrank_factor`.

    Block elimination: ``t = G^{-1} sum_block u_j b_j / dl_j``; the held rows' forward substitution
    ``y_j = (b_j - u_j . s) / p_j``, ``s += w_j y_j`` from ``s = t``, and back substitution
    ``x_j = (y_j - w_j . r) / p_j``, ``r += u_j x_j`` from ``r = 0``; then ``U^T X = t + G^{-1} r`` and the
    block's rows ``x_j = (b_j - u_j . U^T X) / dl_j``. ``3 m n k + 2 n^2 k`` multiply-adds and ``4 n k`` a held
    row. ``project``: the inputs are ``(U^T, F, N_q, E N_s)`` and ``B = U N_q + E N_s`` (the projection's
    ``J N_prev``). C: ``rk_lowrank_solve``.
    """
    T = _definition_type(4 * m * n * k)
    UT, F = T.sym("UT", n, m), T.sym("F", n + 2, m + n)
    if project:
        Nq, EN = T.sym("N_q", n, k), T.sym("EN", m, k)
        inputs, names = [UT, F, Nq, EN], ["UT", "F", "N_q", "EN"]
        B = EN + ca.mtimes(UT.T, Nq)
    else:
        B = T.sym("B", m, k)
        inputs, names = [UT, F, B], ["UT", "F", "B"]
    blocked, c, M0 = F[n + 1, :m].T, F[n, :m].T, F[:n, m:]
    weight = ca.if_else(blocked, 1.0 / c, T.zeros(m))
    t = ca.mtimes(M0, ca.mtimes(UT, B * ca.repmat(weight, 1, k)))
    row = _lowrank_substitution_row(n, k)
    s, ys = t, []
    for j in range(m):
        s, y = row(s, UT[:, j], F[:n, j], c[j], B[j, :])
        ys.append(y)
    r, xs = T.zeros(n, k), [None] * m
    for j in reversed(range(m)):
        held_u = ca.if_else(blocked[j], T.zeros(n), UT[:, j])
        r, xs[j] = row(r, F[:n, j], held_u, c[j], ys[j])
    UtX = t + ca.mtimes(M0, r)
    X = ca.if_else(ca.repmat(blocked, 1, k), (B - ca.mtimes(UT.T, UtX)) * ca.repmat(weight, 1, k), ca.vertcat(*xs))
    return kernels.function("lowrank_project" if project else "lowrank_solve", (m, n, k), inputs,
                            [X, UtX], names, ["X", "UtX"])


@lru_cache(maxsize=None)
def _if_damped(factor: ca.Function) -> ca.Function:
    """(flag, operands..., damping, undamped factor) -> the damped factor where the flag is set, else the undamped.

    A switch of its own over explicit operands: ``ca.if_else(..., True)`` would make each branch a
    Function of the map's free inputs, and its untaken branch recompute the rows, their Jacobian and
    the undamped factor that the map has already computed.
    """
    operands = [ca.MX.sym(factor.name_in(i), factor.sparsity_in(i)) for i in range(factor.n_in())]
    undamped = ca.MX.sym("undamped", factor.sparsity_out(0))
    inputs, names = operands + [undamped], [factor.name_in(i) for i in range(factor.n_in())] + ["undamped"]
    # Not named after the factor: a name with the kernels' prefix would be taken for a kernel.
    size = "_".join(str(factor.nnz_in(i)) for i in range(factor.n_in()))
    damped = ca.Function(f"damped_factor_{size}", inputs, [factor(*operands)[0]], names, ["L"])
    kept = ca.Function(f"undamped_factor_{size}", inputs, [undamped], names, ["L"])
    return ca.Function.if_else(f"if_damped_{size}", damped, kept)


def _damped_where_needed(factor: ca.Function, operands, rank_tol: float):
    """The damping rule of :class:`~roscom_opt.tangent.DampedPseudoInverse` on ``factor``'s operands:
    (factor, damping, smallest pivot of the undamped factor)."""
    undamped, smallest_pivot = factor(*operands, 0.0)
    damping = ca.fmax(0.0, rank_tol ** 2 - smallest_pivot ** 2)
    return _if_damped(factor)(damping > 0, *operands, damping, undamped), damping, smallest_pivot


@lru_cache(maxsize=None)
def _if_changed(factor: ca.Function, rank_tol: float) -> ca.Function:
    """(flag, operands..., kept factor, kept damping) -> the operands' own factor and damping where the flag
    is set, else the kept ones: a switch over explicit operands, as :func:`_if_damped`, so that the kept
    side factors nothing."""
    operands = [ca.MX.sym(factor.name_in(i), factor.sparsity_in(i)) for i in range(factor.n_in() - 1)]
    kept_L, kept_damping = ca.MX.sym("kept_L", factor.sparsity_out(0)), ca.MX.sym("kept_damping")
    inputs = operands + [kept_L, kept_damping]
    names = [factor.name_in(i) for i in range(len(operands))] + ["kept_L", "kept_damping"]
    L, damping, _ = _damped_where_needed(factor, operands, rank_tol)
    size = "_".join(str(factor.nnz_in(i)) for i in range(len(operands)))
    fresh = ca.Function(f"refactored_{size}", inputs, [L, damping], names, ["L", "damping"])
    kept = ca.Function(f"kept_factor_{size}", inputs, [kept_L, kept_damping], names, ["L", "damping"])
    return ca.Function.if_else(f"if_changed_{size}", fresh, kept)


# The low-rank form's products with the slack columns ``E`` (one entry per row and column) and the assembly of
# ``J^T X = [U^T X; E^T X]`` around its kernels, as SX Functions of at most this many products: one multiply
# per entry, written straight into the result. As MX, the products are CasADi's general sparse loop (a scatter
# and a gather through a work vector) and the assembly a transpose, a concatenation and a transpose back: at
# 64 rows and 7 columns the two were a fifth of the compiled step (``perf`` of the KUKA scene of
# ``benchmarks/qp_anchor.py``). Larger, they stay MX: as SX, 50 joints x 100 rows' basis (100 x 50 products, a
# 35000-line Function) had not compiled after 15 minutes at -O2.
SLACK_PRODUCT_UNROLLED_MAX = 2000


@lru_cache(maxsize=None)
def _slack_rows_function(key: tuple, n: int, k: int) -> ca.Function:
    E = ca.SX.sym("E", _from_key(key))
    N = ca.SX.sym("N", n + E.size2(), k)
    return ca.Function(f"slack_rows_{E.size1()}_{n}_{k}", [E, N], [ca.densify(ca.mtimes(E, N[n:, :]))], ["E", "N"],
                       ["EN"])


@lru_cache(maxsize=None)
def _row_space_share_function(key: tuple, n: int, k: int, project: bool) -> ca.Function:
    E = ca.SX.sym("E", _from_key(key))
    UtX, X = ca.SX.sym("UtX", n, k), ca.SX.sym("X", E.size1(), k)
    share = ca.vertcat(UtX, ca.densify(ca.mtimes(E.T, X)))
    inputs, names = [E, UtX, X], ["E", "UtX", "X"]
    if project:
        N = ca.SX.sym("N", share.shape)
        inputs, names, share = inputs + [N], names + ["N"], N - share
    return ca.Function(f"row_space_share_{E.size1()}_{n}_{k}_{int(project)}", inputs, [share], names, ["out"])


def _slack_products_unrolled(E: ca.MX, k: int) -> bool:
    """Whether ``E``'s products with ``k`` columns are an SX Function (``SLACK_PRODUCT_UNROLLED_MAX``)."""
    return E.nnz() * k <= SLACK_PRODUCT_UNROLLED_MAX


def _slack_rows(E: ca.MX, N: ca.MX, n: int) -> ca.MX:
    """``E N_s``, ``N_s`` the rows of ``N`` (``n`` joints, then the slacks) after its first ``n``."""
    k = N.size2()
    if not _slack_products_unrolled(E, k):
        return ca.densify(ca.mtimes(E, N[n:, :]))
    return _slack_rows_function(_key(E.sparsity()), n, k)(E, N)


def _row_space_share(E: ca.MX, UtX: ca.MX, X: ca.MX, N: ca.MX | None = None) -> ca.MX:
    """``J^T X = [U^T X; E^T X]``, or with ``N``, ``N - J^T X``."""
    k = X.size2()
    if not _slack_products_unrolled(E, k):
        share = ca.vertcat(UtX, ca.mtimes(E.T, X))
        return share if N is None else N - share
    share = _row_space_share_function(_key(E.sparsity()), UtX.size1(), k, N is not None)
    return share(E, UtX, X) if N is None else share(E, UtX, X, N)


class CompactPseudoInverse:
    """:class:`~roscom_opt.tangent.DampedPseudoInverse`, the same rule, as calls of Functions emitted once.

    ``J = [J_q, E]`` with ``E`` the slack columns, one entry per row and column at most, so
    ``J J^T = J_q J_q^T + diag(d)``: with many rows per joint (``lowrank``) it is factored in that
    form (``m n^2``), its solves ``O(m n k)``, as kernels that compile to hand-written C
    (:mod:`roscom_opt.kernels`); otherwise as a dense ``m x m`` matrix.

    ``J J^T + 0 I`` is ``J J^T`` to the bit, so at full rank (no damping) the damped factor *is*
    the undamped one: it is computed only where the damping is on (a switch, ``_if_damped``),
    with the same numbers as computing it always.
    """

    def __init__(self, J: ca.MX, rank_tol: float, damping: ca.MX | None = None, nq: int | None = None,
                 kept: "tuple[ca.MX, CompactPseudoInverse] | None" = None):
        self.J, self._nq = J, nq
        m = J.size1()
        self._lowrank = nq is not None and lowrank(m, nq)
        if self._lowrank:
            self._UT = ca.densify(J[:, :nq]).T
            self._E = J[:, nq:]
            columns = self._E.sparsity().get_col()
            if len(set(columns)) != len(columns) or len(set(self._E.sparsity().row())) != len(columns):
                raise ValueError("the slack columns of J must hold one entry per row and column")
            d = ca.densify(ca.sum2(self._E * self._E))
            factor, operands = _lowrank_factor(m, nq), (self._UT, d)
        else:
            self._key = _key(J.sparsity())
            factor, operands = _gram_factor(self._key), (J,)
        if kept is not None:
            changed, other = kept
            self._L, damping = _if_changed(factor, rank_tol)(changed, *operands, other._L, other.damping)
        elif damping is None:
            self._L, damping, self.smallest_pivot = _damped_where_needed(factor, operands, rank_tol)
        else:
            self._L = factor(*operands, damping)[0]
        self.damping = damping

    def at(self, J: ca.MX) -> "CompactPseudoInverse":
        return CompactPseudoInverse(J, 0.0, self.damping, self._nq)

    def refactored(self, J: ca.MX, rank_tol: float, changed: ca.MX) -> "CompactPseudoInverse":
        """:meth:`~roscom_opt.tangent.DampedPseudoInverse.refactored`: ``J`` equals this ``J`` wherever
        ``changed`` is false, and there its factorisation is not run at all (a switch)."""
        return CompactPseudoInverse(J, rank_tol, nq=self._nq, kept=(changed, self))

    def apply(self, B: ca.MX) -> ca.MX:
        if not self._lowrank:
            return _apply(self._key, B.size2())(self.J, self._L, ca.densify(B))
        m, n = self.J.size1(), self._nq
        X, UtX = _lowrank_solve(m, n, B.size2(), False)(self._UT, self._L, ca.densify(B))
        return _row_space_share(self._E, UtX, X)

    def project(self, N_prev: ca.MX) -> ca.MX:
        """``N_prev - J^+ J N_prev``."""
        if not self._lowrank:
            return _project(self._key, N_prev.size2())(self.J, self._L, N_prev)
        m, n = self.J.size1(), self._nq
        X, UtX = _lowrank_solve(m, n, N_prev.size2(), True)(self._UT, self._L, N_prev[:n, :],
                                                               _slack_rows(self._E, N_prev, n))
        return _row_space_share(self._E, UtX, X, N_prev)


def _lower_product(A, B):
    """``A @ B`` for a product known to be symmetric: the lower triangle formed, the upper mirrored."""
    k = A.size1()
    out = ca.SX.zeros(k, k)
    for j in range(k):
        for i in range(j, k):
            out[i, j] = ca.dot(A[i, :].T, B[:, j])
            out[j, i] = out[i, j]
    return out


@lru_cache(maxsize=None)
def _polar(nz: int, k: int) -> ca.Function:
    """(projected N_prev) -> (its polar factor after POLAR_ITERATIONS Newton-Schulz steps, the defect).

    Small (``POLAR_UNROLLED_MAX``), unrolled SX in ``k x k``: with ``X_i = X_0 P_i``, every
    ``M_i = 1.5 I - 0.5 X_i^T X_i`` is a polynomial in ``G_0 = X_0^T X_0``, so the iteration runs on
    ``G_{i+1} = M_i G_i M_i`` and ``P_{i+1} = P_i M_i``, and ``X_0`` is multiplied once at the end:
    the same iterates as ``X <- 1.5 X - 0.5 X X^T X`` up to round-off, in O(nz k^2 + k^3) instead of
    O(iterations nz k^2). Larger, the same iteration in MX products: a kernel (``rk_polar`` in C).
    The defect is measured on the result, ``max |N^T N - I|``, not taken from the recursion.
    """
    eye = ca.DM.eye(k)
    small = 2 * nz * k * k + POLAR_ITERATIONS * 2 * k ** 3 <= POLAR_UNROLLED_MAX
    T = ca.SX if small else ca.MX
    X0 = T.sym("X", nz, k)
    if small:
        G = _lower_product(X0.T, X0)
    else:
        G = ca.mtimes(X0.T, X0)
    P = None
    for i in range(POLAR_ITERATIONS):
        M = 1.5 * eye - 0.5 * G
        P = M if P is None else ca.mtimes(P, M)
        if i + 1 < POLAR_ITERATIONS:
            G = _lower_product(M, G @ M) if small else ca.mtimes(M, ca.mtimes(G, M))
    N = ca.mtimes(X0, P) if POLAR_ITERATIONS else X0
    gram = _lower_product(N.T, N) if small else ca.mtimes(N.T, N)
    defect = ca.mmax(ca.fabs(gram - eye)) if k else 0.0
    if small:
        return ca.Function(f"polar_{nz}_{k}", [X0], [N, defect], ["X"], ["N", "defect"])
    return kernels.function("polar", (nz, k, POLAR_ITERATIONS), [X0], [N, defect], ["X"], ["N", "defect"])


def _polar_multiply_adds(m: int, nz: int, k: int) -> tuple[int, int]:
    """Multiply-adds of the polar step in the tangent form (:func:`_polar`) and in the row form
    (:func:`_rowspace_polar`, less the products its projection shares with :func:`_project`)."""
    tangent_form = 3 * nz * k * k + (3 * POLAR_ITERATIONS - 2) * k ** 3
    row_form = nz * k * k + 2 * nz * k * m + nz * m * m + 2 * k * m * m + 6 * POLAR_ITERATIONS * m ** 3
    return tangent_form, row_form


def rowspace(m: int, nz: int, k: int) -> bool:
    """Whether the basis update runs in the row space (:func:`_rowspace_polar`): ``m`` rows of ``J`` (``m x nz``)
    against a basis of ``k`` columns, where that form has fewer multiply-adds."""
    tangent_form, row_form = _polar_multiply_adds(m, nz, k)
    return row_form < tangent_form


def polar_multiply_adds(m: int, nz: int, k: int, lowrank_factor: bool) -> int:
    """Multiply-adds of the compact maps' polar step as it runs (the row form only beside a dense factor)."""
    tangent_form, row_form = _polar_multiply_adds(m, nz, k)
    return tangent_form if lowrank_factor else min(tangent_form, row_form)


@lru_cache(maxsize=None)
def _rowspace_polar(m: int, nz: int, k: int) -> ca.Function:
    """(J, packed factor of ``J J^T + damping I``, damping, N_prev) -> (N, defect): :func:`_project` and
    :func:`_polar` in one, with the Newton-Schulz iteration run on ``m x m`` matrices instead of ``k x k``.

    With ``Y = (J J^T + damping I)^{-1} J N_prev``, the projection is ``X = N_prev - J^T Y`` and, for an
    orthonormal ``N_prev``, ``X^T X = I - Y^T (J J^T + 2 damping I) Y``. Matrices ``I + Y^T T Y`` are closed
    under products, ``(I + Y^T T Y)(I + Y^T U Y) = I + Y^T (T + U + T C U) Y`` with ``C = Y Y^T``, so every
    iterate of :func:`_polar` is such a matrix and the iteration runs on its ``T``: O(m^3) a step. The
    result ``N = X (I + Y^T P Y)`` costs O(nz k m), and the defect is measured on it, ``max |N^T N - I|``
    (O(nz k^2), the part that stays). The iteration takes ``N_prev`` as orthonormal, so the defect
    ``N_prev`` brings carries over to ``N`` instead of being corrected: it grows by round-off from step to
    step, and past the layer's basis tolerance the basis is rebuilt by SVD, as when consecutive bases are
    far apart. C: ``rk_rowspace_polar``.
    """
    J, L, damping, N_prev = ca.MX.sym("J", m, nz), ca.MX.sym("L", m, m), ca.MX.sym("damping"), ca.MX.sym("N_prev", nz, k)
    Y = cholesky_solve(L, ca.mtimes(J, N_prev))
    X = N_prev - ca.mtimes(J.T, Y)
    C = ca.mtimes(Y, Y.T)

    def product(T, U):
        return T + U + ca.mtimes(ca.mtimes(T, C), U)

    G = -(ca.mtimes(J, J.T) + 2 * damping * ca.DM.eye(m))
    P = None
    for i in range(POLAR_ITERATIONS):
        M = -0.5 * G
        P = M if P is None else product(P, M)
        if i + 1 < POLAR_ITERATIONS:
            G = product(M, product(G, M))
    N = X + ca.mtimes(ca.mtimes(ca.mtimes(X, Y.T), P), Y) if POLAR_ITERATIONS else X
    defect = ca.mmax(ca.fabs(ca.mtimes(N.T, N) - ca.DM.eye(k)))
    return kernels.function("rowspace_polar", (m, nz, k, POLAR_ITERATIONS), [J, L, damping, N_prev], [N, defect],
                            ["J", "L", "damping", "N_prev"], ["N", "defect"])


def aligned_basis(pinv: CompactPseudoInverse, N_prev: ca.MX) -> tuple[ca.MX, ca.MX]:
    """:func:`~roscom_opt.tangent.aligned_basis_sym`: the same projection and polar factor, in the row space
    where that is cheaper (:func:`rowspace`)."""
    (nz, k), m = N_prev.shape, pinv.J.size1()
    if k and not pinv._lowrank and rowspace(m, nz, k):  # the rule polar_multiply_adds counts by
        return _rowspace_polar(m, nz, k)(ca.densify(pinv.J), pinv._L, pinv.damping, N_prev)
    X = pinv.project(N_prev)
    if not X.size2():
        return X, ca.MX(0.0)
    N, defect = _polar(*X.shape)(X)
    return N, defect


@lru_cache(maxsize=None)
def _box_share(n: int) -> ca.Function:
    c, t, lo, hi = (ca.SX.sym(name, n) for name in ("correction", "tangent", "lo", "hi"))
    return ca.Function(f"box_share_{n}", [c, t, lo, hi], [box_share_sym(c, t, lo, hi)])


def box_share(correction: ca.MX, tangent: ca.MX, lo: ca.MX, hi: ca.MX) -> ca.MX:
    """:func:`~roscom_opt.tangent.box_share_sym` itself, O(n) SX emitted once and called (an MX node per
    element-wise operation costs more than the arithmetic at these sizes)."""
    return _box_share(correction.numel())(correction, tangent, lo, hi)
