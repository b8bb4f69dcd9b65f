"""What importing pronto_jax sets up in a fresh process."""
import json
import os
import subprocess
import sys

import pytest

PROBE = ("import os, json, pronto_jax, jax; "
         "print(json.dumps(dict(flags=os.environ.get('XLA_FLAGS', ''), x64=bool(jax.config.jax_enable_x64))))")


def _probe(**env_changes):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PRONTO_JAX_FAST_COMPILE")}
    env.update(env_changes)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_enables_float64_and_fast_compile():
    got = _probe()
    assert got["x64"]
    assert "--xla_llvm_disable_expensive_passes=true" in got["flags"]
    assert "--xla_cpu_use_fusion_emitters=false" in got["flags"]


USER_FLAGS = [
    (dict(PRONTO_JAX_FAST_COMPILE="0"), ""),
    (dict(XLA_FLAGS="--xla_llvm_disable_expensive_passes=false"),
     "--xla_llvm_disable_expensive_passes=false --xla_cpu_use_fusion_emitters=false"),
    (dict(XLA_FLAGS="--xla_cpu_use_fusion_emitters=true"),
     "--xla_cpu_use_fusion_emitters=true --xla_llvm_disable_expensive_passes=true"),
    (dict(XLA_FLAGS="--xla_cpu_multi_thread_eigen=false"),
     "--xla_cpu_multi_thread_eigen=false --xla_llvm_disable_expensive_passes=true "
     "--xla_cpu_use_fusion_emitters=false"),
]


@pytest.mark.parametrize("env, expect", USER_FLAGS)
def test_fast_compile_respects_the_user(env, expect, monkeypatch):
    """What the import does to ``XLA_FLAGS`` (``pronto_jax._fast_compile``, the function the
    import calls: test_import_enables_float64_and_fast_compile), here in this process."""
    import pronto_jax

    for name in ("XLA_FLAGS", "PRONTO_JAX_FAST_COMPILE"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    pronto_jax._fast_compile()
    assert os.environ.get("XLA_FLAGS", "") == expect


@pytest.mark.slow
@pytest.mark.parametrize("env, expect", USER_FLAGS)
def test_fast_compile_respects_the_user_in_a_fresh_process(env, expect):
    assert _probe(**env)["flags"] == expect


_SIDE_EFFECTS = """
import json, os, sys
import jax
before = dict(cache=jax.config.jax_compilation_cache_dir, eqx=os.environ.get("EQX_ON_ERROR"))
import pronto_jax
from pronto_jax.runtime import exec_cache
after_import = dict(cache=jax.config.jax_compilation_cache_dir, eqx=os.environ.get("EQX_ON_ERROR"),
                    listening=bool(exec_cache._LISTENING), x64=bool(jax.config.jax_enable_x64),
                    heavy=[m for m in ("diffrax", "equinox", "matplotlib", "optax") if m in sys.modules])
pronto_jax.configure()
after = dict(cache=jax.config.jax_compilation_cache_dir, eqx=os.environ.get("EQX_ON_ERROR"))
print(json.dumps(dict(before=before, after_import=after_import, after=after)))
"""


def test_import_sets_up_nothing_but_float64_and_the_compile_flags(tmp_path):
    """``import pronto_jax``: x64, XLA_FLAGS (and OPENBLAS_NUM_THREADS, the test below) only; the
    compilation cache, EQX_ON_ERROR and the cache-hit listener come with ``configure()`` (the
    applications, the mission layer)."""
    env = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    env["PRONTO_JAX_CACHE"] = str(tmp_path / "cache")
    out = subprocess.run([sys.executable, "-c", _SIDE_EFFECTS], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["after_import"] == dict(cache=None, eqx=None, listening=False, x64=True, heavy=[])
    assert got["after"] == dict(cache=str(tmp_path / "cache"), eqx="nan")


def test_configure_refuses_a_cache_that_is_no_folder():
    import pronto_jax

    with pytest.raises(ValueError, match="cache: expected True, False or a folder"):
        pronto_jax.configure(cache=5)


_BLAS = "import os, pronto_jax; print(os.environ.get('OPENBLAS_NUM_THREADS'))"


@pytest.mark.parametrize("user, expect", [(None, "1"), ("3", "3")])
def test_import_gives_openblas_one_thread_unless_the_user_set_it(user, expect):
    """JAX's CPU LAPACK calls (SciPy's OpenBLAS, loaded after the import) run one thread: the
    sweeps' per-step factorisations gain nothing from more (issue 30: ten vehicles' LQ sweep 5x)."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user is not None:
        env["OPENBLAS_NUM_THREADS"] = user
    out = subprocess.run([sys.executable, "-c", _BLAS], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == expect
