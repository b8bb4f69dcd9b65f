"""Batches of missions split over devices (pronto_jax.diff.batch)."""
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pronto_jax as pj
from pronto_jax.diff.batch import pad_batch, stack_problems

from problems import pendulum, pendulum_l

HERE = os.path.dirname(os.path.abspath(__file__))

SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {here!r})
    import jax, jax.numpy as jnp, numpy as np
    import pronto_jax as pj
    from pronto_jax.diff import batch
    from pronto_jax.diff.sensitivity import solution_vjp
    from problems import pendulum

    probs = [pendulum(T=4.0 + 0.2 * i, N=60, constrained=True, damping=0.1 + 0.02 * i).replace(x0=[0.05 * i, 0.0])
             for i in range(6)]
    opts = pj.Options(tol=1e-12, polish_tol=1e-15)  # as solve_differentiable polishes: one optimum for all
    stacked = batch.stack_problems(probs)
    sharded = batch.solve_batch(stacked, options=opts)                       # 6 padded to 8 over 4 devices
    plain = jax.jit(jax.vmap(lambda p: pj.solve(p, options=opts)))(stacked)  # the unsharded vmap batch
    from_list = batch.solve_batch(probs, options=opts)

    # the layout: 8 rows, 2 on each of the 4 devices
    padded = batch._place(batch.pad_batch(stacked, 8), batch.NamedSharding(
        batch.Mesh(np.array(jax.devices()), (batch.AXIS,)), batch.PartitionSpec(batch.AXIS)))
    shards = [s.data.shape[0] for s in padded.x0.addressable_shards]

    # gradients through the sharded batch (implicit differentiation, envelope theorem)
    g, g_ref = [0.0], [0.0]
    if {grads}:
        def total(damping):
            p = dict(stacked.params, damping=damping)
            from pronto_jax.diff.sensitivity import replace_data
            return jnp.sum(batch.solve_batch(replace_data(stacked, params=p), options=opts, differentiable=True).cost)
        g = jax.grad(total)(stacked.params["damping"])
        g_ref = [float(solution_vjp(p, plain[i], cost=1.0, options=opts).params["damping"])
                 for i, p in enumerate(probs)]

    print("RESULT" + json.dumps(dict(
        devices=len(jax.devices()), shards=shards, batch=int(sharded.x.shape[0]),
        status=[str(s) for s in sharded.status_name],
        dx=float(jnp.max(jnp.abs(sharded.x - plain.x))), du=float(jnp.max(jnp.abs(sharded.u - plain.u))),
        dcost=float(jnp.max(jnp.abs(sharded.cost - plain.cost))),
        dlist=float(jnp.max(jnp.abs(from_list.x - plain.x))),
        dgrad=float(np.max(np.abs(np.asarray(g) - np.asarray(g_ref)))), grad=np.asarray(g).tolist())))
""")


def _sharded_on_four_devices(grads):
    env = dict(os.environ)
    env["XLA_FLAGS"] = ("--xla_force_host_platform_device_count=4 --xla_cpu_multi_thread_eigen=false "
                        "intra_op_parallelism_threads=1")
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run([sys.executable, "-c", SCRIPT.format(here=HERE, grads=grads)], env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
    r = json.loads(line[len("RESULT"):])
    assert r["devices"] == 4
    assert r["shards"] == [2, 2, 2, 2]  # 6 problems padded to 8, two per device
    assert r["batch"] == 6  # padding trimmed
    assert r["status"] == ["converged"] * 6
    assert r["dx"] <= 1e-10 and r["du"] <= 1e-10 and r["dcost"] <= 1e-10, r
    assert r["dlist"] <= 1e-10, r
    assert r["dgrad"] <= 1e-10 * max(1.0, max(abs(v) for v in r["grad"])), r


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_sharded_batch_equals_vmap_batch_on_four_devices():
    _sharded_on_four_devices(grads=False)


@pytest.mark.slow  # two more compiles (the differentiable batch and the single-solve VJP)
def test_sharded_batch_gradients_on_four_devices():
    _sharded_on_four_devices(grads=True)


def test_stack_problems_checks_the_static_part():
    a, b = pendulum(N=20), pendulum(N=20, damping=0.3)
    s = stack_problems([a, b])
    assert s.x0.shape == (2, 2) and s.T.shape == (2,) and s.params["damping"].shape == (2,)
    np.testing.assert_allclose(s.params["damping"], [0.1, 0.3])
    with pytest.raises(ValueError, match=r"problems\[1\].*static part"):
        stack_problems([a, pendulum(N=21)])
    with pytest.raises(ValueError, match=r"problems\[1\].*static part"):
        stack_problems([a, pendulum(N=20, constrained=True)])
    other = pj.Problem(a.dynamics, lambda x, u, t, p: pendulum_l(x, u, t, p), a.terminal_cost, a.x0, a.T, 20,
                       a.params, n_inputs=1)
    with pytest.raises(ValueError, match=r"problems\[1\]"):
        stack_problems([a, other])
    with pytest.raises(ValueError, match="non-empty"):
        stack_problems([])


def test_pad_batch_repeats_the_last_problem():
    s = stack_problems([pendulum(N=20, damping=d) for d in (0.1, 0.2, 0.3)])
    p = pad_batch(s, 8)
    assert p.x0.shape == (8, 2)
    np.testing.assert_allclose(p.params["damping"], [0.1, 0.2, 0.3] + [0.3] * 5)
    assert float(jnp.min(p.T)) > 0


MULTIHOST = textwrap.dedent("""
    import json, os, sys
    pid, port = int(sys.argv[1]), int(sys.argv[2])
    sys.path.insert(0, {here!r})
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=f"localhost:{{port}}", num_processes=2, process_id=pid)
    import numpy as np
    import pronto_jax as pj
    from pronto_jax.diff import batch
    from problems import pendulum
    probs = [pendulum(T=4.0 + 0.2 * i, N=60, constrained=True, damping=0.1 + 0.02 * i).replace(x0=[0.05 * i, 0.0])
             for i in range(6)]
    sols = batch.solve_batch(probs, options=pj.Options(tol=1e-12))   # the same call as on one machine
    one = pj.solve(probs[5], options=pj.Options(tol=1e-12))
    print("RESULT" + json.dumps(dict(processes=jax.process_count(), devices=len(jax.devices()),
                                     local=len(jax.local_devices()), shape=list(np.shape(sols.x)),
                                     status=[str(s) for s in sols.status_name],
                                     dx=float(np.max(np.abs(np.asarray(sols.x)[5] - np.asarray(one.x)))))))
""")


@pytest.mark.slow
def test_two_processes_through_jax_distributed():
    """Two processes of two CPU devices each (jax.distributed on localhost): every process gets the batch."""
    import socket
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = dict(os.environ)
    env["XLA_FLAGS"] = ("--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false "
                        "intra_op_parallelism_threads=1")
    env["JAX_PLATFORMS"] = "cpu"
    script = MULTIHOST.format(here=HERE)
    procs = [subprocess.Popen([sys.executable, "-c", script, str(i), str(port)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-4000:]
    for out, _ in outs:
        r = json.loads([ln for ln in out.splitlines() if ln.startswith("RESULT")][-1][len("RESULT"):])
        assert r["processes"] == 2 and r["devices"] == 4 and r["local"] == 2
        assert r["shape"] == [6, 61, 2] and r["status"] == ["converged"] * 6
        assert r["dx"] <= 1e-10


@pytest.fixture(scope="module")
def five_pendulums():
    return [pendulum(T=4.0 + 0.3 * i, N=40, constrained=True).replace(x0=[0.04 * i, 0.0]) for i in range(5)]


@pytest.mark.slow  # the default suite's cold compile time (issue 13); CI runs it
def test_chunked_batch_equals_one_vmap_and_separate_solves(five_pendulums):
    """chunk=2 on one device: 5 problems padded to 6, three vmap-ped chunks run one after
    another; the same plans as one vmap of all 5 and as 5 separate solves."""
    opts = pj.Options(tol=1e-12)
    chunked = pj.solve_batch(five_pendulums, options=opts, devices=jax.devices()[:1], chunk=2)
    whole = pj.solve_batch(five_pendulums, options=opts, devices=jax.devices()[:1], chunk=None)
    assert chunked.x.shape[0] == 5 and whole.x.shape[0] == 5  # padding trimmed
    np.testing.assert_allclose(np.asarray(chunked.x), np.asarray(whole.x), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(chunked.cost), np.asarray(whole.cost), rtol=1e-11)
    for i, p in enumerate(five_pendulums):
        one = pj.solve(p, options=opts)
        assert pj.status_name(chunked.status[i]) == "converged"
        assert abs(float(chunked.cost[i]) - float(one.cost)) <= 1e-10 * abs(float(one.cost))


@pytest.mark.slow  # two compiles of the differentiable batch
def test_chunked_batch_gradients_equal_the_unchunked_ones(five_pendulums):
    """Gradients through the chunked batch (implicit differentiation) equal the unchunked ones."""
    from pronto_jax.diff.sensitivity import replace_data

    opts = pj.Options(tol=1e-12)
    stacked = stack_problems(five_pendulums)

    def total(damping, chunk):
        p = dict(stacked.params, damping=damping)
        sols = pj.solve_batch(replace_data(stacked, params=p), options=opts, devices=jax.devices()[:1],
                              differentiable=True, chunk=chunk)
        return jnp.sum(sols.cost)

    g2 = jax.grad(total)(stacked.params["damping"], 2)
    g_all = jax.grad(total)(stacked.params["damping"], None)
    np.testing.assert_allclose(np.asarray(g2), np.asarray(g_all), rtol=1e-10, atol=1e-12)


def test_chunk_auto_is_eight_on_a_cpu_and_bad_chunks_are_rejected():
    from pronto_jax.diff.batch import CPU_CHUNK, chunk_size
    cpu = jax.devices("cpu")
    assert chunk_size("auto", cpu) == CPU_CHUNK == 8
    assert chunk_size(None, cpu) is None and chunk_size(3, cpu) == 3
    for bad in (0, -1, 2.5, True, "all"):
        with pytest.raises(ValueError, match="chunk"):
            pj.solve_batch([pendulum(N=20)], chunk=bad)
