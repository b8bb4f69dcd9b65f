"""acados as a pronto-bench peer (benchmarks/acados_peer.py): its optimum against IPOPT's on the
same discrete problem, its set-up from a plain environment, and the bench's skip where the wheel
is missing."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from pronto_bench import acados_peer, cases

WHY = acados_peer.unavailable()
needs_acados = pytest.mark.skipif(WHY is not None, reason=f"acados peer: {WHY}")


@pytest.fixture(scope="module")
def example1_n100():
    return cases.CASES["example1-energy"].problem(100)


@needs_acados
def test_example1_energy_optimum_is_ipopts(example1_n100):
    """acados' SQP (ERK 4 stages = PRONTO's RK4 step) and IPOPT on the same terminal-equality
    problem reach the same energy to 1e-6 (here 1e-9), on the same RK4 step map."""
    mis, prob, g, _, x0, goals = example1_n100
    ar, peer = acados_peer.run_acados(mis, prob, g, repeats=1)
    ir = acados_peer.run_ipopt_terminal(mis, prob, g)
    assert ar.success, ar.status
    assert ir.success, ir.status
    assert abs(ar.raw_cost - ir.raw_cost) / abs(ir.raw_cost) < 1e-6
    assert abs(ar.extra["energy_wh"] - ir.extra["energy_wh"]) < 1e-6 * ir.extra["energy_wh"]
    # the objective acados reports is the energy in joules (its stage cost scaled by h)
    assert ar.raw_cost == pytest.approx(3600.0 * ar.extra["energy_wh"], rel=1e-9)
    assert 0.80 < ar.extra["energy_wh"] < 0.87
    assert ar.extra["dynamics_gap"] < 1e-9  # acados' ERK is the RK4 step IPOPT and PRONTO use
    assert ar.extra["terminal_error"] < 1e-8
    u = np.asarray(ar.u)
    assert u.min() >= 1.0 - 1e-8 and u.max() <= 75.0 + 1e-8
    np.testing.assert_allclose(np.asarray(ar.x)[0], np.asarray(prob.x0).ravel(), atol=1e-12)


PLAIN = textwrap.dedent("""
    import os, sys
    from pronto_bench import acados_peer, cases
    assert "ACADOS_SOURCE_DIR" not in os.environ and "LD_LIBRARY_PATH" not in os.environ
    mis, prob, g, _, x0, goals = cases.CASES["example1-energy"].problem(80)
    peer = acados_peer.AcadosPeer(mis, prob)
    r = peer.solve(*g)
    print("RESULT", r["status"], r["iterations"], r["energy_wh"])
""")


@needs_acados
def test_setup_from_a_plain_environment(tmp_path):
    """A fresh process without ACADOS_*, TERA_PATH or LD_LIBRARY_PATH builds and solves."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("ACADOS") and k not in ("TERA_PATH", "LD_LIBRARY_PATH", "LD_PRELOAD")}
    env["PRONTO_JAX_CACHE"] = "off"
    p = subprocess.run([sys.executable, "-c", PLAIN], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("RESULT"))
    _, status, iters, e = line.split()
    assert status == "success" and int(iters) > 0 and 0.5 < float(e) < 1.2
    assert not os.listdir(tmp_path)  # generated code goes to a temporary directory, not the cwd


def test_skipped_with_a_reason_where_the_wheel_is_missing(monkeypatch, example1_n100):
    monkeypatch.setattr(acados_peer, "install_dir", lambda: None)
    why = acados_peer.unavailable()
    assert why and "comma-deps-acados" in why and "\n" not in why
    mis, prob, g, _, x0, goals = example1_n100
    out = acados_peer.bench_acados(mis, prob, g, repeats=1)
    assert out == dict(skipped=why)
    md = acados_peer.markdown({"example1-energy": dict(acados=out)})
    assert "skipped: " + why in md
    from pronto_bench.targets import targets
    t = next(t for t in targets(dict(cases={"example1-energy": _fake_ex1(out)}, scaling={}))
             if t["name"] == "speedup_vs_acados")
    assert t["met"] is None and t["detail"] == why


def test_the_target_needs_the_same_optimum():
    """Met only with both the 2.5x and the same optimum to 1e-6."""
    from pronto_bench.targets import targets

    def verdict(over, rd):
        ac = dict(over_pronto_warm=over, rel_diff_energy=rd, pronto_warm_median_s=0.2,
                  energy_wh={"acados-sqp": 0.8353643, "ipopt-terminal": 0.8353643},
                  solvers={"acados-sqp": dict(warm_median_s=0.2 * over, iterations=27, status="success")},
                  ipopt_from_acados=dict(iterations=1, rel_diff_to_acados=1e-12))
        res = dict(cases={"example1-energy": _fake_ex1(ac)}, scaling={})
        return next(t for t in targets(res) if t["name"] == "speedup_vs_acados")["met"]

    assert verdict(3.0, 1e-9) is True
    assert verdict(2.0, 1e-9) is False
    assert verdict(3.0, 2e-5) is False


def _fake_ex1(acados):
    pr = dict(warm_median_s=0.2, iterations=26, setup_s=4.0, extra={})
    return dict(N=500, solvers={"pronto": pr}, acados=acados)


@needs_acados
@pytest.mark.slow
def test_example2_obstacle_as_a_path_constraint():
    """Example 2 (N = 100): the obstacle as acados' nonlinear path constraint h(x) >= 0 keeps the
    path outside it, and acados' energy is IPOPT's (to 1e-6) though its SQP ends at its iteration
    limit (the residual stalls above 1e-8; the energy agrees to about 3e-9)."""
    from pronto_bench import peers

    mis, prob, g, _, x0, goals = cases.CASES["example2-energy"].problem(100)
    ar, peer = acados_peer.run_acados(mis, prob, g, repeats=1)
    ir = acados_peer.run_ipopt_terminal(mis, prob, g)
    assert peer.nh == 1 and ir.success
    assert peers.constraint_min(prob, ar.x, ar.u) >= -1e-8  # outside the obstacle (and its margin)
    assert abs(ar.raw_cost - ir.raw_cost) / abs(ir.raw_cost) < 1e-6
    assert ar.extra["dynamics_gap"] < 1e-9


def test_no_target_row_where_acados_was_not_asked_for():
    from pronto_bench.targets import targets
    ex1 = _fake_ex1(None)
    ex1.pop("acados")
    assert "speedup_vs_acados" not in {t["name"] for t in targets(dict(cases={"example1-energy": ex1}, scaling={}))}
