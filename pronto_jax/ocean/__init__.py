"""The ocean: currents as functions, gridded fields from files, synthetic fields, geography.

Above :mod:`pronto_jax.core`, below the vehicles.  :mod:`.currents` holds the analytic currents
(``Current``) the vehicle models evaluate, :mod:`.fields` gridded fields from NetCDF/NPZ with land,
:mod:`.values` one function that evaluates either, :mod:`.synthetic` the fields ``pronto-jax
make-ocean`` writes, :mod:`.geo` the local frame of geographic coordinates.
"""
