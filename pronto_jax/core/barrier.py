"""Approximate log barrier, the hockey stick, and the continuation schedule.

β_δ(z) = −log z                                       for z > δ,
β_δ(z) = ((k−1)/k)·[((z − kδ)/((k−1)δ))^k − 1] − log δ  for z ≤ δ, k = 2.

β_δ is C² at z = δ (value, slope −1/δ and curvature 1/δ² match) and defined for
every z, so infeasible iterates are allowed (Hauser's approximate barrier).

The hockey stick σ(z) = tanh(z) for z ≥ 0, z otherwise, is applied to
constraints that grow without bound away from the boundary (obstacles,
collisions): β_δ(σ(z)) → 0 far from the obstacle, so being far costs nothing.
σ is C² at 0 (σ(0)=0, σ'(0)=1, σ''(0)=0 on both sides).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

K_POLY = 2


def barrier(z, delta):
    """Approximate log barrier β_δ(z), elementwise; ``z`` feasible where ``z > 0``."""
    k = K_POLY
    z_safe = jnp.where(z > delta, z, delta)  # keeps the unused branch finite for autodiff
    log_branch = -jnp.log(z_safe)
    poly = ((k - 1) / k) * (((z - k * delta) / ((k - 1) * delta)) ** k - 1.0) - jnp.log(delta)
    return jnp.where(z > delta, log_branch, poly)


def hockey_stick(z):
    """σ(z) = tanh(z) for z ≥ 0, z for z < 0 (elementwise, C²)."""
    return jnp.where(z >= 0, jnp.tanh(jnp.maximum(z, 0.0)), z)


def schedule(start: float, end: float, stages: int) -> np.ndarray:
    """Geometric continuation values from ``start`` to ``end`` over ``stages`` stages:
    ``start · r^k`` with ``r = (end / start)^(1 / (stages − 1))`` (``numpy.geomspace``; the
    exponential decay of a learning-rate schedule).

    NumPy (it equals ``optax.exponential_decay`` at the stage indices to 1e-16): a plan's
    first trace then needs neither optax's import nor eager XLA compiles."""
    if stages <= 1:
        return np.array([end], dtype=float)
    return np.geomspace(float(start), float(end), int(stages))  # its end points exactly start, end
