"""Vehicle models. ``medusa``: the Medusa-class marine vehicle."""

from pronto_jax.vehicles import medusa
from pronto_jax.vehicles.medusa import INPUT, STATE, MedusaParams, make_dynamics, make_params

__all__ = ["medusa", "MedusaParams", "make_dynamics", "make_params", "STATE", "INPUT"]
