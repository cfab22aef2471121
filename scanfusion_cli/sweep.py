"""`scanfusion sweep`: fuse + metrics for every value of one parameter, as independent tasks.

Each task is a pure function of its inputs (bag, configuration, value) that writes its own result
file (``runs/<param>=<value>.csv``, atomically), so that

- a finished value is never recomputed: a rerun (after Ctrl-C, a crash, or with more values)
  does only what is missing;
- the engine that maps tasks is swappable: :class:`SerialExecutor`, :class:`PoolExecutor` (local
  processes, the default) or anything with the same ``map`` (Dask's ``client.map`` fits).

Interrupts: the workers of :class:`PoolExecutor` ignore SIGINT (a Ctrl-C in the terminal reaches
the whole process group; the parent alone handles it) and die at once on SIGTERM. On
KeyboardInterrupt the parent terminates and reaps them, then removes the temporaries they left
in ``runs/``: what stays is one complete table per finished value, and a rerun computes the
others. A task whose fuse ends early (damaged input) raises SweepError: its value gets no table.

The tidy table ``sweep.csv`` (one row per value, strategy and topic) is assembled from the task
files; the plot is drawn from that table.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from scanfusion_cli.config import SPECS, Config, ConfigError, coerce
from scanfusion_cli.errors import ScanfusionError


class SweepError(ScanfusionError):
    """A sweep cannot run (bad values, a task failed)."""


def parse_values(name: str, text: str) -> list[Any]:
    """'a,b,c' or 'START:STOP:STEP' (STOP included when on the grid) -> validated values."""
    spec = SPECS.get(name)
    if spec is None:
        coerce(name, 0)  # raises ConfigError with the closest name
        raise AssertionError
    if spec.kind is str:
        raise ConfigError(f"{name} is not numeric; sweep varies numeric parameters only")
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise ConfigError(f"--values expects START:STOP:STEP, got '{text}'")
        try:
            start, stop, step = (float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"--values expects numbers in START:STOP:STEP, got '{text}'"
                              ) from None
        if step <= 0 or stop < start:
            raise ConfigError(f"--values {text}: STEP must be > 0 and STOP >= START")
        n = int(np.floor((stop - start) / step + 1e-9)) + 1
        if n > 10_000:
            raise ConfigError(f"--values {text} gives {n} values; at most 10000")
        raw: list[Any] = [start + i * step for i in range(n)]
        raw = [round(v, 12) for v in raw]
    else:
        raw = [v for v in (p.strip() for p in text.split(",")) if v]
        if not raw:
            raise ConfigError("--values is empty")
    values = [coerce(name, v, "--values ") for v in raw]
    out: list[Any] = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


@dataclass(frozen=True, slots=True)
class SweepTask:
    """One (bag, parameter value) run. Pure: everything it needs is in here."""

    input: str
    result: str  # the task's own table (.csv), written atomically
    config: Config
    param: str
    value: Any
    algorithms: tuple[str, ...]
    lidar_topic: str | None
    radar_topic: str | None
    area: Any  # metrics.Area | None
    windows: tuple[tuple[str, float, float], ...]
    keep_mcap: bool


def run_task(task: SweepTask) -> str:
    """fuse -> metrics for one value; writes ``task.result``; returns its path."""
    import pandas as pd

    from scanfusion_cli.metrics import evaluate, write_table
    from scanfusion_cli.pipeline import fuse

    result = Path(task.result)
    mcap = result.with_suffix(".mcap")
    tmp_mcap = mcap if task.keep_mcap else \
        result.with_name(f".{result.stem}.work-{os.getpid()}.mcap")
    try:
        res = fuse(task.input, tmp_mcap, config=task.config, algorithms=task.algorithms,
                   lidar_topic=task.lidar_topic, radar_topic=task.radar_topic, force=True,
                   handle_signals=False)
        if not res.complete:
            if task.keep_mcap:
                tmp_mcap.unlink(missing_ok=True)
            raise SweepError(f"{task.param} = {task.value}: the input is damaged "
                             f"({res.partial or f'{res.skipped} messages skipped'}); no table "
                             f"written for this value")
        ev = evaluate(tmp_mcap, area=task.area, windows=task.windows)
    finally:
        if not task.keep_mcap and tmp_mcap.exists():
            tmp_mcap.unlink()
    totals = pd.DataFrame(ev.totals())
    totals.insert(0, "value", task.value)
    totals.insert(0, "param", task.param)
    totals["has_area"] = task.area is not None
    write_table(totals, result, force=True)
    return str(result)


class Executor(Protocol):
    """What sweep needs of an engine: map a function over tasks, yielding results as done."""

    def map(self, fn: Callable[[SweepTask], str], tasks: Sequence[SweepTask]) -> Iterator[str]:
        ...


class SerialExecutor:
    def map(self, fn: Callable[[SweepTask], str], tasks: Sequence[SweepTask]) -> Iterator[str]:
        for t in tasks:
            yield fn(t)


def _worker_init() -> None:
    """In each worker: leave SIGINT to the parent, and die at once on SIGTERM (the parent
    cleans up). A forked worker would otherwise inherit the parent's Python handlers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class PoolExecutor:
    """Local worker processes (one per core by default)."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = max(1, jobs or os.cpu_count() or 1)

    def map(self, fn: Callable[[SweepTask], str], tasks: Sequence[SweepTask]) -> Iterator[str]:
        if self.jobs == 1 or len(tasks) <= 1:
            yield from SerialExecutor().map(fn, tasks)
            return
        pool = ProcessPoolExecutor(max_workers=min(self.jobs, len(tasks)),
                                   initializer=_worker_init)
        try:
            pending: set[Future[str]] = {pool.submit(fn, t) for t in tasks}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield f.result()
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started, terminate the running workers and reap them: no orphan
    keeps computing (or writing) after the parent has given up."""
    # the worker processes (a private attribute, stable since Python 3.2; without it the
    # workers finish their current task and exit by themselves)
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.terminate()
        except (OSError, AttributeError):
            pass
    for p in procs:
        try:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
        except (OSError, AttributeError, AssertionError):
            pass


def _remove_temporaries(runs: Path) -> None:
    """The work files of tasks that did not finish (their fused MCAP and its writer's
    temporary, a table's temporary): never a finished table."""
    for pattern in (".*.work-*", ".*.tmp-*"):
        for p in runs.glob(pattern):
            try:
                if p.is_dir() and not p.is_symlink():
                    import shutil

                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink(missing_ok=True)
            except OSError:
                pass


@dataclass(frozen=True, slots=True)
class SweepResult:
    table: str  # the tidy table
    plot: str | None
    computed: int
    reused: int
    values: tuple[Any, ...]


def value_tag(value: Any) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return text.replace("/", "_")


def sweep(
    input_path: str | Path,
    param: str,
    values: Iterable[Any],
    out_dir: str | Path,
    *,
    config: Config | None = None,
    algorithms: tuple[str, ...] | None = None,
    lidar_topic: str | None = None,
    radar_topic: str | None = None,
    area: Any = None,
    windows: Sequence[tuple[str, float, float]] = (),
    executor: Executor | None = None,
    keep_mcap: bool = False,
    progress: Callable[[int, int], None] | None = None,
    plot: bool = True,
) -> SweepResult:
    """Run fuse + metrics for each value of ``param`` (resumable); write ``sweep.csv``."""
    import pandas as pd

    from scanfusion_cli.config import check_consistency
    from scanfusion_cli.metrics import write_table

    cfg = config or Config()
    vals = [coerce(param, v) for v in values]
    if not vals:
        raise SweepError("no values to sweep")
    algs = algorithms if algorithms is not None else cfg.sync.algorithms
    out = Path(out_dir)
    runs = out / "runs"
    try:
        runs.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SweepError(f"{out}: cannot create the output directory ({err.strerror})") from err
    _remove_temporaries(runs)  # leftovers of a run that was killed
    tasks: list[SweepTask] = []
    files: list[Path] = []
    for v in vals:
        c = cfg.updated({param: v})
        try:
            check_consistency(c)
        except ConfigError as err:
            raise SweepError(f"{param} = {v}: {err}") from err
        res = runs / f"{param}={value_tag(v)}.csv"
        files.append(res)
        if not res.exists():
            tasks.append(SweepTask(str(input_path), str(res), c, param, v, tuple(algs),
                                   lidar_topic, radar_topic, area, tuple(windows), keep_mcap))
    reused = len(vals) - len(tasks)
    done = reused
    if progress:
        progress(done, len(vals))
    ex = executor or PoolExecutor()
    try:
        for _ in ex.map(run_task, tasks):
            done += 1
            if progress:
                progress(done, len(vals))
    except BaseException:
        _remove_temporaries(runs)
        raise
    table = pd.concat([pd.read_csv(f) for f in files], ignore_index=True)
    table_path = write_table(table, out / "sweep.csv", force=True)
    plot_path = None
    if plot:
        from scanfusion_cli.plots import plot_sweep

        plot_path = str(plot_sweep(table, out / "sweep.png"))
    return SweepResult(str(table_path), plot_path, len(tasks), reused, tuple(vals))
