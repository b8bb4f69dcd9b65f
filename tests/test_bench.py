"""``pronto-bench --quick``: the JSON report is complete, and PRONTO and CasADi + IPOPT find the
same optimum of the same discrete barrier problem (a correctness check, not a speed assertion)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("casadi")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    env = dict(os.environ, PRONTO_JAX_CACHE="off")
    p = subprocess.run([sys.executable, "-m", "pronto_bench.cli", "--quick", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=1800)
    assert p.returncode == 0, p.stderr[-4000:]
    with open(out / "bench.json") as fh:
        data = json.load(fh)
    md = (out / "bench.md").read_text()
    return data, md, p.stdout


def test_report_has_every_field(quick):
    from pronto_bench.cli import CASE_FIELDS, SOLVER_FIELDS, TARGET_FIELDS, TOP_FIELDS

    data, md, stdout = quick
    for k in TOP_FIELDS:
        assert k in data, k
    for k in ("command", "machine", "repeats", "total_seconds"):
        assert k in data["meta"], k
    for k in ("nproc", "cpu_model", "loadavg"):
        assert k in data["meta"]["machine"], k
    case = data["cases"]["example1-energy"]
    for k in CASE_FIELDS:
        assert k in case, k
    assert case["N"] == 250
    assert set(case["solvers"]) == {"pronto", "ipopt-barrier"}
    for s in case["solvers"].values():
        for k in SOLVER_FIELDS:
            assert k in s, (s["solver"], k)
        assert s["repeats"] == 2
        assert s["success"], s
        assert s["warm_median_s"] > 0 and s["setup_s"] > 0 and s["iterations"] > 0
        assert s["warm_min_s"] <= s["warm_median_s"] <= s["warm_max_s"]
        assert s["min_constraint"] > 0  # the barrier solution is strictly feasible on the grid
    for name in ("N", "vehicles", "batch"):
        assert data["scaling"][name], name
    assert [r["N"] for r in data["scaling"]["N"]] == [125, 250]
    assert [r["B"] for r in data["scaling"]["batch"]["rows"]] == [2]
    names = {t["name"] for t in data["targets"]}
    assert names == {"sweep32", "linear_in_N", "speedup_vs_ipopt", "compile", "startup"}
    for t in data["targets"]:
        for k in TARGET_FIELDS:
            assert k in t
    # the table is printed and written
    assert "| example1-energy | pronto |" in md and "| example1-energy | ipopt-barrier |" in md
    assert "## Targets" in stdout


def test_pronto_equals_ipopt_on_the_same_discrete_problem(quick):
    data, _, _ = quick
    case = data["cases"]["example1-energy"]
    pr, ip = case["solvers"]["pronto"], case["solvers"]["ipopt-barrier"]
    # the two codes evaluate the same objective at the same trajectory ...
    assert case["objective_check_rel_diff"] < 1e-12
    # ... and find the same optimum from the same guess
    assert case["pronto_vs_ipopt_rel_diff"] < 1e-6, (pr["cost"], ip["cost"])
    assert abs(pr["cost"] - ip["cost"]) / abs(ip["cost"]) < 1e-6
    # IPOPT started at PRONTO's solution stays there
    assert case["ipopt_from_pronto"]["rel_diff_to_pronto"] < 1e-6
    assert case["eps"] == pytest.approx(1e-3) and case["delta"] == pytest.approx(1e-4)
    # the batched sweep and the N scaling converge
    assert all(r["converged"] == r["B"] for r in data["scaling"]["batch"]["rows"])
    assert all(r["pronto_status"] == "converged" for r in data["scaling"]["N"])
