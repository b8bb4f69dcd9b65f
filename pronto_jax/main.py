"""The main job: solve a reference mission and plot it (``make run``)."""
from __future__ import annotations

import argparse
import sys
import time


def _demo(out):
    import jax.numpy as jnp

    import pronto_jax as pj

    def f(x, u, t, p):
        return jnp.array([x[1], -jnp.sin(x[0]) - 0.1 * x[1] + u[0]])

    prob = pj.Problem(f, lambda x, u, t, p: 0.1 * u @ u,
                      lambda x, p: 50 * ((x[0] - jnp.pi) ** 2 + x[1] ** 2), [0.0, 0.0], 8.0, 200,
                      constraints=lambda x, u, t, p: 1 - (u / 1.5) ** 2, n_inputs=1)
    t0 = time.perf_counter()
    sol = pj.solve(prob, jnp.full((200, 1), 0.1))
    print(f"pendulum swing-up: {sol.status_name} in {int(sol.iterations)} iterations, "
          f"cost {float(sol.cost):.6f}, {time.perf_counter() - t0:.1f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pronto_jax.main", description=__doc__)
    ap.add_argument("--out", default="out", help="output directory (default: out)")
    args = ap.parse_args(argv)
    _demo(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
