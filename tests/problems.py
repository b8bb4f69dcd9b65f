"""Small test problems shared across test modules (module-level functions, so that
compiled solves are shared: the jit cache keys on the functions' identity)."""
import jax.numpy as jnp

import pronto_jax as pj


def pendulum_f(x, u, t, p):
    return jnp.array([x[1], -jnp.sin(x[0]) - p["damping"] * x[1] + u[0]])


def pendulum_l(x, u, t, p):
    return p["r"] * u @ u + p["q"] * (x[0] - jnp.pi) ** 2


def pendulum_m(x, p):
    return p["w"] * ((x[0] - jnp.pi) ** 2 + x[1] ** 2)


def input_bound(x, u, t, p):
    """|u| <= u_max as 1 − (u/u_max)² >= 0 (order one)."""
    return 1.0 - (u / p["u_max"]) ** 2


PENDULUM_PARAMS = {"damping": 0.1, "r": 0.1, "q": 0.01, "w": 50.0, "u_max": 1.5}


def pendulum(T=8.0, N=200, constrained=False, **overrides):
    params = dict(PENDULUM_PARAMS, **overrides)
    return pj.Problem(pendulum_f, pendulum_l, pendulum_m, [0.0, 0.0], T, N, params,
                      constraints=input_bound if constrained else None, n_inputs=1)
