"""A fleet's descent skips plain Newton after a large shift (issue 30: ten vehicles).

``descent.SKIP_NEWTON_STATES``: a problem of at least that many states whose shift ``mu`` is
above ``SKIP_NEWTON_ABOVE`` starts at the shifted tier, half a decade up.  Checked against the
shifted Newton step solved here as one dense KKT system with NumPy, and against the tier
sequence itself (which attempt the loop stopped at).
"""
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.core import descent
from pronto_jax.core.descent import Direction, DirectionKind, descent_direction, first_usable


def _fake(ok_from):
    """An LQ solver whose direction is usable from attempt ``ok_from`` on; ``z`` holds the attempt."""
    def solve_lq(attempt):
        return Direction(jnp.full((2, 1), attempt, float), jnp.zeros((1, 1)), jnp.array(-1.0), attempt >= ok_from)
    return solve_lq


@pytest.mark.parametrize("skip", [None, False, True])
def test_the_tiers_start_at_the_shift_when_newton_is_skipped(skip):
    mu = 0.5
    offset = 0.5 if skip else 0.0
    d, kind, shift = first_usable(_fake(2), jnp.asarray(mu), skip=None if skip is None else jnp.asarray(skip),
                                  offset=offset)
    assert int(d.z[0, 0]) == 2 and int(kind) == DirectionKind.REGULARIZED
    assert float(shift) == pytest.approx(mu * 10.0 ** (1 + offset), rel=1e-14)
    # plain Newton usable: taken unless skipped (then the first shift is)
    d, kind, shift = first_usable(_fake(0), jnp.asarray(mu), skip=None if skip is None else jnp.asarray(skip),
                                  offset=offset)
    if skip:
        assert int(d.z[0, 0]) == 1 and int(kind) == DirectionKind.REGULARIZED
        assert float(shift) == pytest.approx(mu * 10.0 ** 0.5, rel=1e-14)
    else:
        assert int(d.z[0, 0]) == 0 and int(kind) == DirectionKind.NEWTON


def _lq(n, m, N, seed=0):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.normal(size=(N, n, n))
    B = rng.normal(size=(N, n, m))
    W = np.empty((N, n + m, n + m))
    for k in range(N):
        G = rng.normal(size=(n + m, n + m))
        W[k] = G @ G.T / (n + m) + 0.1 * np.eye(n + m)  # convex: plain Newton is usable
    G = rng.normal(size=(n, n))
    WN = G @ G.T / n + np.eye(n)
    hlx, hlu, mx = rng.normal(size=(N, n)), rng.normal(size=(N, m)), rng.normal(size=n)
    hQr, hRr, Pr1 = 0.3 * np.eye(n), 0.01 * np.eye(m), np.eye(n)
    return A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1


def _kkt(A, B, W, WN, hlx, hlu, mx):
    """min Σ ½ (z, v)ᵀ W (z, v) + hlx·z + hlu·v + mx·z_N + ½ z_Nᵀ WN z_N, z_{k+1} = A z + B v, z_0 = 0:
    the variables (v_0, z_1, v_1, …, z_N) eliminated densely (NumPy)."""
    N, n, m = B.shape
    # z = M v (z_0 = 0): z_{k+1} = A_k z_k + B_k v_k
    M = np.zeros((N + 1, n, N * m))
    for k in range(N):
        M[k + 1] = A[k] @ M[k]
        M[k + 1][:, k * m:(k + 1) * m] += B[k]
    H = np.zeros((N * m, N * m))
    g = np.zeros(N * m)
    for k in range(N):
        E = np.zeros((n + m, N * m))
        E[:n] = M[k]
        E[n:, k * m:(k + 1) * m] = np.eye(m)
        H += E.T @ W[k] @ E
        g += E.T @ np.concatenate([hlx[k], hlu[k]])
    H += M[N].T @ WN @ M[N]
    g += M[N].T @ mx
    v = np.linalg.solve(H, -g)
    return (M @ v), v.reshape(N, m)


@pytest.mark.parametrize("n, m", [(6, 2), (descent.SKIP_NEWTON_STATES, 8)])
def test_a_large_problem_after_a_large_shift_takes_the_shifted_step(n, m):
    A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1 = _lq(n, m, N=4)
    mu = 10.0 * descent.SKIP_NEWTON_ABOVE
    d, kind, shift = descent_direction(*(jnp.asarray(a) for a in (A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1)), mu=mu)
    big = n >= descent.SKIP_NEWTON_STATES
    assert int(kind) == (DirectionKind.REGULARIZED if big else DirectionKind.NEWTON)
    s = mu * 10.0 ** 0.5 if big else 0.0
    if big:
        assert float(shift) == pytest.approx(s, rel=1e-14)
    first = np.zeros_like(W)
    first[:, :n, :n], first[:, n:, n:] = hQr, hRr
    z, v = _kkt(A, B, W + s * first, WN + s * Pr1, hlx, hlu, mx)
    np.testing.assert_allclose(np.asarray(d.z), z, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(d.v), v, rtol=1e-9, atol=1e-11)
    # below the threshold shift, the large problem tries plain Newton first as well
    d, kind, _ = descent_direction(*(jnp.asarray(a) for a in (A, B, W, WN, hlx, hlu, mx, hQr, hRr, Pr1)),
                                   mu=descent.SKIP_NEWTON_ABOVE)
    assert int(kind) == DirectionKind.NEWTON
