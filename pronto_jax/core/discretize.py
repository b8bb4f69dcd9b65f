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


def _layout_for(blocks, n, m):
    return None if blocks is None else block_layout(tuple(blocks), n, m)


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
        Ji = jnp.concatenate([_combine(tab, h, i, top0, Gs), bottom], axis=-2)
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
    if lay is None:
        qq = q

        def fx_t_mu(fz, mu):
            return fz[:, :n].T @ mu
    else:
        NX = lay.nx
        qq = _gather_pad(q, lay.x_index, 0)  # (nb, NX)

        def fx_t_mu(fz, mu):
            return jnp.einsum("bri,br->bi", fz[:, :, :NX], mu)
    mus = [None] * s
    for i in reversed(range(s)):
        mu = h * float(tab.b[i]) * qq
        for j in range(i + 1, s):
            if tab.a[j, i] != 0.0:
                mu = mu + (h * tab.a[j, i]) * fx_t_mu(stages.fz[j], mus[j])
        mus[i] = mu
    mu = jnp.stack(mus)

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
    # Modes along a path repeat to many digits: one ray per distinct mode (to 1e-9 relative).
    scale = float(np.max(np.abs(lam)))
    lam = np.unique(np.round(lam / scale, 9)) * scale
    lam = lam[lam.real < 0]
    if lam.size == 0:
        return float("inf")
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
