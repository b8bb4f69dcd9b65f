"""A fleet's descent sweeps stop at their first failure (issue 30: ten vehicles).

``descent.STOP_SWEEP_STATES``: a problem of at least that many states stops a descent tier's
backward Riccati sweep at its first ``Quu`` that is not positive definite.  Checked against the
plain sweep (the same gains where both compute them, the same verdict) and against the Newton
step solved here as one dense KKT system with NumPy.
"""
import jax.numpy as jnp
import numpy as np
import pytest

from pronto_jax.core import descent
from pronto_jax.core.descent import DirectionKind, descent_direction, lq_backward


def _lq(n, m, N, seed=0, bad=None):
    """A random LQ problem, convex; with ``bad = k`` stage ``k``'s input weight made indefinite."""
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.normal(size=(N, n, n))
    B = rng.normal(size=(N, n, m))
    W = np.empty((N, n + m, n + m))
    for k in range(N):
        G = rng.normal(size=(n + m, n + m))
        W[k] = G @ G.T / (n + m) + 0.1 * np.eye(n + m)
    if bad is not None:
        W[bad, n:, n:] -= 1e3 * np.eye(m)
    G = rng.normal(size=(n, n))
    WN = G @ G.T / n + np.eye(n)
    hlx, hlu, mx = rng.normal(size=(N, n)), rng.normal(size=(N, m)), rng.normal(size=n)
    return A, B, W, WN, hlx, hlu, mx


def _kkt(A, B, W, WN, hlx, hlu, mx):
    """min Σ ½ (z, v)ᵀ W (z, v) + hlx·z + hlu·v + mx·z_N + ½ z_Nᵀ WN z_N, z_{k+1} = A z + B v, z_0 = 0,
    with z eliminated densely (NumPy)."""
    N, n, m = B.shape
    M = np.zeros((N + 1, n, N * m))
    for k in range(N):
        M[k + 1] = A[k] @ M[k]
        M[k + 1][:, k * m:(k + 1) * m] += B[k]
    H, g = M[N].T @ WN @ M[N], M[N].T @ mx
    for k in range(N):
        E = np.zeros((n + m, N * m))
        E[:n] = M[k]
        E[n:, k * m:(k + 1) * m] = np.eye(m)
        H += E.T @ W[k] @ E
        g += E.T @ np.concatenate([hlx[k], hlu[k]])
    v = np.linalg.solve(H, -g)
    return M @ v, v.reshape(N, m)


def _backward(A, B, W, WN, hlx, hlu, mx, stop):
    n = A.shape[-1]
    a = [jnp.asarray(x) for x in (A, B, W[:, :n, :n], W[:, :n, n:], W[:, n:, n:], hlx, hlu, mx, WN)]
    return lq_backward(*a, stop=stop)


@pytest.mark.parametrize("bad", [None, 3])
def test_a_stopped_sweep_is_the_plain_one_up_to_its_failure(bad):
    N = 6
    lq = _lq(5, 3, N, bad=bad)
    full, stopped = _backward(*lq, stop=False), _backward(*lq, stop=True)
    assert bool(full.ok) == bool(stopped.ok) == (bad is None)
    done = slice(0, N) if bad is None else slice(bad + 1, N)  # the stages swept before the failure
    np.testing.assert_allclose(np.asarray(stopped.K)[done], np.asarray(full.K)[done], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(stopped.k)[done], np.asarray(full.k)[done], rtol=1e-10, atol=1e-12)
    if bad is not None:
        assert not np.all(np.isfinite(np.asarray(full.K)[bad]))  # the plain sweep went on with NaN
        assert not np.all(np.isfinite(np.asarray(stopped.K)[bad]))  # the failed stage itself
        assert np.all(np.asarray(stopped.K)[:bad] == 0.0)  # the stages before it not computed
    else:
        np.testing.assert_allclose(np.asarray(stopped.P0), np.asarray(full.P0), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n, m", [(6, 2), (descent.STOP_SWEEP_STATES, 8)])
def test_the_descent_direction_is_the_newton_step_or_the_shifted_one(n, m):
    """Plain Newton where every Quu is positive definite; where one is not, the first shift that
    makes them all (the stopped sweeps find the same one): both against the dense KKT solve."""
    A, B, W, WN, hlx, hlu, mx = _lq(n, m, N=4)
    hQr, hRr, Pr1 = 0.3 * np.eye(n), 0.01 * np.eye(m), np.eye(n)
    first = np.zeros_like(W)
    first[:, :n, :n], first[:, n:, n:] = hQr, hRr
    args = lambda W_: [jnp.asarray(a) for a in (A, B, W_, WN, hlx, hlu, mx, hQr, hRr, Pr1)]  # noqa: E731
    d, kind, _ = descent_direction(*args(W), mu=1e-2)
    assert int(kind) == DirectionKind.NEWTON
    z, v = _kkt(A, B, W, WN, hlx, hlu, mx)
    np.testing.assert_allclose(np.asarray(d.z), z, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(d.v), v, rtol=1e-9, atol=1e-11)
    # the last stage's Quu = R + Bᵀ W_N B made indefinite by 0.05: plain Newton fails there
    Wb = W.copy()
    Quu = W[-1, n:, n:] + B[-1].T @ WN @ B[-1]
    Wb[-1, n:, n:] -= (np.linalg.eigvalsh(Quu).min() + 0.05) * np.eye(m)
    assert not bool(_backward(A, B, Wb, WN, hlx, hlu, mx, stop=False).ok)
    d, kind, shift = descent_direction(*args(Wb), mu=1e-2)
    assert int(kind) == DirectionKind.REGULARIZED
    s = float(shift)
    Ws = Wb + s * first
    z, v = _kkt(A, B, Ws, WN + s * Pr1, hlx, hlu, mx)
    np.testing.assert_allclose(np.asarray(d.z), z, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(d.v), v, rtol=1e-8, atol=1e-10)
    full = _backward(A, B, Wb + 0.1 * s * first, WN + 0.1 * s * Pr1, hlx, hlu, mx, stop=False)
    assert s == pytest.approx(1e-2) or not bool(full.ok)  # the shift before it failed (plain sweep)
