"""The fusible small-matrix operations against numpy and scipy."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from pronto_jax.core import linalg


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(7)


@pytest.mark.parametrize("a,b,c", [(1, 1, 1), (3, 5, 2), (6, 6, 6), (12, 4, 7), (20, 18, 16)])
def test_products_match_matmul(rng, a, b, c):
    X, Y = rng.standard_normal((a, b)), rng.standard_normal((b, c))
    np.testing.assert_allclose(linalg.mm(X, Y), X @ Y, rtol=1e-13, atol=1e-13)
    y = rng.standard_normal(b)
    np.testing.assert_allclose(linalg.mv(X, y), X @ y, rtol=1e-13, atol=1e-13)
    ya = rng.standard_normal(a)
    np.testing.assert_allclose(linalg.tmv(X, ya), X.T @ ya, rtol=1e-13, atol=1e-13)
    Z = rng.standard_normal((a, c))
    np.testing.assert_allclose(linalg.tmm(X, Z), X.T @ Z, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("m", [1, 2, 3, 5, 6, 11])
def test_cholesky_and_solve_match_lapack(rng, m):
    M = rng.standard_normal((m, m))
    G = M @ M.T + 0.1 * np.eye(m)
    L = np.asarray(jax.jit(linalg.cholesky)(jnp.asarray(G)))
    np.testing.assert_allclose(L, np.linalg.cholesky(G), rtol=1e-11, atol=1e-12)
    assert np.allclose(np.triu(L, 1), 0.0)
    y, Y = rng.standard_normal(m), rng.standard_normal((m, 4))
    np.testing.assert_allclose(linalg.cho_solve(L, y), scipy.linalg.solve(G, y, assume_a="pos"), rtol=1e-9)
    np.testing.assert_allclose(linalg.cho_solve(L, Y), scipy.linalg.solve(G, Y, assume_a="pos"), rtol=1e-9)


def test_cholesky_of_indefinite_matrix_is_nan():
    G = jnp.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3, -1
    assert not np.all(np.isfinite(np.asarray(linalg.cholesky(G))))
    assert np.all(np.isfinite(np.asarray(linalg.cholesky(jnp.eye(3)))))


def test_solve_is_differentiable(rng):
    m = 4
    M = rng.standard_normal((m, m))
    G0 = M @ M.T + np.eye(m)
    y = rng.standard_normal(m)

    def f(G):
        return jnp.sum(linalg.cho_solve(linalg.cholesky(G), jnp.asarray(y)) ** 2)

    def ref(G):
        return jnp.sum(jnp.linalg.solve(G, jnp.asarray(y)) ** 2)

    g, gr = jax.grad(f)(jnp.asarray(G0)), jax.grad(ref)(jnp.asarray(G0))
    # cholesky reads the lower triangle only: compare the symmetrised gradients
    def fold(a):  # the gradient with respect to the lower triangle of a symmetric G
        return np.tril(a) + np.triu(a, 1).T

    np.testing.assert_allclose(fold(np.asarray(g)), fold(np.asarray(gr)), rtol=1e-8, atol=1e-10)
