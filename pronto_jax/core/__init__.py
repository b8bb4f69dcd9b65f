"""The PRONTO core: any twice-differentiable problem, solved by projected Newton descent.

Lowest domain layer; imports nothing of pronto_jax but :mod:`pronto_jax.runtime`.  Read in this
order: :mod:`.problem` (what a problem is), :mod:`.options`, :mod:`.solver` (the loop), then
:mod:`.derivatives`, :mod:`.descent` (the LQ sweep, with free parameters as a mode through
:mod:`.free`), :mod:`.regulator`, :mod:`.projection`, :mod:`.linesearch`, :mod:`.barrier`,
:mod:`.discretize`; :mod:`.verify` re-simulates a plan with an adaptive integrator; :mod:`.rti`
splits one projected Newton step into a preparation and a feedback (the real-time iteration of
receding-horizon re-planning).
"""
