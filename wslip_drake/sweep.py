"""One sweep runner over a ``concurrent.futures.Executor`` (the apps' parameter sweeps).

    with open_executor("process", workers=2) as ex:
        result = run_sweep(cases, run_case, csv_path=out / "runs.csv",
                           fieldnames=FIELDS, executor=ex, resume=args.resume)

- ``cases`` is a sequence of dicts, each with a unique ``key`` value (default
  ``run_id``); ``run_case(case) -> dict`` is a module-level (picklable)
  function returning one row over ``fieldnames``. Fields of the case that are
  also in ``fieldnames`` are copied into its row first, so every row (an
  error row too) names its inputs.
- Every finished row is appended to the CSV at once (flush + fsync): an
  interrupted sweep keeps what it has, and ``resume=True`` reads those rows
  back and runs only the other cases. At the end the CSV is rewritten sorted
  by key (tmp file + ``os.replace``), so the same cases give a byte-identical
  CSV however often the sweep was interrupted.
- A case whose ``run_case`` raises becomes a row with the exception's one-line
  text in the ``error`` column (added to ``fieldnames`` if missing).
- Ctrl-C cancels the pending cases and raises :class:`SweepInterrupted`
  (``cli.run_app`` prints its one line and exits with 130).
- Executors: a local process pool (default), a thread pool, or an existing
  dask.distributed cluster (``--executor dask --scheduler ADDRESS``, the
  optional ``dask`` extra), all as ``concurrent.futures.Executor``.

CSV values (:func:`format_value` / :func:`parse_value`): a bool is written
``True``/``False``, an integer in decimal, a float with ``repr`` (an exact
round trip, ``nan``/``inf`` included), ``None`` as an empty field, anything
else with ``str``. Reading back, ``True``/``False`` become bools, a decimal
integer an int, any other text ``float()`` accepts a float, and the rest stays
a string (the empty string included). So a string field that looks like a
number comes back as that number; rows returned by :func:`run_sweep` (new and
resumed alike) have always been through this round trip, so a resumed sweep
returns the same values as an uninterrupted one. Keys are matched by their
written text.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import importlib.util
import io
import logging
import math
import numbers
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wslip_drake.cli import SweepInterrupted, UsageError, check_flag

__all__ = [
    "EXECUTORS", "WORKERS_RANGE", "SweepInterrupted", "SweepResult", "add_sweep_arguments",
    "check_sweep_arguments", "format_value", "open_executor", "parse_value", "read_rows",
    "run_sweep", "worker_cached",
]

EXECUTORS = ("process", "thread", "dask")
WORKERS_RANGE = (1, 256)
# Seconds to wait for a dask scheduler before calling it unreachable: a scheduler on
# the same network answers in milliseconds; 5 s leaves room for a busy one and is
# still short enough for a typo in --scheduler to fail fast.
DASK_CONNECT_TIMEOUT_S = 5.0
DASK_EXTRA_MESSAGE = "--executor dask: needs the optional extra: pip install -e '.[dask]'"
# Longest exception text kept in an error row (one line; the rest is cut).
ERROR_TEXT_MAX = 300
ERROR_FIELD = "error"


# --------------------------------------------------------------------------- flags


def _default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def add_sweep_arguments(parser, *, default_workers: int | None = None) -> None:
    """Add --workers, --executor, --scheduler, --resume and --no-progress to ``parser``."""
    workers = _default_workers() if default_workers is None else int(default_workers)
    lo, hi = WORKERS_RANGE
    parser.add_argument("--workers", type=int, default=workers,
                        help=f"local parallel workers (process/thread executors), in "
                             f"[{lo}, {hi}] (default {workers}); with --executor dask the "
                             f"cluster's workers run the cases")
    parser.add_argument("--executor", choices=EXECUTORS, default="process",
                        help="where the cases run: a local process pool (default), a thread "
                             "pool, or a dask.distributed cluster (needs --scheduler and the "
                             "optional extra: pip install -e '.[dask]')")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="dask.distributed scheduler address, e.g. tcp://host:8786 "
                             "(only with --executor dask)")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted sweep: keep the rows already in the "
                             "output CSV and run only the other cases")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def dask_available() -> bool:
    return importlib.util.find_spec("distributed") is not None


def check_sweep_arguments(args) -> None:
    """Raise UsageError (one line naming the flag) for a bad combination of sweep flags."""
    check_flag(args.workers, "--workers", *WORKERS_RANGE)
    if args.executor not in EXECUTORS:
        raise UsageError(f"--executor: expected one of {', '.join(EXECUTORS)}, "
                         f"got {args.executor!r}")
    if args.executor == "dask":
        if not args.scheduler:
            raise UsageError("--executor dask: needs --scheduler ADDRESS (a running "
                             "dask.distributed scheduler, e.g. tcp://host:8786)")
        if not dask_available():
            raise UsageError(DASK_EXTRA_MESSAGE)
    elif args.scheduler is not None:
        raise UsageError(f"--scheduler: only with --executor dask (got --executor "
                         f"{args.executor})")


# --------------------------------------------------------------------------- executors


@contextlib.contextmanager
def open_executor(kind: str, workers: int, scheduler: str | None = None, *,
                  connect_timeout_s: float = DASK_CONNECT_TIMEOUT_S) -> Iterator[cf.Executor]:
    """A ``concurrent.futures.Executor`` of the given kind, shut down on exit.

    ``process``: ``ProcessPoolExecutor(workers)``; ``thread``:
    ``ThreadPoolExecutor(workers)``; ``dask``: the executor of a
    ``distributed.Client`` connected to ``scheduler`` (``workers`` is unused:
    the cluster has its own), closed afterwards. An unreachable scheduler is a
    UsageError naming --scheduler.
    """
    if kind == "process":
        with cf.ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint) as ex:
            yield ex
    elif kind == "thread":
        with cf.ThreadPoolExecutor(max_workers=workers) as ex:
            yield ex
    elif kind == "dask":
        if not scheduler:
            raise UsageError("--executor dask: needs --scheduler ADDRESS")
        if not dask_available():
            raise UsageError(DASK_EXTRA_MESSAGE)
        client = _connect_dask(scheduler, connect_timeout_s)
        try:
            # pure=False: every case runs, even two with equal arguments.
            ex = client.get_executor(pure=False)
            yield ex
            ex.shutdown(wait=True)
        finally:
            with _quiet_dask_logs():
                client.close()
    else:
        raise UsageError(f"--executor: expected one of {', '.join(EXECUTORS)}, got {kind!r}")


def _ignore_sigint() -> None:
    """Process-pool workers leave Ctrl-C to the parent (which stops them), so a Ctrl-C
    in the terminal prints no traceback from each worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _quiet_dask_logs():
    """Keep distributed's connection-retry and shutdown warnings off the terminal."""
    loggers = [logging.getLogger(n) for n in ("distributed", "distributed.client",
                                               "distributed.comm", "distributed.core")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _connect_dask(scheduler: str, timeout_s: float):
    from distributed import Client

    try:
        with _quiet_dask_logs():
            return Client(scheduler, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        reason = " ".join(str(e).split())[:120] or type(e).__name__
        raise UsageError(f"--scheduler: cannot reach a dask scheduler at {scheduler!r} within "
                         f"{timeout_s:g} s ({reason})") from None


def describe_executor(executor: cf.Executor) -> tuple[str, int | None]:
    """(``"process pool, 2 workers"``-style description, worker count or None)."""
    if isinstance(executor, cf.ProcessPoolExecutor | cf.ThreadPoolExecutor):
        n = getattr(executor, "_max_workers", None)
        kind = "process" if isinstance(executor, cf.ProcessPoolExecutor) else "thread"
        return f"{kind} pool, {n} workers", n
    client = getattr(executor, "_client", None)
    if client is not None:
        try:
            n = len(client.scheduler_info().get("workers", {}))
        except Exception:  # a description only; never fail a sweep for it
            n = None
        return f"dask scheduler {client.scheduler.address}, {n} workers", n
    return type(executor).__name__, None


_worker_local = threading.local()


def worker_cached(key, factory: Callable[[], object]):
    """``factory()`` built once per worker thread (and process) for ``key``, then reused.

    For a run_case that needs an expensive object (a diagram) on every call: the
    object lives in the worker, one per thread, so concurrent cases never share
    one. The cache holds one object per distinct key for the worker's life.
    """
    cache = getattr(_worker_local, "cache", None)
    if cache is None:
        cache = _worker_local.cache = {}
    if key not in cache:
        cache[key] = factory()
    return cache[key]


# --------------------------------------------------------------------------- CSV values

_INT_RE = re.compile(r"[+-]?\d+")


def format_value(value) -> str:
    """One CSV field: see the module docstring for the format."""
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "True" if value else "False"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))  # float(): numpy floats' repr names their type
    return str(value)


def parse_value(text: str):
    """Inverse of :func:`format_value` for bools, ints and floats; other text stays str."""
    if text in ("True", "False"):
        return text == "True"
    if _INT_RE.fullmatch(text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _sort_key(text: str):
    """Numbers in numeric order before strings in text order (the key's written form)."""
    v = parse_value(text)
    if isinstance(v, int | float) and not isinstance(v, bool) and not math.isnan(v):
        return (0, float(v), text)
    return (1, 0.0, text)


def _csv_line(values: Sequence[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def read_rows(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows as raw strings) of a sweep CSV; a torn last line is dropped."""
    text = Path(path).read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a row cut by a hard kill mid-write
    reader = csv.reader(io.StringIO(text))
    header = next(reader, [])
    rows = [dict(zip(header, r, strict=True)) for r in reader if len(r) == len(header)]
    return header, rows


# --------------------------------------------------------------------------- the runner


@dataclass
class SweepResult:
    """What :func:`run_sweep` did."""

    # Every row (resumed and new), sorted by key, values parsed as in parse_value.
    rows: list[dict]
    # Rows run now, and rows read back from the CSV (resume).
    n_new: int
    n_resumed: int
    # Wall time of this call [s].
    wall_time_s: float
    # E.g. "process pool, 2 workers"; the worker count (None if unknown).
    executor: str
    workers: int | None
    # The CSV written.
    csv_path: Path

    @property
    def n_errors(self) -> int:
        return sum(1 for r in self.rows if r.get(ERROR_FIELD))


def _error_text(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    text = f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__
    return text[:ERROR_TEXT_MAX]


def _prefill(case: dict, fields: Sequence[str]) -> dict:
    return {f: case[f] for f in fields if f in case}


def _finish_row(case: dict, out: dict, key: str, fields: Sequence[str]) -> list[str]:
    if not isinstance(out, dict):
        raise TypeError(f"run_case returned {type(out).__name__}, expected a dict")
    unknown = sorted(set(out) - set(fields))
    if unknown:
        raise ValueError(f"run_case returned fields not in fieldnames: {unknown}")
    row = _prefill(case, fields)
    row.update(out)
    row[key] = case[key]
    return [format_value(row.get(f)) for f in fields]


def _stop_executor(executor: cf.Executor, futures) -> None:
    """Cancel the pending cases; a process pool's running ones are stopped too."""
    if isinstance(executor, cf.ProcessPoolExecutor):
        # shutdown() forgets the processes, so take them first. The pending
        # futures are not cancelled here: the pool's manager thread fails them
        # all when it sees its workers gone, and in Python 3.11 failing one
        # already cancelled raises InvalidStateError in that thread (a
        # traceback on stderr after the one-line message).
        processes = list((getattr(executor, "_processes", None) or {}).values())
        for p in processes:
            p.terminate()
        executor.shutdown(wait=False, cancel_futures=False)
        return
    for fut in futures:
        fut.cancel()
    if isinstance(executor, cf.ThreadPoolExecutor):
        executor.shutdown(wait=False, cancel_futures=True)
    else:  # dask's ClientExecutor: shutdown(wait=False) cancels its futures
        executor.shutdown(wait=False)


def run_sweep(cases: Sequence[dict], run_case: Callable[[dict], dict], *,
              csv_path: str | Path, fieldnames: Sequence[str], key: str = "run_id",
              executor: cf.Executor, resume: bool = False, progress: bool = True,
              desc: str = "sweep", retry_errors: bool = False) -> SweepResult:
    """Run ``run_case`` on every case on ``executor``; rows go to ``csv_path`` as they finish.

    ``resume``: keep the rows already in the CSV (their inputs must match the
    cases') and run only the others; ``retry_errors`` also reruns resumed
    error rows. Without ``resume`` a CSV that already has rows is a
    UsageError, raised before anything runs. Ctrl-C raises SweepInterrupted.
    """
    t0 = time.perf_counter()
    csv_path = Path(csv_path)
    fields = list(fieldnames)
    if key not in fields:
        raise ValueError(f"key {key!r} is not in fieldnames")
    if len(set(fields)) != len(fields):
        raise ValueError("fieldnames has duplicates")
    if ERROR_FIELD not in fields:
        fields.append(ERROR_FIELD)
    by_key: dict[str, dict] = {}
    for case in cases:
        k = format_value(case[key])
        if k in by_key:
            raise ValueError(f"two cases have {key} = {k!r}")
        by_key[k] = case

    done = _existing_rows(csv_path, fields, key, by_key, resume, retry_errors)
    todo = [c for k, c in by_key.items() if k not in done]
    n_resumed, n_total = len(done), len(by_key)
    description, workers = describe_executor(executor)

    # Start the file afresh (only the resumed rows) so it has exactly one header.
    _write_atomic(csv_path, fields, list(done.values()))
    bar = _NoBar()
    futures: dict[cf.Future, dict] = {}
    n_new = 0
    try:
        with open(csv_path, "a", encoding="utf-8", newline="") as f:
            try:
                for case in todo:
                    futures[executor.submit(run_case, case)] = case
                # The bar (and its monitor thread) after the first submit: a fork-based
                # process pool has forked its workers by then.
                bar = _progress_bar(n_total, n_resumed, desc, progress)
                for fut in cf.as_completed(futures):
                    # A Ctrl-C between writing a row and counting it would
                    # report one row fewer than the file keeps: the row's
                    # bookkeeping is one step, the signal waits for its end.
                    with _sigint_deferred():
                        case = futures.pop(fut)
                        values = _row_of(fut, case, key, fields)
                        f.write(_csv_line(values))
                        f.flush()
                        os.fsync(f.fileno())
                        done[values[fields.index(key)]] = values
                        n_new += 1
                    bar.update(1)
            except KeyboardInterrupt:
                # Rows that finished but were not written yet are kept too.
                finished = [(fut, case) for fut, case in futures.items() if _is_result(fut)]
                _stop_executor(executor, list(futures))
                for fut, case in finished:
                    values = _row_of(fut, case, key, fields)
                    f.write(_csv_line(values))
                    done[values[fields.index(key)]] = values
                    n_new += 1
                f.flush()
                os.fsync(f.fileno())
                raise SweepInterrupted(len(done), n_total, csv_path) from None
    finally:
        bar.close()

    ordered = [done[k] for k in sorted(done, key=_sort_key)]
    _write_atomic(csv_path, fields, ordered)
    rows = [{name: parse_value(v) for name, v in zip(fields, values, strict=True)}
            for values in ordered]
    return SweepResult(rows=rows, n_new=n_new, n_resumed=n_resumed,
                       wall_time_s=time.perf_counter() - t0, executor=description,
                       workers=workers, csv_path=csv_path)


@contextlib.contextmanager
def _sigint_deferred():
    """Hold a SIGINT that arrives inside the block until its end, then hand it
    to the previous handler (Python's raises KeyboardInterrupt). Main thread
    only: signals do not interrupt other threads anyway."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received and callable(previous):
        previous(signal.SIGINT, None)  # Python's default handler raises KeyboardInterrupt


def _is_result(fut: cf.Future) -> bool:
    """Finished with a row or with run_case's own exception (an error row)."""
    if not fut.done() or fut.cancelled():
        return False
    exc = fut.exception()
    return exc is None or (isinstance(exc, Exception) and not isinstance(exc, cf.BrokenExecutor))


def _row_of(fut: cf.Future, case: dict, key: str, fields: list[str]) -> list[str]:
    """The CSV values of a finished future; an exception in run_case is an error row."""
    try:
        out = fut.result()
    except cf.BrokenExecutor:
        raise  # the pool itself died: not this case's fault
    except cf.CancelledError:
        raise KeyboardInterrupt from None  # cancelled from outside: stop like Ctrl-C
    except Exception as e:
        row = _prefill(case, fields)
        row[key] = case[key]
        row[ERROR_FIELD] = _error_text(e)
        return [format_value(row.get(f)) for f in fields]
    # A KeyboardInterrupt raised inside run_case (a worker got the Ctrl-C) propagates.
    return _finish_row(case, out, key, fields)


def _existing_rows(csv_path: Path, fields: list[str], key: str, by_key: dict[str, dict],
                   resume: bool, retry_errors: bool) -> dict[str, list[str]]:
    """The resumed rows (key -> values), after checking they belong to this sweep."""
    if csv_path.is_dir():
        raise UsageError(f"--out: {csv_path} is a folder")
    if not csv_path.exists() or csv_path.stat().st_size == 0:
        return {}
    header, rows = read_rows(csv_path)
    if not resume:
        if rows:
            raise UsageError(f"--resume: {csv_path} already has {len(rows)} rows; pass "
                             f"--resume to continue it or choose another --out")
        return {}
    if header != fields:
        raise UsageError(f"--resume: {csv_path} has the columns {','.join(header)}, this "
                         f"sweep writes {','.join(fields)}; choose another --out")
    done: dict[str, list[str]] = {}
    for row in rows:
        k = row[key]
        case = by_key.get(k)
        if case is None:
            raise UsageError(f"--resume: {csv_path} has a row {key} = {k!r} that is not a "
                             f"case of this sweep; choose another --out")
        for name in fields:
            if name != key and name in case and format_value(case[name]) != row[name]:
                raise UsageError(
                    f"--resume: {csv_path} row {k!r} was run with {name} = {row[name]}, "
                    f"this sweep has {format_value(case[name])}; choose another --out")
        if retry_errors and row[ERROR_FIELD]:
            continue
        done[k] = [row[name] for name in fields]
    return done


def _write_atomic(path: Path, fields: list[str], rows: list[list[str]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(_csv_line(fields))
        for values in rows:
            f.write(_csv_line(values))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _progress_bar(total: int, initial: int, desc: str, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1)
