"""The Medusa vehicle: planar hull, two stern thrusters, DC-motor power.

State x = (x, y, psi, u_r, v_r, r), shape (6,): inertial position (m), heading (rad, NED:
psi increases turning to starboard), surge and sway velocity relative to the water (m/s),
yaw rate r = psi_dot (rad/s). Input u = (n_ps, n_sb), shape (2,): port and starboard
propeller speeds (rps), valid for n > 0. Index constants IX ... IR, INPS, INSB name the
layout; no other module should index a state or input with a bare number.

Equations, V_c the inertial current:

    x_dot   = u_r cos psi - v_r sin psi + V_cx
    y_dot   = u_r sin psi + v_r cos psi + V_cy
    psi_dot = r
    m_u u_r_dot = tau_u + m_v v_r r - d_u u_r
    m_v v_r_dot =       - m_u u_r r - d_v v_r
    m_r r_dot   = tau_r + m_uv u_r v_r - d_r r

with d_u = -X_u - X_|u|u |u_r| etc., where |z| is replaced by the smooth
sqrt(z^2 + eps^2) (eps = 1e-3) so that the dynamics are C^inf, as PRONTO's second-order
(Newton) step needs. Thrust T = rho D^4 K_T0 n^2 + rho D^3 K_T1 v_a n (open-water K_T linear
in J_0 = v_a / (n D), multiplied out so there is no division by n), tau_u = T_ps + T_sb,
tau_r = l (T_ps - T_sb): the port thruster sits at body y = -l, so a faster port propeller
yaws the vehicle to starboard (psi increasing).

The physics formula is written once against an ``Ops`` namespace (pronto_jax.ocean.currents): the
jax.numpy default serves the solver, ``casadi_ops()`` serves the CasADi / IPOPT peer
(``dynamics_casadi``, ``power_casadi``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from pronto_jax.ocean import currents as _currents
from pronto_jax.ocean.currents import Ops, casadi_ops, jnp_ops

__all__ = [
    "STATE",
    "INPUT",
    "STATE_UNITS",
    "INPUT_UNITS",
    "N_STATES",
    "N_INPUTS",
    "IX",
    "IY",
    "IPSI",
    "IU",
    "IV",
    "IR",
    "INPS",
    "INSB",
    "MedusaParams",
    "smooth_abs",
    "damping",
    "thrust",
    "advance_speeds",
    "generalized_forces",
    "dynamics",
    "make_dynamics",
    "make_params",
    "dynamics_casadi",
    "armature_currents",
    "motor_voltages",
    "power",
    "power_casadi",
    "energy_wh",
    "propeller_constraint",
    "velocity_modes",
]

# --------------------------------------------------------------------------- layout

STATE = ("x", "y", "psi", "u_r", "v_r", "r")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT = ("n_ps", "n_sb")
INPUT_UNITS = ("rps", "rps")
N_STATES = len(STATE)  # n = 6
N_INPUTS = len(INPUT)  # m = 2
IX, IY, IPSI, IU, IV, IR = range(N_STATES)  # indices into STATE
INPS, INSB = range(N_INPUTS)  # indices into INPUT


# --------------------------------------------------------------------------- parameters


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MedusaParams:
    """Medusa model parameters (SI units); every field is a pytree leaf.

    Build checked instances with ``MedusaParams.create(**overrides)``; the plain constructor
    does not validate (JAX rebuilds the object with tracer leaves under jit / vmap / grad).

    Provenance:

    - m = 30 kg, I_z = 4.14 kg m^2; added masses X_udot = -20 kg, Y_vdot = -30 kg,
      N_rdot = -0.5 kg m^2: DSOR simulator configs for Medusa (dsor-isr/farol, farol_gazebo).
    - linear damping X_u = -0.2 kg/s, Y_v = -55.1 kg/s, N_r = -4.14 kg m^2/s; quadratic
      X_uu = X_|u|u = -25 kg/m, Y_vv = Y_|v|v = -101.3 kg/m, N_rr = N_|r|r = -6.23 kg m^2:
      same configs (farol_gazebo).
    - l = 0.15 m: thruster lateral offset, same configs.
    - rho = 1025 kg/m^3: sea water.
    - D = 0.07 m: estimate; with K_T0 reproduces the simulator's static thrust
      T = 6.4e-3 n^2 N (36 N at 75 rps).
    - K_T0 = 0.26, K_T1 = -0.26/0.9: estimate, linear K_T(J_0) falling to zero at J_0 = 0.9.
    - R_a = 0.1 Ohm, K_e = 0.03 V s/rad: estimates (DC motor, inductance neglected).
    - I_ps_coeffs, I_sb_coeffs: measured armature current polynomials in n (rps), coefficients
      of (n^3, n^2, n, 1) in A (Seabotix HPDC1507 measurements).
    - n_min = 1 rps, n_max = 75 rps: propeller speed bounds (thrust model valid for n > 0).
    - eps_abs = 1e-3 (m/s, rad/s): smoothing of |z| ~ sqrt(z^2 + eps^2) in the damping.

    Derived (never typed twice): m_u = m - X_udot = 50 kg, m_v = m - Y_vdot = 60 kg,
    m_r = I_z - N_rdot = 4.64 kg m^2, m_uv = m_u - m_v = -10 kg.
    """

    m: Any = 30.0
    I_z: Any = 4.14
    X_udot: Any = -20.0
    Y_vdot: Any = -30.0
    N_rdot: Any = -0.5
    X_u: Any = -0.2
    Y_v: Any = -55.1
    N_r: Any = -4.14
    X_uu: Any = -25.0
    Y_vv: Any = -101.3
    N_rr: Any = -6.23
    l: Any = 0.15
    rho: Any = 1025.0
    D: Any = 0.07
    K_T0: Any = 0.26
    K_T1: Any = -0.26 / 0.9
    R_a: Any = 0.1
    K_e: Any = 0.03
    I_ps_coeffs: Any = (0.1142e-3, 0.4355e-3, 23.5331e-3, 8.2628e-3)
    I_sb_coeffs: Any = (0.1175e-3, 0.5602e-3, 29.4185e-3, 14.3139e-3)
    n_min: Any = 1.0
    n_max: Any = 75.0
    eps_abs: Any = 1e-3

    # ---- derived quantities
    @property
    def m_u(self):
        """Surge mass m - X_udot (kg)."""
        return self.m - self.X_udot

    @property
    def m_v(self):
        """Sway mass m - Y_vdot (kg)."""
        return self.m - self.Y_vdot

    @property
    def m_r(self):
        """Yaw inertia I_z - N_rdot (kg m^2)."""
        return self.I_z - self.N_rdot

    @property
    def m_uv(self):
        """m_u - m_v (kg)."""
        return self.m_u - self.m_v

    # ---- construction with checks
    @classmethod
    def create(cls, **overrides) -> "MedusaParams":
        """The default parameters with ``overrides`` applied, validated (raises ValueError)."""
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise TypeError(f"MedusaParams has no parameter(s) {sorted(unknown)}")
        return cls(**overrides).validate()

    def replace(self, **changes) -> "MedusaParams":
        """A validated copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes).validate()

    def validate(self) -> "MedusaParams":
        """Check physical sense; returns self. Raises ValueError naming the parameter.

        Skipped (returns self unchecked) when any leaf is a JAX tracer, i.e. inside jit,
        vmap or grad. Works on stacked (batched) parameter sets: every entry is checked.
        """
        leaves = jax.tree.leaves(self)
        if any(isinstance(a, jax.core.Tracer) for a in leaves):
            return self
        values = {}
        for f in dataclasses.fields(self):
            try:
                v = np.asarray(getattr(self, f.name), dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"MedusaParams: {f.name!r} is not numeric") from exc
            if not np.all(np.isfinite(v)):
                raise ValueError(f"MedusaParams: {f.name!r} must be finite (got {v})")
            values[f.name] = v
        for name in ("I_ps_coeffs", "I_sb_coeffs"):
            c = getattr(self, name)
            count = len(c) if isinstance(c, (tuple, list)) else np.shape(c)[-1:]
            if count not in (4, (4,)):
                raise ValueError(f"MedusaParams: {name!r} needs 4 coefficients (n^3, n^2, n, 1)")

        def positive(name, v, what=""):
            if not np.all(v > 0):
                raise ValueError(f"MedusaParams: {name!r}{what} must be positive (got {v})")

        for name in ("m", "I_z", "l", "rho", "D", "eps_abs"):
            positive(name, values[name])
        positive("m_u", values["m"] - values["X_udot"], " = m - X_udot")
        positive("m_v", values["m"] - values["Y_vdot"], " = m - Y_vdot")
        positive("m_r", values["I_z"] - values["N_rdot"], " = I_z - N_rdot")
        for name in ("X_u", "Y_v", "N_r", "X_uu", "Y_vv", "N_rr"):
            if not np.all(values[name] <= 0):
                raise ValueError(
                    f"MedusaParams: damping derivative {name!r} must be <= 0 "
                    f"(got {values[name]}; positive values feed energy in)"
                )
        positive("n_min", values["n_min"], " (thrust model valid for n > 0)")
        if not np.all(values["n_min"] < values["n_max"]):
            raise ValueError(
                f"MedusaParams: 'n_min' must be < 'n_max' "
                f"(got n_min={values['n_min']}, n_max={values['n_max']})"
            )
        return self


# --------------------------------------------------------------------------- hull and thrusters


def smooth_abs(z, eps, ops: Ops = jnp_ops):
    """|z| ~ sqrt(z^2 + eps^2): C^inf, error at most eps (at z = 0)."""
    return ops.sqrt(z * z + eps * eps)


def damping(u_r, v_r, r, params: MedusaParams, ops: Ops = jnp_ops):
    """(d_u, d_v, d_r) = (-X_u - X_|u|u |u_r|, -Y_v - Y_|v|v |v_r|, -N_r - N_|r|r |r|).

    Units kg/s, kg/s, kg m^2/s; |.| is ``smooth_abs``.
    """
    p, e = params, params.eps_abs
    d_u = -p.X_u - p.X_uu * smooth_abs(u_r, e, ops)
    d_v = -p.Y_v - p.Y_vv * smooth_abs(v_r, e, ops)
    d_r = -p.N_r - p.N_rr * smooth_abs(r, e, ops)
    return d_u, d_v, d_r


def thrust(n, v_a, params: MedusaParams):
    """Open-water thrust (N): T = rho D^4 K_T0 n^2 + rho D^3 K_T1 v_a n, n > 0 in rps.

    Equals rho D^4 K_T(J_0) n^2 with K_T = K_T0 + K_T1 J_0, J_0 = v_a / (n D); v_a in m/s.
    Elementwise in n and v_a; plain arithmetic, so it works on CasADi symbols too.
    """
    p = params
    return p.rho * p.D**4 * p.K_T0 * n * n + p.rho * p.D**3 * p.K_T1 * v_a * n


def advance_speeds(x, params: MedusaParams):
    """Axial water speeds at the propellers (m/s): (u_r + l r, u_r - l r) for (port, stbd).

    The port propeller sits at body y = -l, so in a starboard turn (r > 0) it is the outer
    one and sees the faster water. x: (6,) state.
    """
    u_r, r = x[IU], x[IR]
    return u_r + params.l * r, u_r - params.l * r


def generalized_forces(x, u, params: MedusaParams):
    """(tau_u, tau_r) = (T_ps + T_sb, l (T_ps - T_sb)): surge force (N), yaw moment (N m)."""
    v_ps, v_sb = advance_speeds(x, params)
    t_ps = thrust(u[INPS], v_ps, params)
    t_sb = thrust(u[INSB], v_sb, params)
    return t_ps + t_sb, params.l * (t_ps - t_sb)


def _state_derivative(x, u, params: MedusaParams, v_c, ops: Ops):
    """dx/dt (6,) of the Medusa equations, given the current v_c = (V_cx, V_cy) at x."""
    p = params
    psi, u_r, v_r, r = x[IPSI], x[IU], x[IV], x[IR]
    c, s = ops.cos(psi), ops.sin(psi)
    tau_u, tau_r = generalized_forces(x, u, p)
    d_u, d_v, d_r = damping(u_r, v_r, r, p, ops)
    rates = [None] * N_STATES
    rates[IX] = u_r * c - v_r * s + v_c[0]
    rates[IY] = u_r * s + v_r * c + v_c[1]
    rates[IPSI] = r
    rates[IU] = (tau_u + p.m_v * v_r * r - d_u * u_r) / p.m_u
    rates[IV] = (-p.m_u * u_r * r - d_v * v_r) / p.m_v
    rates[IR] = (tau_r + p.m_uv * u_r * v_r - d_r * r) / p.m_r
    return ops.stack(rates)


#: numpy (complex-capable) operations, for :func:`velocity_modes`' complex-step derivatives
_np_ops = Ops(sin=np.sin, cos=np.cos, tanh=np.tanh, sqrt=np.sqrt, stack=np.stack)


def velocity_modes(x, u, params: MedusaParams) -> np.ndarray:
    """Eigenvalues ``(K, 3)`` (1/s, complex) of ∂(u̇_r, v̇_r, ṙ)/∂(u_r, v_r, r) at states ``x (K, 6)``
    and inputs ``u (K, 2)``: the rates of the hull's fast modes (damping, thrust, Munk coupling).

    The velocity equations do not involve the position, the heading or the current, and
    ẋ, ẏ, ψ̇ do not feed back into them, so these, with the current's gradient (slow), are the
    whole spectrum of the linearised dynamics.  Exact derivatives on the host by complex steps
    (numpy, no JAX compile): used to choose a stable grid step (:func:`pronto_jax.core.discretize.stable_step`).
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    p = dataclasses.replace(params, **{f.name: _host_value(getattr(params, f.name)) for f in dataclasses.fields(params)})
    zero = (0.0, 0.0)
    J = np.empty((x.shape[0], 3, 3))
    step = 1e-20
    for j, k in enumerate((IU, IV, IR)):
        xc = x.astype(complex).T.copy()
        xc[k] = xc[k] + 1j * step
        rates = _state_derivative(xc, u.T, p, zero, _np_ops)
        J[:, :, j] = (np.asarray(rates)[[IU, IV, IR]].imag / step).T
    return np.linalg.eigvals(J)


def _host_value(v):
    return tuple(float(a) for a in v) if isinstance(v, (tuple, list)) else float(np.asarray(v))


def dynamics(x, u, t, vehicle_params: MedusaParams, current_fn: Callable, current_params):
    """Medusa dx/dt (6,) for x (6,), u (2,) rps, t (s), current V_c = current_fn(x, y, t, cp).

    Pure jax.numpy, C^inf in (x, u) (and in the parameters); see the module docstring.
    """
    x = jnp.asarray(x)
    u = jnp.asarray(u)
    v_c = current_fn(x[IX], x[IY], t, current_params)
    return _state_derivative(x, u, vehicle_params, v_c, jnp_ops)


@functools.lru_cache(maxsize=None)
def _make_dynamics(current_fn: Callable) -> Callable:
    def f(x, u, t, params):
        """Medusa dx/dt (6,); params = {"vehicle": MedusaParams, "current": current params}."""
        return dynamics(x, u, t, params["vehicle"], current_fn, params["current"])

    f.__name__ = f"medusa_dynamics[{getattr(current_fn, '__name__', repr(current_fn))}]"
    f.current_fn = current_fn
    return f


def make_dynamics(current_fn: Callable | _currents.Current | None = None) -> Callable:
    """The solver-facing ``f(x, u, t, params) -> dx/dt`` for one Medusa in a fixed current field.

    ``params = {"vehicle": MedusaParams, "current": <current params pytree>}`` (see
    ``make_params``). The current *function* is static; it may be a current function, a
    ``currents.Current`` (its fn is used) or None (still water). The result is cached per
    current function: the same object comes back every time, so jit caches keyed on the
    function identity hit.
    """
    if current_fn is None:
        current_fn = _currents.no_current
    elif isinstance(current_fn, _currents.Current):
        current_fn = current_fn.fn
    return _make_dynamics(current_fn)


def make_params(vehicle: MedusaParams | None = None, current: Any = None) -> dict:
    """The params pytree of ``make_dynamics``: {"vehicle": ..., "current": ...}.

    ``current`` may be a ``currents.Current`` (its params are taken) or the params themselves.
    """
    if vehicle is None:
        vehicle = MedusaParams()
    if isinstance(current, _currents.Current):
        current = current.params
    return {"vehicle": vehicle, "current": current}


def _params_as_floats(params: MedusaParams) -> MedusaParams:
    """Leaves to Python floats (or tuples of floats) for symbolic evaluation."""
    return jax.tree.map(lambda a: float(np.asarray(a)), params)


def dynamics_casadi(x, u, t, vehicle_params: MedusaParams, current_kind, current_params=None):
    """Medusa dx/dt as a CasADi (6, 1) expression for SX/MX x (6,) and u (2,).

    The same formula as ``dynamics``. current_kind: "none", "uniform", "shear_tanh" or a
    built-in ``currents.Current`` (then current_params is taken from it).
    """
    if isinstance(current_kind, _currents.Current):
        current_kind, current_params = current_kind.kind, current_kind.params
    p = _params_as_floats(vehicle_params)
    v_c = _currents.current_casadi(current_kind, x[IX], x[IY], t, current_params)
    return _state_derivative(x, u, p, v_c, casadi_ops())


# --------------------------------------------------------------------------- electrical power


def _cubic(coeffs, n):
    """c3 n^3 + c2 n^2 + c1 n + c0 by Horner; coeffs = (c3, c2, c1, c0)."""
    c3, c2, c1, c0 = coeffs[0], coeffs[1], coeffs[2], coeffs[3]
    return ((c3 * n + c2) * n + c1) * n + c0


def armature_currents(u, params: MedusaParams):
    """Measured armature currents (I_ps, I_sb) in A from the cubic polynomials in n (rps)."""
    return _cubic(params.I_ps_coeffs, u[INPS]), _cubic(params.I_sb_coeffs, u[INSB])


def motor_voltages(u, params: MedusaParams):
    """(V_ps, V_sb) in V: V = R_a I + K_e 2 pi n (DC motor, inductance neglected)."""
    i_ps, i_sb = armature_currents(u, params)
    w = 2.0 * math.pi
    return (
        params.R_a * i_ps + params.K_e * w * u[INPS],
        params.R_a * i_sb + params.K_e * w * u[INSB],
    )


def power(u, params: MedusaParams):
    """Electrical power (W) of both motors: P = V_ps I_ps + V_sb I_sb; u: (2,) rps."""
    i_ps, i_sb = armature_currents(u, params)
    v_ps, v_sb = motor_voltages(u, params)
    return v_ps * i_ps + v_sb * i_sb


def power_casadi(u, params: MedusaParams):
    """``power`` as a CasADi expression for SX/MX u (2,)."""
    return power(u, _params_as_floats(params))


def energy_wh(t_or_h, u, params: MedusaParams):
    """Mission energy (Wh) of a zero-order-hold input sequence: E = sum_k h_k P(u_k) / 3600.

    t_or_h: the time grid t (N+1,) in s, or a scalar step h (s) for a uniform grid;
    u: (N, 2) in rps.
    """
    u = jnp.asarray(u)
    p_k = jax.vmap(power, in_axes=(0, None))(u, params)
    t_or_h = jnp.asarray(t_or_h)
    h = jnp.diff(t_or_h) if t_or_h.ndim == 1 else t_or_h
    return jnp.sum(h * p_k) / 3600.0


# --------------------------------------------------------------------------- input constraint


def propeller_constraint(u, params: MedusaParams):
    """c (2,) = -(n - n_max)(n - n_min) / ((n_max - n_min)/2)^2 for (port, stbd).

    Feasible where c >= 0; c = 1 at mid-range and 0 at the bounds (order one for the barrier).
    """
    n = jnp.stack([u[INPS], u[INSB]])
    half = 0.5 * (params.n_max - params.n_min)
    return -(n - params.n_max) * (n - params.n_min) / (half * half)
