"""Differentiable solutions: implicit derivatives of a PRONTO optimum, and batched solves.

Built on :mod:`pronto_jax.core` only.  :mod:`.sensitivity` gives ``solve_differentiable`` (JVP and
VJP rules through the optimum's LQ sweep); :mod:`.batch` stacks problems and solves them under
``vmap``.
"""
