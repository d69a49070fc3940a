"""Smoke tests of the benchmark scripts (short runs): they finish and their
last line is the JSON object the docs read. No timing is
asserted here (timings live in the benchmarks' output, not in tests)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Runs the app (or bench, or a build) as a process: the full suite only.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]


def _run(script, *args):
    result = subprocess.run(
        [sys.executable, str(REPO / "bench" / script), *args], capture_output=True, text=True,
        timeout=600, cwd=REPO, env=dict(os.environ, MPLBACKEND="Agg"))
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_controller_bench_reports_its_figures():
    figures = _run("controller_bench.py", "--duration", "0.3", "--ticks", "10", "--repeats", "2")
    for key in ("tick_median_ms", "tick_p95_ms", "drive_rtf", "passive_rtf",
                "closed_loop_over_passive", "tick_in_simulation_ms", "estimator_tick_ms",
                "sensor_models_tick_ms", "controller_tick_in_jump_ms",
                "estimator_over_controller"):
        assert figures[key] > 0.0, key
    assert len(figures["closed_loop_over_passive_pairs"]) == 2
    assert set(figures["tick_parts_median_ms"]) >= {
        "projection", "tvlqr", "task_space", "twip_observer", "upper_body_observer"}


def test_jump_bench_reports_its_figures():
    figures = _run("jump_bench.py")
    for key in ("jump_rtf", "passive_rtf", "planner_ms_median", "controller_ms_median"):
        assert figures[key] > 0.0, key
    assert set(figures["controller_parts_ms"]) == {"task_space", "tvlqr", "observer", "switcher"}


def test_planner_bench_reports_both_baselines():
    figures = _run("planner_bench.py", "--repeats", "1", "--dircol-repeats", "1")
    for key in ("replan_median_ms", "dircol_ms", "dircol_warm_replan_ms", "speedup",
                "speedup_vs_warm"):
        assert figures[key] > 0.0, key
    assert figures["dircol_success"]
    # Every warm re-solve of the shrinking horizon succeeds from the shifted solution.
    assert figures["dircol_warm_successes"] == figures["dircol_warm_replans"] > 0
    assert figures["qp_takeoff_error"] < 1e-3 and figures["dircol_takeoff_error"] < 1e-2


def test_teleop_bench_reports_its_figures():
    figures = _run("teleop_bench.py", "--duration", "4.5", "--repeats", "1", "--realtime")
    for key in ("wall_per_sim_second", "passive_wall_per_sim_second", "ratio_to_passive"):
        assert figures[key] > 0.0, key
    assert figures["jumps"] == 1 and figures["realtime_late_ticks"] >= 0


def test_lcm_bench_reports_its_figures():
    figures = _run("lcm_bench.py", "--pings", "200", "--max-time", "0.5")
    for key in ("hub_round_trip_us", "command_round_trip_ms"):
        assert 0.0 < figures[key]["median"] <= figures[key]["p99"], key
    assert figures["lockstep_wall_per_sim_s"] > 0.0
    assert figures["ratio"] == pytest.approx(
        figures["lockstep_wall_per_sim_s"] / figures["in_process_wall_per_sim_s"])
