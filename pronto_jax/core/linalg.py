"""Small dense linear algebra for the bodies of the sequential sweeps.

The regulator, the descent Riccati sweep, its rollout and the projection run as
``lax.scan`` over the grid, one small matrix step at a time (``n`` states,
``m`` inputs, both a few to a few dozen).  On XLA's CPU backend each ``dot`` and
each LAPACK call (``potrf``, ``trsm``) is a kernel of its own with a fixed
launch cost, which for 6×6 matrices is far more than the arithmetic
(``pronto-bench`` profiles the sweeps; BENCHMARKS.md has the figures).

Here a product is a broadcast multiply and a sum over the shared axis, which XLA
fuses with the surrounding element-wise work, and the Cholesky factorisation and
its solves are loops over the (static) columns written with vector operations.
They are exact (the same sums in a different order) and differentiable.  A
failed factorisation (a matrix that is not positive definite) gives NaN, as
LAPACK's does through ``jnp.linalg.cholesky``.

Under ``vmap`` they batch like any element-wise code.

The element-wise form does ``a·b·c`` multiplications in a temporary of that
size, without the cache blocking of a matrix-multiply kernel: past a dozen or
so states (a stack of vehicles) it is slower than XLA's ``dot``.  Each function
therefore picks by its (static) shapes: the fusible form up to ``FUSE_MAX``
multiplications (``CHOLESKY_FUSE_MAX`` columns for the factorisation), the
library kernel above (the crossover was measured on a descent Riccati step
with ``m = n/3`` inputs: the fusible form wins up to about a dozen states).
"""
from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import cho_solve as _lapack_cho_solve

#: Largest product size ``a·b·c`` (or ``a·b`` for a matrix-vector product) done element-wise.
FUSE_MAX = 2048
#: Largest matrix factorised by the column loop (above: LAPACK's ``potrf``).
CHOLESKY_FUSE_MAX = 5


def mm(X, Y):
    """``X @ Y`` for small matrices ``X (a, b)``, ``Y (b, c)`` (fusible)."""
    if X.shape[0] * X.shape[1] * Y.shape[1] > FUSE_MAX:
        return X @ Y
    return jnp.sum(X[:, :, None] * Y[None, :, :], axis=1)


def mv(X, y):
    """``X @ y`` for a small matrix ``X (a, b)`` and a vector ``y (b,)`` (fusible)."""
    if X.size > FUSE_MAX:
        return X @ y
    return jnp.sum(X * y[None, :], axis=1)


def tmv(X, y):
    """``Xᵀ @ y`` for ``X (a, b)``, ``y (a,)`` (fusible)."""
    if X.size > FUSE_MAX:
        return X.T @ y
    return jnp.sum(X * y[:, None], axis=0)


def tmm(X, Y):
    """``Xᵀ @ Y`` for ``X (b, a)``, ``Y (b, c)`` (fusible)."""
    if X.shape[0] * X.shape[1] * Y.shape[1] > FUSE_MAX:
        return X.T @ Y
    return jnp.sum(X[:, :, None] * Y[:, None, :], axis=0)


def sym(P):
    return 0.5 * (P + P.T)


def cholesky(G):
    """The lower Cholesky factor ``L`` of a symmetric ``G (m, m)``, ``G = L Lᵀ``.

    Column by column (``m`` static steps of vector operations); NaN where ``G``
    is not positive definite.
    """
    m = G.shape[0]
    if m > CHOLESKY_FUSE_MAX:
        return jnp.linalg.cholesky(G)
    idx = jnp.arange(m)
    L = jnp.zeros_like(G)
    for j in range(m):
        # v_i = G_ij − Σ_{k<j} L_ik L_jk   (columns k ≥ j of L are still zero)
        v = G[:, j] - mv(L, L[j])
        d = jnp.sqrt(v[j])
        col = jnp.where(idx > j, v / d, jnp.where(idx == j, d, 0.0))
        L = L.at[:, j].set(col)
    return L


def cho_solve(L, Y):
    """``G⁻¹ Y`` from the lower Cholesky factor ``L`` of ``G``; ``Y (m,)`` or ``(m, c)``."""
    m = L.shape[0]
    if m > CHOLESKY_FUSE_MAX:
        return _lapack_cho_solve((L, True), Y)
    vector = Y.ndim == 1
    Y = Y[:, None] if vector else Y
    # forward: L Z = Y
    Z = jnp.zeros_like(Y)
    for i in range(m):
        zi = (Y[i] - jnp.sum(L[i, :, None] * Z, axis=0)) / L[i, i]
        Z = Z.at[i].set(zi)
    # backward: Lᵀ X = Z
    X = jnp.zeros_like(Y)
    for i in reversed(range(m)):
        xi = (Z[i] - jnp.sum(L[:, i, None] * X, axis=0)) / L[i, i]
        X = X.at[i].set(xi)
    return X[:, 0] if vector else X
