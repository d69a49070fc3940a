"""The sweep runner (wslip_drake/sweep.py): rows as they finish, resume, errors, dask.

Cheap cases (closed forms) run in-process on thread and process pools; the
dask path runs against a ``distributed.LocalCluster``; apps/roa.py is run as
a subprocess on a tiny grid for Ctrl-C + --resume and for --executor dask.
"""

import argparse
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from wslip_drake import sweep
from wslip_drake.cli import SweepInterrupted, UsageError
from wslip_drake.sweep import (
    format_value,
    open_executor,
    parse_value,
    read_rows,
    run_sweep,
)

REPO = Path(__file__).resolve().parents[1]
FIELDS = ["run_id", "x", "y", "big", "label"]
N_CASES = 20
# Test hooks for the thread-pool cases below (shared memory, one test at a time).
_INTERRUPT_AT: set[str] = set()
_CALLS: list[str] = []


def make_cases(n=N_CASES):
    return [dict(run_id=f"c{i:02d}", x=0.1 * i) for i in range(n)]


def square_root_case(case):
    """y = sqrt(x) and a flag, checked against math.sqrt; c07 raises."""
    _CALLS.append(case["run_id"])
    time.sleep(0.005)  # long enough for a Ctrl-C to find cases still pending
    if case["run_id"] in _INTERRUPT_AT:
        raise KeyboardInterrupt
    if case["run_id"] == "c07":
        raise ValueError("no root\nfor this one")
    return dict(y=math.sqrt(case["x"]), big=case["x"] > 1.0, label="ok")


def check_rows(rows, cases):
    assert [r["run_id"] for r in rows] == sorted(c["run_id"] for c in cases)
    for r in rows:
        x = 0.1 * int(r["run_id"][1:])
        assert r["x"] == x
        if r["run_id"] == "c07":
            assert r["error"] == "ValueError: no root for this one"
            assert r["y"] == "" and r["big"] == ""
        else:
            assert r["error"] == ""
            assert r["y"] == math.sqrt(x) and r["big"] is (x > 1.0) and r["label"] == "ok"


def run(tmp_path, name, executor, **kw):
    return run_sweep(make_cases(), square_root_case, csv_path=tmp_path / name,
                     fieldnames=FIELDS, executor=executor, progress=False, **kw)


@pytest.fixture
def hooks():
    _INTERRUPT_AT.clear()
    _CALLS.clear()
    yield
    _INTERRUPT_AT.clear()
    _CALLS.clear()


def test_values_round_trip_exactly():
    values = [0.1, -0.0, 1e-300, 2.0 ** 0.5, math.inf, -math.inf, np.float64(1) / 3,
              np.float32(0.1), 7, np.int64(-3), True, np.bool_(False), "i03_j07_k10", ""]
    for v in values:
        back = parse_value(format_value(v))
        if isinstance(v, bool | np.bool_):
            assert back is bool(v)
        elif isinstance(v, str):
            assert back == v
        else:
            assert back == v and type(back) is (int if isinstance(v, int | np.integer)
                                                else float)
    assert math.isnan(parse_value(format_value(math.nan)))
    assert format_value(None) == "" and format_value(np.float64(0.25)) == "0.25"


def test_error_row_and_every_other_row(tmp_path, hooks):
    with open_executor("process", 2) as ex:
        result = run(tmp_path, "runs.csv", ex)
    assert result.n_new == N_CASES and result.n_resumed == 0 and result.n_errors == 1
    assert result.executor == "process pool, 2 workers" and result.workers == 2
    check_rows(result.rows, make_cases())
    header, raw = read_rows(tmp_path / "runs.csv")
    assert header == FIELDS + ["error"]
    check_rows([{k: parse_value(v) for k, v in r.items()} for r in raw], make_cases())


def test_interrupted_sweep_resumes_to_the_same_bytes(tmp_path, hooks):
    with open_executor("thread", 1) as ex:
        reference = run(tmp_path, "reference.csv", ex)
    _CALLS.clear()
    _INTERRUPT_AT.add("c12")
    csv_path = tmp_path / "runs.csv"
    with pytest.raises(SweepInterrupted) as info, open_executor("thread", 1) as ex:
        run(tmp_path, "runs.csv", ex)
    e = info.value
    _, kept = read_rows(csv_path)
    kept_ids = {r["run_id"] for r in kept}
    # One worker runs the cases in order: all before c12 finished, c12 did not.
    assert {f"c{i:02d}" for i in range(12)} <= kept_ids and "c12" not in kept_ids
    assert e.n_done == len(kept) < N_CASES and e.n_total == N_CASES
    assert str(e) == (f"interrupted after {len(kept)} of {N_CASES} runs; rows kept in "
                      f"{csv_path}; rerun with --resume")
    assert len(_CALLS) < N_CASES  # the pending cases were cancelled

    with pytest.raises(UsageError, match=rf"^--resume: .* already has {len(kept)} rows; pass "
                                         r"--resume to continue it or choose another --out$"):
        run(tmp_path, "runs.csv", None)
    _INTERRUPT_AT.clear()
    _CALLS.clear()
    with open_executor("thread", 1) as ex:
        resumed = run(tmp_path, "runs.csv", ex, resume=True)
    assert sorted(_CALLS) == sorted({c["run_id"] for c in make_cases()} - kept_ids)
    assert resumed.n_resumed == len(kept) and resumed.n_new == N_CASES - len(kept)
    assert csv_path.read_bytes() == (tmp_path / "reference.csv").read_bytes()
    assert resumed.rows == reference.rows
    check_rows(resumed.rows, make_cases())


def test_resume_keeps_a_torn_csv_and_refuses_foreign_rows(tmp_path, hooks):
    csv_path = tmp_path / "runs.csv"
    with open_executor("thread", 2) as ex:
        run(tmp_path, "reference.csv", ex)
    full = (tmp_path / "reference.csv").read_text()
    lines = full.splitlines(keepends=True)
    csv_path.write_text("".join(lines[:6]) + lines[6][:9])  # a hard kill mid-row
    _CALLS.clear()
    with open_executor("thread", 2) as ex:
        result = run(tmp_path, "runs.csv", ex, resume=True)
    assert result.n_resumed == 5 and len(_CALLS) == N_CASES - 5
    assert csv_path.read_text() == full

    # A row whose inputs are not this sweep's case is refused, and the file is untouched.
    csv_path.write_text(full.replace("c03,0.30000000000000004", "c03,0.5"))
    before = csv_path.read_bytes()
    with pytest.raises(UsageError, match=r"^--resume: .* row 'c03' was run with x = 0.5, this "
                                         r"sweep has 0.30000000000000004; choose"):
        run(tmp_path, "runs.csv", None, resume=True)
    assert csv_path.read_bytes() == before


def test_resume_can_retry_the_error_rows(tmp_path, hooks):
    with open_executor("thread", 2) as ex:
        run(tmp_path, "runs.csv", ex)
        _CALLS.clear()
        again = run(tmp_path, "runs.csv", ex, resume=True)
        assert _CALLS == [] and again.n_new == 0 and again.n_resumed == N_CASES
        retried = run(tmp_path, "runs.csv", ex, resume=True, retry_errors=True)
    assert _CALLS == ["c07"] and retried.n_new == 1 and retried.n_resumed == N_CASES - 1
    check_rows(retried.rows, make_cases())


def test_progress_bar_counts_from_the_resumed_rows(tmp_path, hooks, capsys):
    with open_executor("thread", 1) as ex:
        run(tmp_path, "runs.csv", ex)
    lines = (tmp_path / "runs.csv").read_text().splitlines(keepends=True)
    (tmp_path / "runs.csv").write_text("".join(lines[:9]))  # header + 8 rows
    with open_executor("thread", 1) as ex:
        run_sweep(make_cases(), square_root_case, csv_path=tmp_path / "runs.csv",
                  fieldnames=FIELDS, executor=ex, resume=True, desc="test")
    err = capsys.readouterr().err
    assert "test:  40%|" in err and f"8/{N_CASES}" in err  # initial = resumed rows
    assert f"{N_CASES}/{N_CASES}" in err and "run/s" in err


def args_of(*argv):
    parser = argparse.ArgumentParser()
    sweep.add_sweep_arguments(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "--workers: 0 is outside the allowed range [1, 256]"),
    (["--workers", "257"], "--workers: 257 is outside the allowed range [1, 256]"),
    (["--executor", "dask"], "--executor dask: needs --scheduler ADDRESS"),
    (["--scheduler", "tcp://h:8786"], "--scheduler: only with --executor dask"),
])
def test_bad_sweep_flags(argv, message):
    with pytest.raises(UsageError) as info:
        sweep.check_sweep_arguments(args_of(*argv))
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_dask_extra_missing_is_named(monkeypatch):
    monkeypatch.setattr(sweep, "dask_available", lambda: False)
    with pytest.raises(UsageError) as info:
        sweep.check_sweep_arguments(args_of("--executor", "dask", "--scheduler", "tcp://h:1"))
    assert str(info.value) == "--executor dask: needs the optional extra: pip install -e '.[dask]'"
    args = args_of("--workers", "2")
    sweep.check_sweep_arguments(args)  # the default executor does not need it
    assert args.executor == "process" and args.scheduler is None and not args.resume


# --------------------------------------------------------------------------- dask


@pytest.fixture(scope="module")
def dask_cluster():
    import distributed  # the dask extra; CI installs it (.ci/setup)

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield cluster


@pytest.mark.slow
def test_dask_gives_the_process_pools_rows(tmp_path, dask_cluster, hooks):
    with open_executor("process", 2) as ex:
        local = run(tmp_path, "process.csv", ex)
    with open_executor("dask", 1, dask_cluster.scheduler_address) as ex:
        remote = run(tmp_path, "dask.csv", ex)
    assert remote.executor == f"dask scheduler {dask_cluster.scheduler_address}, 2 workers"
    assert remote.rows == local.rows
    assert (tmp_path / "dask.csv").read_bytes() == (tmp_path / "process.csv").read_bytes()


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_a_usage_error():
    address = f"tcp://127.0.0.1:{free_port()}"
    t0 = time.perf_counter()
    with pytest.raises(UsageError, match=r"^--scheduler: cannot reach a dask scheduler"), \
            open_executor("dask", 1, address, connect_timeout_s=1.0):
        pass
    assert time.perf_counter() - t0 < 10.0


# --------------------------------------------------------------------------- apps/roa.py

ROA_GRID = ["--resolution", "3", "--thetas", "0,30", "--no-progress"]
ROA_CASES = 18


def roa(*args, timeout=300):
    return subprocess.run([sys.executable, str(REPO / "apps" / "roa.py"), *ROA_GRID, *args],
                          capture_output=True, text=True, timeout=timeout, cwd=REPO,
                          env=dict(os.environ, MPLBACKEND="Agg"))


@pytest.fixture(scope="module")
def roa_reference(tmp_path_factory):
    """An uninterrupted roa.py run on the process pool (2 workers)."""
    out = tmp_path_factory.mktemp("roa_reference")
    proc = roa("--workers", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def assert_same_roa(out, reference):
    assert (out / "runs.csv").read_bytes() == (reference / "runs.csv").read_bytes()
    a, b = np.load(out / "roa.npz"), np.load(reference / "roa.npz")
    assert sorted(a.files) == sorted(b.files)
    for name in a.files:
        np.testing.assert_array_equal(a[name], b[name])


@pytest.mark.slow
def test_roa_ctrl_c_then_resume_equals_an_uninterrupted_run(tmp_path, roa_reference):
    out = tmp_path / "roa"
    cmd = [sys.executable, str(REPO / "apps" / "roa.py"), *ROA_GRID, "--workers", "2",
           "--out", str(out)]
    # The child starts with Ctrl-C at its default: a test run launched in the
    # background of a non-interactive shell inherits SIGINT ignored, and a
    # Python started that way keeps ignoring it (the app would never see
    # the Ctrl-C; seen when CI was started with `... &`).
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO, env=dict(os.environ, MPLBACKEND="Agg"),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    csv_path = out / "runs.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 3:  # 2 rows
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)  # Ctrl-C, to the app's own process only
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    _, kept = read_rows(csv_path)
    assert 2 <= len(kept) < ROA_CASES
    assert stderr.strip().splitlines() == [
        f"roa.py: interrupted after {len(kept)} of {ROA_CASES} runs; rows kept in {csv_path}; "
        f"rerun with --resume"]
    assert not (out / "roa.npz").exists()

    resumed = roa("--workers", "2", "--out", str(out), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert f"{ROA_CASES - len(kept)} runs ({len(kept)} resumed, 0 errors)" in resumed.stdout
    assert_same_roa(out, roa_reference)


@pytest.mark.slow
def test_roa_on_a_dask_cluster_equals_the_process_pool(tmp_path, dask_cluster, roa_reference):
    out = tmp_path / "roa"
    proc = roa("--executor", "dask", "--scheduler", dask_cluster.scheduler_address,
               "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert f"on dask scheduler {dask_cluster.scheduler_address}, 2 workers" in proc.stdout
    assert_same_roa(out, roa_reference)
