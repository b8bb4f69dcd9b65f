"""Time grid and the discrete step map.

Convention (the discrete problem every solver in this project must agree on):

* uniform grid ``t_k = k h``, ``h = T / N``, ``k = 0 … N``;
* zero-order-hold inputs: ``u_k`` is held on ``[t_k, t_{k+1})``;
* the step map ``x_{k+1} = F(x_k, u_k, t_k)`` is **one** step of an explicit
  Runge-Kutta method whose Butcher tableau is taken from diffrax
  (classic 4th-order Runge-Kutta by default, ``"tsit5"``, ``"heun"``,
  ``"euler"`` selectable, or any ``diffrax.AbstractERK`` instance);
* the objective is ``J = Σ_k h·l(x_k, u_k, t_k) + m(x_N)``.

An independent solver given the same grid, integrator and cost must find the
same optimum (the tests check this against IPOPT through CasADi).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# diffrax is imported where it is used (a tableau other than RK4's, the RK4 solver class,
# a user's diffrax solver): about 1 s of a fresh process's start that a plan loaded from the
# executable cache (pronto_jax.runtime.exec_cache) never needs.


@functools.lru_cache(maxsize=None)
def _rk4_class():
    import diffrax

    class RK4(diffrax.AbstractERK):
        """The classic 4th-order Runge-Kutta method as a diffrax solver.

        diffrax ships no classic RK4; this is its tableau (c = 0, ½, ½, 1;
        b = 1/6, 1/3, 1/3, 1/6) on diffrax's explicit Runge-Kutta machinery, so it
        can also be passed to ``diffrax.diffeqsolve``.  The embedded error estimate
        (RK4 against Euler) is only there to satisfy the interface.
        """

        tableau = diffrax.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]),
            b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
            b_error=np.array([1 / 6 - 1.0, 1 / 3, 1 / 3, 1 / 6]),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
        )
        interpolation_cls = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):  # noqa: D102
            return 4

    RK4.__module__ = __name__
    RK4.__qualname__ = "RK4"
    return RK4


def __getattr__(name):
    """``RK4``, the classic Runge-Kutta method as a diffrax solver, made on first use."""
    if name == "RK4":
        return _rk4_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class Tableau(NamedTuple):
    """An explicit Runge-Kutta tableau: ``a (s, s)`` strictly lower, ``b (s,)``, ``c (s,)``."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    order: int


INTEGRATORS = ("rk4", "tsit5", "heun", "euler")
_ORDERS = {"rk4": 4, "tsit5": 5, "heun": 2, "euler": 1}


def _solver_for(name):
    import diffrax

    return {"rk4": _rk4_class()(), "tsit5": diffrax.Tsit5(), "heun": diffrax.Heun()}[name]


@functools.lru_cache(maxsize=None)
def _tableau_by_name(name: str) -> Tableau:
    if name == "euler":
        return Tableau(np.zeros((1, 1)), np.ones(1), np.zeros(1), 1)
    if name == "rk4":  # the tableau of RK4 above, without importing diffrax
        a = np.zeros((4, 4))
        a[1, 0], a[2, 1], a[3, 2] = 0.5, 0.5, 1.0
        return Tableau(a, np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]), np.array([0.0, 0.5, 0.5, 1.0]), 4)
    return _from_diffrax(_solver_for(name).tableau, _ORDERS[name])


def _from_diffrax(tab, order: int) -> Tableau:
    """A :class:`Tableau` from a ``diffrax.ButcherTableau``."""
    s = len(tab.b_sol)
    a = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        a[i + 1, : len(row)] = row
    c = np.concatenate([[tab.c1], np.asarray(tab.c)])
    b = np.asarray(tab.b_sol, dtype=float)
    # Drop trailing stages that carry no weight (FSAL stages such as Tsit5's 7th):
    # they do not change x_{k+1}.
    while s > 1 and b[s - 1] == 0.0:
        s -= 1
    return Tableau(a[:s, :s], b[:s], c[:s], order)


def tableau(integrator) -> Tableau:
    """The Butcher tableau of ``integrator`` (a name in ``INTEGRATORS`` or a diffrax ERK)."""
    if isinstance(integrator, str):
        key = integrator.lower()
        if key not in INTEGRATORS:
            raise ValueError(
                f"integrator: expected one of {INTEGRATORS} or a diffrax.AbstractERK, got {integrator!r}"
            )
        return _tableau_by_name(key)
    import diffrax

    if isinstance(integrator, diffrax.AbstractERK):
        try:
            order = int(integrator.order(None))
        except Exception:  # pragma: no cover - solvers whose order needs terms
            order = 0
        return _from_diffrax(integrator.tableau, order)
    raise ValueError(
        f"integrator: expected one of {INTEGRATORS} or a diffrax.AbstractERK, got {integrator!r}"
    )


def _combine(tab: Tableau, h, i: int, base, terms):
    """``base + h Σ_{j<i} a_ij terms_j`` (zero tableau entries skipped)."""
    for j in range(i):
        if tab.a[i, j] != 0.0:
            base = base + (h * tab.a[i, j]) * terms[j]
    return base


def _stages(f, x, u, t, h, params, tab: Tableau):
    """The stage states ``X_i = x + h Σ_j a_ij k_j`` and values ``k_i = f(X_i, u, t + c_i h)``."""
    Xs, ks = [], []
    for i in range(len(tab.b)):
        Xi = _combine(tab, h, i, x, ks)
        Xs.append(Xi), ks.append(f(Xi, u, t + tab.c[i] * h, params))
    return Xs, ks


def rk_step(f, x, u, t, h, params, tab: Tableau):
    """One explicit Runge-Kutta step with the input held: ``x + h Σ_i b_i k_i``.

    ``k_i = f(x + h Σ_j a_ij k_j, u, t + c_i h, params)``.  ``x: (n,)``, ``u: (m,)``.
    Zero tableau entries are skipped.  (Derivatives of the step are taken stage
    by stage in :func:`rk_linearize` and :func:`rk_weighted_hessian`, never by
    differentiating this composition.)
    """
    ks = _stages(f, x, u, t, h, params, tab)[1]
    incr = sum(float(tab.b[i]) * ks[i] for i in range(len(ks)) if tab.b[i] != 0.0)
    return x + h * incr


def grid(T, N: int):
    """Uniform time grid ``t (N+1,)`` on ``[0, T]`` and the step ``h = T/N``.

    Built from normalised time ``τ_k = k/N`` so that every array shape depends on
    ``N`` only and ``T`` may be traced (``vmap`` over ``T``).
    """
    tau = jnp.linspace(0.0, 1.0, N + 1)
    return T * tau, T / N


# -- separable dynamics: coloured derivatives, block-wise chain rule -----------------------------
class BlockLayout(NamedTuple):
    """Static index tables for the derivatives of a separable ``f`` (all numpy, built once).

    Block ``b`` owns the states ``xs_b`` and inputs ``us_b``.  Its local, padded z-layout is
    ``(x slots 0 … NX-1, u slots NX … NX+NU-1)`` with ``NX``/``NU`` the largest block's
    counts, ``W = NX + NU``.  Seed ``c`` (``seeds (W, n+m)``) has a 1 at slot ``c`` of every
    block that has one: the blocks touch disjoint z-indices, so one directional
    derivative of the stacked ``f`` carries column ``c`` of every block at once.

    ``x_index (nb, NX)`` / ``z_index (nb, W)``: the global state / z-index of each slot
    (``n`` / ``n+m`` for an empty slot: a zero appended there).  ``dense_fz (n, n+m)`` and
    ``dense_zz (n+m, n+m)``: for each dense entry, its flat index in a ``(nb, NX, W)`` /
    ``(nb, W, W)`` block array, or that array's size (a zero appended) off the blocks.
    ``x_flat (n,)``: each state's flat index in an ``(nb, NX)`` array.
    """

    seeds: np.ndarray
    x_index: np.ndarray
    z_index: np.ndarray
    dense_fz: np.ndarray
    dense_zz: np.ndarray
    x_flat: np.ndarray
    nx: int
    nu: int


@functools.lru_cache(maxsize=None)
def block_layout(blocks: tuple, n: int, m: int) -> BlockLayout:
    """The :class:`BlockLayout` of ``blocks`` (``((state_indices, input_indices), …)``) for ``n``, ``m``.

    Raises ``ValueError`` (naming ``separable``) unless the blocks partition
    ``range(n)`` and ``range(m)``: it runs at trace time, where ``m`` (from the guess)
    is known even when the Problem had no ``n_inputs``.
    """
    xs_all = sorted(int(i) for xs, _ in blocks for i in xs)
    us_all = sorted(int(j) for _, us in blocks for j in us)
    if xs_all != list(range(n)):
        raise ValueError(f"separable: expected the blocks' state indices to partition range({n}) (every "
                         f"state of x (n={n}) in exactly one block), got {xs_all}")
    if us_all != list(range(m)):
        raise ValueError(f"separable: expected the blocks' input indices to partition range({m}) (every "
                         f"input of u (m={m}) in exactly one block), got {us_all}")
    nb = len(blocks)
    NX = max(len(xs) for xs, _ in blocks)
    NU = max(len(us) for _, us in blocks)
    W = NX + NU
    seeds = np.zeros((W, n + m))
    x_index = np.full((nb, NX), n, dtype=np.int32)
    z_index = np.full((nb, W), n + m, dtype=np.int32)
    slot = np.zeros(n + m, dtype=np.int64)  # each z-index's padded slot in its block
    owner = np.zeros(n + m, dtype=np.int64)  # each z-index's block
    for b, (xs, us) in enumerate(blocks):
        for k, i in enumerate(xs):
            seeds[k, i] = 1.0
            x_index[b, k] = z_index[b, k] = i
            slot[i], owner[i] = k, b
        for k, j in enumerate(us):
            seeds[NX + k, n + j] = 1.0
            z_index[b, NX + k] = n + j
            slot[n + j], owner[n + j] = NX + k, b
    same = owner[:, None] == owner[None, :]
    dense_zz = np.where(same, owner[:, None] * W * W + slot[:, None] * W + slot[None, :], nb * W * W)
    dense_fz = np.where(same[:n], owner[:n, None] * NX * W + slot[:n, None] * W + slot[None, :], nb * NX * W)
    x_flat = owner[:n] * NX + slot[:n]
    return BlockLayout(seeds, x_index, z_index, dense_fz.astype(np.int32), dense_zz.astype(np.int32),
                       x_flat.astype(np.int32), NX, NU)


class Border(NamedTuple):
    """A separable structure with a border (``Problem.border``): ``blocks``, as ``Problem.separable``,
    whose rows may also depend on the border's ``states`` and ``inputs``; the border's own rows
    depend only on them.  Blocks and border together partition the states and the inputs."""

    blocks: tuple
    states: tuple
    inputs: tuple


def structure(problem):
    """The static structure of ``problem.dynamics`` that the derivatives take: ``None`` (dense),
    ``problem.separable`` (blocks) or a :class:`Border` (blocks and a border, ``Problem.border``)."""
    border = getattr(problem, "border", None)
    if border is None or problem.separable is None:
        return problem.separable
    return Border(tuple(problem.separable), tuple(border[0]), tuple(border[1]))


class BorderLayout(NamedTuple):
    """Static index tables for the derivatives of a separable ``f`` with a border (:class:`Border`).

    ``nb`` blocks and the border as block ``nb``, each in one local layout of width
    ``W = NX + NB + NUo + NS``: slots ``[own states (NX), border states (NB), own inputs (NUo),
    border inputs (NS)]`` (the border's own slots empty).  A block's rows are its own states in
    row slots ``0 … NX-1``, the border's rows the border states in slots ``NX … NX+NB-1`` (row slot
    = state slot, ``R = NX + NB``).  Seed ``c`` has a 1 at slot ``c`` of every block: own slots of
    different blocks touch disjoint rows, and a border slot is the same index in every block, so
    ``W`` directional derivatives of the stacked ``f`` give every block's columns.

    ``row_index (nb+1, R)`` / ``z_index (nb+1, W)``: global state / z-index of each row / slot
    (``n`` / ``n+m`` for an empty one); ``dense_fz (n, n+m)``: each dense entry's flat index in an
    ``(nb+1, R, W)`` block array (its size off the blocks); ``x_flat (n,)``: each state's flat index
    in an ``(nb+1, R)`` array; ``private (W,)``: the own slots; ``member (nb+1,)``: False for the
    border; ``row_valid (nb+1, R)``: rows that hold a state; ``zz_flat (nb+1, W, W)``: each block
    entry's flat index in an ``(n+m+1, n+m+1)`` array (the last row and column: empty slots)."""

    seeds: np.ndarray
    row_index: np.ndarray
    z_index: np.ndarray
    dense_fz: np.ndarray
    x_flat: np.ndarray
    private: np.ndarray
    member: np.ndarray
    row_valid: np.ndarray
    zz_flat: np.ndarray
    nx: int
    nbx: int


@functools.lru_cache(maxsize=None)
def border_layout(border: Border, n: int, m: int) -> BorderLayout:
    """The :class:`BorderLayout` of ``border`` for ``n`` states and ``m`` inputs; ``ValueError``
    (naming ``border``) unless blocks and border partition ``range(n)`` and ``range(m)``."""
    blocks = tuple((tuple(int(i) for i in xs), tuple(int(j) for j in us)) for xs, us in border.blocks)
    bx, bu = tuple(int(i) for i in border.states), tuple(int(j) for j in border.inputs)
    xs_all = sorted([i for xs, _ in blocks for i in xs] + list(bx))
    us_all = sorted([j for _, us in blocks for j in us] + list(bu))
    if xs_all != list(range(n)):
        raise ValueError(f"border: expected the blocks' and the border's states to partition range({n}), "
                         f"got {xs_all}")
    if us_all != list(range(m)):
        raise ValueError(f"border: expected the blocks' and the border's inputs to partition range({m}), "
                         f"got {us_all}")
    nb = len(blocks)
    NX = max(len(xs) for xs, _ in blocks)
    NB, NS = len(bx), len(bu)
    NUo = max(len(us) for _, us in blocks)
    R, W = NX + NB, NX + NB + NUo + NS
    row_index = np.full((nb + 1, R), n, dtype=np.int32)
    z_index = np.full((nb + 1, W), n + m, dtype=np.int32)
    for b, (xs, us) in enumerate(blocks):
        row_index[b, :len(xs)] = xs
        z_index[b, :len(xs)] = xs
        z_index[b, R:R + len(us)] = [n + j for j in us]
    for b in range(nb + 1):
        z_index[b, NX:R] = bx
        z_index[b, R + NUo:] = [n + j for j in bu]
    row_index[nb, NX:] = bx
    seeds = np.zeros((W, n + m))
    for b in range(nb + 1):
        for c in range(W):
            if z_index[b, c] < n + m:
                seeds[c, z_index[b, c]] = 1.0
    dense_fz = np.full((n, n + m), (nb + 1) * R * W, dtype=np.int64)
    x_flat = np.zeros(n, dtype=np.int64)
    for b in range(nb + 1):
        for r in range(R):
            i = row_index[b, r]
            if i >= n:
                continue
            x_flat[i] = b * R + r
            for c in range(W):
                j = z_index[b, c]
                if j < n + m:
                    dense_fz[i, j] = b * R * W + r * W + c
    private = np.zeros(W, dtype=bool)
    private[:NX] = private[R:R + NUo] = True
    member = np.arange(nb + 1) < nb
    S = n + m + 1
    zz_flat = z_index[:, :, None].astype(np.int64) * S + z_index[:, None, :]
    return BorderLayout(seeds, row_index, z_index, dense_fz.astype(np.int32), x_flat.astype(np.int32), private,
                        member, row_index < n, zz_flat.astype(np.int32), NX, NB)


def _layout_for(blocks, n, m):
    if blocks is None:
        return None
    if isinstance(blocks, Border):
        return border_layout(blocks, n, m)
    return block_layout(tuple(blocks), n, m)


def _gather_pad(a, index, axis):
    """``a`` indexed by ``index`` along ``axis``, an index of ``a.shape[axis]`` reading a zero."""
    pad = [(0, 0)] * a.ndim
    pad[axis] = (0, 1)
    return jnp.take(jnp.pad(a, pad), index, axis=axis)


def _to_dense(blocks_arr, index):
    """A dense matrix from its ``(nb, ·, ·)`` blocks by the static flat ``index`` (zero off-block)."""
    return _gather_pad(blocks_arr.reshape(-1), index, 0)


def _block_jacobian(f, x, u, t, params, lay: BlockLayout):
    """Block ``b`` of ``f_z`` as ``(nb, NX, W)``: ``W`` coloured JVPs of the stacked ``f``."""
    n = x.shape[0]
    seeds = jnp.asarray(lay.seeds, dtype=x.dtype)
    Y = jax.vmap(lambda sd: jax.jvp(lambda xx, uu: f(xx, uu, t, params), (x, u), (sd[:n], sd[n:]))[1])(seeds)
    return jnp.moveaxis(_gather_pad(Y, lay.x_index, 1), 0, -1)  # Y[c, x_index[b, r]] -> (nb, NX, W)


def _border_jacobian(f, x, u, t, params, lay: BorderLayout):
    """Every block's rows of ``f_z`` (the border's last) as ``(nb+1, R, W)``: ``W`` coloured JVPs."""
    n = x.shape[0]
    seeds = jnp.asarray(lay.seeds, dtype=x.dtype)
    Y = jax.vmap(lambda sd: jax.jvp(lambda xx, uu: f(xx, uu, t, params), (x, u), (sd[:n], sd[n:]))[1])(seeds)
    return jnp.moveaxis(_gather_pad(Y, lay.row_index, 1), 0, -1)  # Y[c, row_index[b, r]] -> (nb+1, R, W)


class Stages(NamedTuple):
    """What one RK step's derivatives need from its stages (for one grid point).

    ``X (s, n)`` the stage states, ``fz (s, n, n+m)`` the Jacobians of ``f`` there,
    ``J (s, n+m, n+m)`` the Jacobian of ``(X_i, u)`` with respect to ``z = (x, u)``.
    With ``blocks`` (separable ``f``) ``fz (s, nb, NX, W)`` and ``J (s, nb, W, W)`` hold
    only the blocks, in the padded layout of :class:`BlockLayout`.
    """

    X: jax.Array
    fz: jax.Array
    J: jax.Array


def rk_linearize(f, x, u, t, h, params, tab: Tableau, blocks=None):
    """``A = ∂F/∂x``, ``B = ∂F/∂u`` of one RK step, by the chain rule over the stages.

    ``G_i = ∂k_i/∂z = f_z(X_i, u) J_i``, ``J_i = [[I + h Σ_{j<i} a_ij G_j], [0 I]]``,
    ``[A B] = [I 0] + h Σ_i b_i G_i``.  Only the Jacobian of the continuous ``f``
    is differentiated, never the composed step (a much smaller program).
    Returns ``(A (n, n), B (n, m), Stages)``.

    ``blocks``: the separable structure of ``f`` (``Problem.separable``:
    ``((state_indices, input_indices), …)``).  Then ``f_z``, every ``G_i``, ``J_i`` and
    ``[A B]`` have the same block structure, so ``f_z`` comes from ``W`` (largest
    block width) coloured JVPs instead of ``n + m``, and the chain rule runs on the
    blocks (batched small matrix products) instead of dense ``n × (n+m)`` matrices:
    O(V) work instead of O(V²)–O(V³) for V stacked vehicles.  Only ``A``, ``B`` are
    made dense.  Exact only if ``f`` really is separable as declared: a wrong
    declaration silently drops the cross terms (see
    :func:`pronto_jax.core.problem.check_separable`).
    """
    n, m = x.shape[0], u.shape[0]
    s = len(tab.b)
    lay = _layout_for(blocks, n, m)
    if lay is None:
        jac = jax.jacfwd(lambda xx, uu, tt: f(xx, uu, tt, params), argnums=(0, 1))
        top0 = jnp.concatenate([jnp.eye(n), jnp.zeros((n, m))], axis=1)
        bottom = jnp.concatenate([jnp.zeros((m, n)), jnp.eye(m)], axis=1)

        def fz_at(Xi, ti):
            fx, fu = jac(Xi, u, ti)
            return jnp.concatenate([fx, fu], axis=1)

        def matmul(a, b):
            return a @ b
    elif isinstance(lay, BorderLayout):
        nb1, R = lay.row_index.shape
        W = lay.z_index.shape[1]
        top0 = jnp.asarray(np.eye(R, W)[None] * lay.row_valid[:, :, None], dtype=x.dtype)  # (nb+1, R, W)
        bottom = jnp.broadcast_to(jnp.eye(W - R, W, R, dtype=x.dtype), (nb1, W - R, W))
        member = jnp.asarray(lay.member, dtype=x.dtype)[:, None, None]
        border_rows = jnp.asarray(np.arange(R) >= lay.nx, dtype=x.dtype)[:, None]

        def fz_at(Xi, ti):
            return _border_jacobian(f, Xi, u, ti, params, lay)

        def matmul(a, b):
            return jnp.einsum("bij,bjk->bik", a, b)
    else:
        nb, NX, NU = lay.x_index.shape[0], lay.nx, lay.nu
        top0 = jnp.broadcast_to(jnp.eye(NX, NX + NU, dtype=x.dtype), (nb, NX, NX + NU))
        bottom = jnp.broadcast_to(jnp.eye(NU, NX + NU, NX, dtype=x.dtype), (nb, NU, NX + NU))

        def fz_at(Xi, ti):
            return _block_jacobian(f, Xi, u, ti, params, lay)

        def matmul(a, b):
            return jnp.einsum("bij,bjk->bik", a, b)
    # The stage states need only the stage values; the Jacobians of f at all of them are then
    # one vmap (one copy of the Jacobian in the program, not s), and the chain rule after it.
    Xs, _ = _stages(f, x, u, t, h, params, tab)
    fzs = jax.vmap(fz_at)(jnp.stack(Xs), t + jnp.asarray(tab.c, x.dtype) * h)
    Js, Gs = [], []
    for i in range(s):
        rows = _combine(tab, h, i, top0, Gs)
        if isinstance(lay, BorderLayout):  # every block's border rows are the border's own
            rows = rows * member + rows[-1][None] * border_rows
        Ji = jnp.concatenate([rows, bottom], axis=-2)
        Js.append(Ji), Gs.append(matmul(fzs[i], Ji))
    AB = top0 + h * sum(float(tab.b[i]) * Gs[i] for i in range(s) if tab.b[i] != 0.0)
    if lay is not None:
        AB = _to_dense(AB, lay.dense_fz)
    return AB[:, :n], AB[:, n:], Stages(jnp.stack(Xs), fzs, jnp.stack(Js))


def rk_weighted_hessian(f, stages: Stages, u, t, h, params, tab: Tableau, q, blocks=None):
    """``∇²_z (qᵀ F(z))`` of one RK step from its stages (the second-order adjoint).

    Stage adjoints ``μ_i = h b_i q + h Σ_{j>i} a_ji f_x(X_j)ᵀ μ_j``; then
    ``∇²(qᵀF) = Σ_i J_iᵀ ∇²_{(x,u)}(μ_iᵀ f)(X_i, u) J_i``.

    ``blocks`` (as in :func:`rk_linearize`, whose block-form ``stages`` it needs):
    ``μᵀf = Σ_b μ_bᵀ f_b(z_b)`` has a block-diagonal Hessian in ``z``, so it comes from
    ``W`` Hessian-vector products (forward over reverse) with the coloured seeds
    instead of a dense ``jax.hessian``, and the adjoints and ``J_iᵀ H J_i`` run block by
    block; only the result is made dense.
    """
    n = stages.X.shape[-1]
    m = u.shape[-1]
    s = len(tab.b)
    lay = _layout_for(blocks, n, m)
    if isinstance(lay, BorderLayout):
        return _border_weighted_hessian(f, stages, u, t, h, params, tab, q, lay)
    if lay is None:
        qq = q

        def fx_t_mu(fz, mu):
            return fz[:, :n].T @ mu
    else:
        NX = lay.nx
        qq = _gather_pad(q, lay.x_index, 0)  # (nb, NX)

        def fx_t_mu(fz, mu):
            return jnp.einsum("bri,br->bi", fz[:, :, :NX], mu)
    mu = _stage_adjoints(tab, h, qq, stages.fz, fx_t_mu)

    def weighted_f(z, ti, mu_i):
        return mu_i @ f(z[:n], z[n:], ti, params)

    z = jnp.concatenate([stages.X, jnp.broadcast_to(u, (s,) + u.shape)], axis=1)
    tc = t + jnp.asarray(tab.c) * h
    if lay is None:
        H = jax.vmap(jax.hessian(weighted_f))(z, tc, mu)
        return jnp.einsum("sai,sab,sbj->ij", stages.J, H, stages.J)
    seeds = jnp.asarray(lay.seeds, dtype=z.dtype)
    grad = jax.grad(weighted_f)

    def block_hessian(zi, ti, mu_i):
        Y = jax.vmap(lambda sd: jax.jvp(lambda zz: grad(zz, ti, mu_i), (zi,), (sd,))[1])(seeds)
        return jnp.moveaxis(_gather_pad(Y, lay.z_index, 1), 0, -1)  # Y[c, z_index[b, a]] -> (nb, W, W)

    mu_dense = mu.reshape(s, -1)[:, lay.x_flat]  # (s, n)
    H = jax.vmap(block_hessian)(z, tc, mu_dense)  # (s, nb, W, W)
    Wb = jnp.einsum("sbai,sbac,sbcj->bij", stages.J, H, stages.J)
    return _to_dense(Wb, lay.dense_zz)


def _stage_adjoints(tab: Tableau, h, qq, fz, fx_t_mu):
    """The RK stages' adjoints ``(s, …)`` of a costate ``qq`` (in the layout ``fx_t_mu`` takes):
    ``μ_i = h b_i q + Σ_{j>i} h a_ji f_x(stage j)ᵀ μ_j``, from the last stage back."""
    s = len(tab.b)
    mus = [None] * s
    for i in reversed(range(s)):
        mu = h * float(tab.b[i]) * qq
        for j in range(i + 1, s):
            if tab.a[j, i] != 0.0:
                mu = mu + (h * tab.a[j, i]) * fx_t_mu(fz[j], mus[j])
        mus[i] = mu
    return jnp.stack(mus)


def _border_weighted_hessian(f, stages: Stages, u, t, h, params, tab: Tableau, q, lay: BorderLayout):
    """:func:`rk_weighted_hessian` for a separable ``f`` with a border (:class:`BorderLayout`).

    The stage adjoints block by block: a block's own rows from its own rows of ``f_xᵀμ``, the
    border's rows from the sum over every block's border columns.  The Hessian of
    ``μᵀf = Σ_b μ_bᵀ f_b(own_b, border) + μ_βᵀ f_β(border)`` from ``W`` coloured Hessian-vector
    products: a block's own rows are exact (blocks do not couple), its border rows against its own
    columns by symmetry, and the border-border part (the sum over all blocks) goes to the border
    block alone; ``Σ_i J_iᵀ H_i J_i`` block by block, added into the dense result."""
    n = stages.X.shape[-1]
    m = u.shape[-1]
    s = len(tab.b)
    dt = stages.X.dtype
    R = lay.row_index.shape[1]
    qq = _gather_pad(q, lay.row_index, 0)  # (nb+1, R)
    own_rows = jnp.asarray(lay.row_valid & lay.member[:, None] & (np.arange(R) < lay.nx)[None], dtype=dt)
    border_rows = jnp.asarray(np.arange(R) >= lay.nx, dtype=dt)

    def fx_t_mu(fz, mu):
        v = jnp.einsum("bri,br->bi", fz[:, :, :R], mu)  # (nb+1, R): columns in state slots
        return (v * own_rows).at[-1].add(jnp.sum(v, axis=0) * border_rows)

    mu = _stage_adjoints(tab, h, qq, stages.fz, fx_t_mu)

    def weighted_f(z, ti, mu_i):
        return mu_i @ f(z[:n], z[n:], ti, params)

    z = jnp.concatenate([stages.X, jnp.broadcast_to(u, (s,) + u.shape)], axis=1)
    tc = t + jnp.asarray(tab.c) * h
    grad = jax.grad(weighted_f)

    mu_dense = mu.reshape(s, -1)[:, lay.x_flat]  # (s, n)
    H = jax.vmap(lambda zi, ti, mu_i: _border_blocks_hessian(lambda zz: grad(zz, ti, mu_i), zi, lay))(z, tc, mu_dense)
    Wb = jnp.einsum("sbai,sbac,sbcj->bij", stages.J, H, stages.J)  # (nb+1, W, W)
    return _border_dense(Wb, lay, n + m)


def _border_blocks_hessian(grad, z, lay: BorderLayout):
    """The blocks ``(nb+1, W, W)`` of the Hessian of a scalar with the border structure (a sum of
    terms each in one block's and the border's variables), from ``W`` coloured Hessian-vector
    products of its gradient ``grad`` at ``z``: a block's own rows are exact (blocks do not
    couple), its border rows against its own columns by symmetry, and the border-border part
    (the sum over the blocks) goes to the border block alone; :func:`_border_dense` adds them up."""
    dt = z.dtype
    seeds = jnp.asarray(lay.seeds, dtype=dt)
    p = jnp.asarray(lay.private, dtype=dt)
    member = jnp.asarray(lay.member, dtype=dt)[:, None, None]
    Y = jax.vmap(lambda sd: jax.jvp(grad, (z,), (sd,))[1])(seeds)
    raw = jnp.moveaxis(_gather_pad(Y, lay.z_index, 1), 0, -1)  # raw[b, a, c] = Y[c, z_index[b, a]]
    rp = raw * p[:, None]  # own rows: exact
    hm = rp + jnp.swapaxes(rp, -1, -2) * (1.0 - p)[:, None]  # shared rows x own columns by symmetry
    hb = raw * ((1.0 - p)[:, None] * (1.0 - p)[None, :])  # the border block: shared x shared (the sum)
    return member * hm + (1.0 - member) * hb


def _border_dense(Hb, lay: BorderLayout, nz: int):
    """The dense ``(nz, nz)`` sum of the blocks ``Hb (nb+1, W, W)`` at their z-indices."""
    S = nz + 1
    dense = jnp.zeros((S * S,), Hb.dtype).at[lay.zz_flat.reshape(-1)].add(Hb.reshape(-1))
    return dense.reshape(S, S)[:nz, :nz]


def border_hessian(fun, z, border: Border, n: int):
    """``∇²fun(z)`` ``(n+m, n+m)`` of a scalar ``fun`` of ``z = (x, u)`` that is a sum of terms each
    in one block's and the border's variables (:class:`Border`; the running cost and barriers of
    a problem with ``Problem.border``), from ``W`` coloured Hessian-vector products."""
    nz = z.shape[0]
    lay = border_layout(border, n, nz - n)
    return _border_dense(_border_blocks_hessian(jax.grad(fun), z, lay), lay, nz)


def stability_polynomial(tab: Tableau) -> np.ndarray:
    """Coefficients ``(s + 1,)`` (of ``z^0 … z^s``) of the method's stability function.

    One step on ``x' = λ x`` multiplies ``x`` by ``R(hλ)``; for an explicit tableau
    ``R(z) = 1 + z bᵀ (I − z a)⁻¹ 1 = 1 + Σ_k z^{k+1} bᵀ a^k 1`` (``a`` is nilpotent).
    RK4's is ``1 + z + z²/2 + z³/6 + z⁴/24``.
    """
    s = len(tab.b)
    coef = np.zeros(s + 1)
    coef[0] = 1.0
    v = np.ones(s)
    for k in range(s):
        coef[k + 1] = float(tab.b @ v)
        v = tab.a @ v
    return coef


def stable_step(eigenvalues, integrator="rk4") -> float:
    """The longest step ``h`` (s) at which ``integrator`` is stable for every decaying mode.

    ``eigenvalues``: rates ``λ`` (1/s, complex) of the linearised dynamics; those with
    ``Re λ < 0`` decay, and one step multiplies them by ``R(hλ)``
    (:func:`stability_polynomial`): the result is the largest ``h`` with ``|R(h' λ)| ≤ 1``
    for all ``h' ≤ h`` and every decaying ``λ`` (``inf`` when none decays).  Growing modes
    (``Re λ ≥ 0``) grow in continuous time too and are left to the regulator.  Beyond this
    step the discrete problem has an unstable mode that the dynamics do not have: its
    rollouts blow up (RK4: ``h |λ| ≤ 2.785`` on the real axis).
    """
    lam = np.asarray(eigenvalues, dtype=complex).ravel()
    lam = lam[(lam.real < 0) & np.isfinite(lam)]
    if lam.size == 0:
        return float("inf")
    # A polynomial with real coefficients: λ and its conjugate leave at the same step.  Along a
    # ray only the fastest mode matters, and modes along a path (a current that varies) fill
    # many directions: one ray per direction to 1e-4 rad, the fastest mode in it (its own
    # direction; a lone mode's step is exact).
    lam = np.where(lam.imag < 0, lam.conj(), lam)
    r_all = np.abs(lam)
    keys = np.round(np.angle(lam), 4)
    order = np.lexsort((-r_all, keys))  # by direction, the fastest first within one
    first_of = np.ones(order.size, bool)
    first_of[1:] = keys[order][1:] != keys[order][:-1]
    lam = lam[order][first_of]
    coef = stability_polynomial(tableau(integrator))[::-1]
    r = np.abs(lam)
    d = lam / r

    def unstable(s):  # |R(s d)| > 1 for s (.., k) along each ray d
        return np.abs(np.polyval(coef, s * d[:, None])) > 1.0 + 1e-12

    # The first exit from the stability region along each ray: a scan at 1e-2 of h |λ|
    # (the regions of the methods here have no excursion that narrow), then bisection
    # to 1e-9 between the last stable and the first unstable point of the scan.
    s = np.linspace(0.0, 8.0, 801)[1:]
    bad = unstable(s[None, :])
    never = ~bad.any(axis=1)
    first = np.argmax(bad, axis=1)
    lo = np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0)
    hi = s[first]
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        u = unstable(mid[:, None])[:, 0]
        lo, hi = np.where(u, lo, mid), np.where(u, mid, hi)
    s_max = np.where(never, np.inf, lo)
    return float(np.min(s_max / r))
