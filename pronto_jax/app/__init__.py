"""Applications on top of the mission layer: the ``pronto-jax`` command line (:mod:`.cli`), the
main job (:mod:`.main`), re-planning (:mod:`.replan`), figures (:mod:`.plot`), the reference
scenarios (:mod:`.examples`) and compiling ahead of time (:mod:`.warmup`).
"""
