"""Vehicle models. ``medusa``: the Medusa-class marine vehicle (shared/MEDUSA.md)."""

from . import medusa
from .medusa import (
    INPUT,
    STATE,
    MedusaParams,
    make_dynamics,
    make_params,
)

__all__ = ["medusa", "MedusaParams", "make_dynamics", "make_params", "STATE", "INPUT"]
