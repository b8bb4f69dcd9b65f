"""``pronto_bench``: PRONTO against CasADi + IPOPT and a first-order baseline on the same
discrete mission problems (the ``pronto-bench`` command).

- :mod:`~pronto_bench.cli`: the command line (``parse_args``, ``main``);
- :mod:`~pronto_bench.cases`: the benchmark problems (reference scenarios at fixed T, the
  minimum-time search, the missions of the scaling studies);
- :mod:`~pronto_bench.timing`: repeated warm calls under a time budget, their statistics, and
  the compiled PRONTO solves shared between the parts;
- :mod:`~pronto_bench.energy`, :mod:`~pronto_bench.mintime`, :mod:`~pronto_bench.scaling`:
  the minimum-energy cases, the minimum-time case, the scaling studies (N, vehicles, batch);
- :mod:`~pronto_bench.startup`: process start to a plotted Example 1 (the child process and
  its measurement from outside);
- :mod:`~pronto_bench.profile`: the pieces of one PRONTO iteration, each timed alone;
- :mod:`~pronto_bench.multistart`: the missions' multi-start of 8 beside one solve (warm,
  alternating), and its compile count;
- :mod:`~pronto_bench.targets`: the speed targets and their verdicts;
- :mod:`~pronto_bench.replan`: the re-planning rate of :mod:`pronto_jax.app.replan` (its own
  target, bench.md section and ``replan_times.png``; imported by ``main`` when it runs);
- :mod:`~pronto_bench.report`: the fields of bench.json and the tables of bench.md;
- :mod:`~pronto_bench.peers`, :mod:`~pronto_bench.ipopt`: the other solvers (IPOPT through
  CasADi on a transcription of the same problem; optax).

:mod:`~pronto_bench.cli` and the modules it imports at start import neither JAX nor
pronto_jax (``pronto-bench`` sets ``PRONTO_JAX_CACHE`` before pronto_jax is first imported):
``peers`` and ``cases``, which do, are imported inside the functions that use them.  No
module imports :mod:`~pronto_bench.cli`.
"""
