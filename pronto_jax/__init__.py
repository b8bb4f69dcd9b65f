"""pronto_jax: PRONTO trajectory optimisation in JAX for marine vehicles.

Importing this package enables float64 in JAX (``jax_enable_x64``): every
array in a solve is double precision.
"""
import jax

jax.config.update("jax_enable_x64", True)

from .barrier import barrier, hockey_stick  # noqa: E402
from .discretize import RK4, INTEGRATORS  # noqa: E402
from .options import Options  # noqa: E402
from .problem import Problem  # noqa: E402
from .solution import STATUS_NAMES, History, Solution, status_name  # noqa: E402
from .solver import solve  # noqa: E402

__all__ = ["Problem", "Options", "Solution", "History", "solve", "barrier", "hockey_stick",
           "RK4", "INTEGRATORS", "STATUS_NAMES", "status_name"]
__version__ = "0.1.0"
