"""`fuse --jobs`: runs of ``--jobs 1, 2, 3`` on the same bag in one session, interleaved, their
ratios, where the CPU goes (the main process and the workers, per frame and by stage) and what
the main process's serial share predicts for more cores (Amdahl).

    .venv/bin/python bench/bench_jobs.py [--frames 600] [--jobs 1,2,3] [--repeats 3]
                                         [--format mcap,bag] [--bag BAG] [--json]

Without --bag it simulates the corridor scenario (28,800-point VLP-16 clouds, radar, /tf,
/odom) from t = 10 s into a zstd MCAP and an uncompressed ROS 1 bag in a temporary folder. The
output is an MCAP (zstd) for every input.

Each fuse runs in a child process of its own (a fresh interpreter, not pinned: every CPU this
process may use), after one untimed fuse of the bag's first 0.5 s in the same child (imports,
typestores, page cache). The child measures, around the timed call alone, the wall time, its
own CPU (``getrusage(RUSAGE_SELF)``: the main process) and that of its reaped children
(``RUSAGE_CHILDREN``: the workers), and returns ``RunResult.timing``'s ``stage_seconds`` (every
stage summed over every process) and ``main_stage_seconds`` (those of the main process; absent
before issue 22's pipeline). The N values run interleaved (1, 2, 3, 1, 2, 3, ...) ``repeats``
times; the fastest run of each N is kept. Every output is compared byte for byte with the
first ``--jobs 1`` output: a difference makes that N's row a FAIL. The small-bag rule
(``MIN_FRAMES_PER_WORKER``) is set to 1 in the child, so the bench bag, not the rule, decides
(a run that still used fewer workers says so: ``jobs_used``).

Amdahl (:func:`amdahl`), from the fastest ``--jobs 2`` run (``--jobs N`` is N processes: N - 1
workers and the main process, which computes a piece itself when every worker is busy): m = the
main process's serial CPU ms/frame (its CPU less the share of it spent on pieces of its own,
:func:`own_pieces_ms`: what is left is merging, writing, opening, closing), w = the
CPU ms/frame of the pieces wherever they ran (the workers' CPU, all of them per frame of the
bag, plus the main process's pieces), s = m / (m + w) the serial share; with N cores (``--jobs
N``) the speedup over one process doing m + w is 1 / (s + (1 - s) / N), and the main process's
serial work alone bounds it at (m + w) / m = 1 / s whatever N. Against ``--jobs 1`` (c1
ms/frame of CPU in one process) the prediction is that times c1 / (m + w): what the parallel
path costs in CPU beyond the serial loop is lost whatever N (``vs_jobs1``). Assumptions: m per
frame does not shrink or grow with N; the pieces divide evenly over the N processes with no
extra cost per worker (the start of a worker and the margins each piece reads again are in w as
measured with one worker; with 16 processes there are 15 workers to start); disk, memory
bandwidth and the page cache do not saturate. The main process overlaps the workers (it merges
and writes while they compute), so Amdahl's formula, which adds the serial part to the parallel
part, is the pessimistic reading and 1 / s the optimistic one. On a machine with more cores,
``--jobs 1,2,4,8,16`` prints the prediction of its own ``--jobs 2`` run next to each measured
ratio.

:func:`bench_jobs` is what bench/run_bench.py calls.
"""

from __future__ import annotations

import argparse
import filecmp
import importlib
import json
import os
import pkgutil
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: Seconds into the scenario where the simulated window starts (the robot is driving by then).
START_S = 10.0
SUFFIX = {"mcap": ".mcap", "bag": ".bag"}
LABEL = {"mcap": "MCAP (ros2, zstd)", "bag": "ROS 1 bag (uncompressed)"}
#: the core counts the Amdahl table predicts for
AMDAHL_CORES = (4, 8, 16)


# ------------------------------------------------------------------------------- child
def _cpu(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def force_workers() -> list[str]:
    """Set every ``MIN_FRAMES_PER_WORKER`` of the pipeline's modules to 1 (the bench bag decides,
    not the small-bag rule); returns the names set."""
    import scanfusion_cli.pipeline as pipeline

    done = []
    for info in pkgutil.iter_modules(pipeline.__path__, pipeline.__name__ + "."):
        mod = importlib.import_module(info.name)
        if isinstance(getattr(mod, "MIN_FRAMES_PER_WORKER", None), int):
            mod.MIN_FRAMES_PER_WORKER = 1  # type: ignore[attr-defined]
            done.append(f"{info.name}.MIN_FRAMES_PER_WORKER")
    return done


def _child(bag: Path, out: Path, jobs: int) -> dict[str, Any]:
    """One timed fuse with ``jobs`` in this process (see the module doc)."""
    from scanfusion_cli.pipeline import fuse

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))  # not pinned
    forced = force_workers()
    fuse(bag, out.with_name(out.stem + "_warm" + out.suffix), force=True, jobs=1, end_s=0.5)
    c_self, c_kids = _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = fuse(bag, out, force=True, jobs=jobs)
    wall = time.perf_counter() - t0
    main_cpu = _cpu(resource.RUSAGE_SELF) - c_self
    kids_cpu = _cpu(resource.RUSAGE_CHILDREN) - c_kids  # the workers, reaped by the run
    main_stages = getattr(res.timing, "main_stage_seconds", None)
    return {"jobs": jobs, "jobs_used": res.timing.jobs, "frames": res.scans.frames,
            "wall_s": wall, "main_cpu_s": main_cpu, "workers_cpu_s": kids_cpu,
            "stage_seconds": dict(res.timing.stage_seconds),
            "main_stage_seconds": None if main_stages is None else dict(main_stages),
            "forced": forced, "affinity": sorted(os.sched_getaffinity(0))
            if hasattr(os, "sched_getaffinity") else []}


def spawn(bag: Path, out: Path, jobs: int) -> dict[str, Any]:
    """Run :func:`_child` in a fresh interpreter; returns what it measured."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    js = out.with_suffix(".json")
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "_child", str(bag), str(out),
                    "--jobs", str(jobs), "--json", str(js)], check=True, env=env)
    data: dict[str, Any] = json.loads(js.read_text(encoding="utf-8"))
    js.unlink()
    return data


# -------------------------------------------------------------------------------- runs
def _row(run: dict[str, Any], base: dict[str, Any] | None) -> dict[str, Any]:
    n = max(run["frames"], 1)
    fps = run["frames"] / run["wall_s"] if run["wall_s"] > 0 else 0.0
    row = {**run, "frames_per_s": fps,
           "main_cpu_ms_per_frame": 1e3 * run["main_cpu_s"] / n,
           "worker_cpu_ms_per_frame": 1e3 * run["workers_cpu_s"] / n}
    row["ratio"] = fps / base["frames_per_s"] if base and base["frames_per_s"] else 1.0
    return row


def bench_jobs(bag: str | Path, *, jobs: tuple[int, ...] = (1, 2, 3), repeats: int = 3,
               workdir: str | Path | None = None) -> dict[str, Any]:
    """Fuse ``bag`` with each of ``jobs`` (1 first), interleaved, ``repeats`` times; the
    fastest run of each N, its ratio to --jobs 1 and whether every output of N was the bytes of
    the first --jobs 1 output (``identical``)."""
    jobs = (1, *[j for j in jobs if j != 1])
    runs: dict[int, list[dict[str, Any]]] = {j: [] for j in jobs}
    same: dict[int, bool] = dict.fromkeys(jobs, True)
    with tempfile.TemporaryDirectory(prefix="bench_jobs_out_", dir=workdir) as tmp:
        d = Path(tmp)
        ref = d / "ref.mcap"  # MCAP output for every input, as before issue 22
        for rep in range(repeats):
            for j in jobs:
                out = ref.with_name(f"j{j}_{rep}{ref.suffix}")
                runs[j].append(spawn(Path(bag), out, j))
                if not ref.exists():
                    out.rename(ref)
                    continue
                same[j] = same[j] and filecmp.cmp(ref, out, shallow=False)
                out.unlink()
    best = {j: min(r, key=lambda x: x["wall_s"]) for j, r in runs.items()}
    base = _row(best[1], None)
    by_jobs = {str(j): {**_row(best[j], base), "identical": same[j],
                        "walls_s": [r["wall_s"] for r in runs[j]]} for j in jobs}
    res: dict[str, Any] = {"bag": str(bag), "repeats": repeats, "jobs_list": list(jobs),
                           "by_jobs": by_jobs}
    if "2" in by_jobs:
        res["amdahl"] = amdahl(by_jobs["2"], by_jobs["1"])
    return res


# ------------------------------------------------------------------------------ Amdahl
#: The stages the main process runs before issue 22's pipeline reports main_stage_seconds
#: (the read of what it passes through is not separable from the read of the clouds there).
MAIN_STAGES_BEFORE = ("write",)


def stage_split(run: dict[str, Any]) -> tuple[dict[str, float], dict[str, float], str]:
    """(main ms/frame by stage, workers ms/frame by stage, where the split comes from)."""
    n = max(run["frames"], 1)
    total = run["stage_seconds"]
    main = run.get("main_stage_seconds")
    how = "RunResult.timing.main_stage_seconds"
    if main is None or (not main and total):
        main = {k: v for k, v in total.items() if k in MAIN_STAGES_BEFORE}
        how = f"attributed ({', '.join(MAIN_STAGES_BEFORE)} to the main process)"
    work = {k: v - main.get(k, 0.0) for k, v in total.items()}
    ms = {k: 1e3 * v / n for k, v in main.items() if v > 0}
    wk = {k: 1e3 * v / n for k, v in work.items() if v > 1e-9}
    return ms, wk, how


#: main_stage_seconds' key of the pieces the main process computed itself (issue 22's pipeline:
#: it takes one when every worker is busy): parallel work, not serial.
MAIN_PIECES = "pieces"


#: main_stage_seconds' key of the main process's idle time (waiting for a worker's piece)
MAIN_WAIT = "wait"


def own_pieces_ms(run: dict[str, Any]) -> float:
    """CPU ms/frame the main process spent computing pieces itself: its CPU shared over its busy
    time (the wall time of the run less its ``wait``) in proportion to the wall time of its
    ``pieces`` (a busy second costs the same CPU whatever the stage; a loaded machine stretches
    the wall time of every stage alike)."""
    main = run.get("main_stage_seconds") or {}
    pieces = float(main.get(MAIN_PIECES, 0.0))
    busy = run["wall_s"] - float(main.get(MAIN_WAIT, 0.0))
    if run["jobs_used"] < 2 or pieces <= 0.0 or busy <= 0.0:
        return 0.0
    return run["main_cpu_ms_per_frame"] * min(pieces / busy, 1.0)


def amdahl(two: dict[str, Any], one: dict[str, Any]) -> dict[str, Any]:
    """The model of the module doc from the --jobs 2 row ``two`` (``one``: --jobs 1's)."""
    cpu_main, cpu_work = two["main_cpu_ms_per_frame"], two["worker_cpu_ms_per_frame"]
    own = own_pieces_ms(two)
    m = cpu_main - own  # what only the main process does: merge, write, open, close
    w = cpu_work + own  # the pieces, wherever they ran
    s = m / (m + w) if m + w > 0 else 1.0
    main_st, work_st, how = stage_split(two)
    c1 = one["main_cpu_ms_per_frame"] + one["worker_cpu_ms_per_frame"]
    eff = c1 / (m + w) if m + w > 0 else 1.0
    return {"main_ms": m, "workers_ms": w, "serial_share": s, "one_process_ms": c1,
            "main_cpu_ms": cpu_main, "main_pieces_ms": own, "workers_cpu_ms": cpu_work,
            "cpu_efficiency": eff,
            "speedup": {str(c): predict(s, c) for c in (2, 3, *AMDAHL_CORES)},
            "vs_jobs1": {str(c): eff * predict(s, c) for c in (2, 3, *AMDAHL_CORES)},
            "main_bound": 1.0 / s if s > 0 else float("inf"),
            "main_stages_ms": main_st, "worker_stages_ms": work_st, "split_from": how,
            "workers_used": two["jobs_used"]}


def predict(s: float, cores: int) -> float:
    """Amdahl's speedup on ``cores`` cores with serial share ``s``."""
    return 1.0 / (s + (1.0 - s) / cores)


# -------------------------------------------------------------------------------- bags
def simulate_bag(path: Path, frames: int) -> dict[str, Any]:
    from scanfusion_cli.sim.simulate import simulate

    t0 = time.perf_counter()
    res = simulate("corridor", path, frames=frames, seed=1, start_s=START_S, force=True)
    return {"frames": res.frames, "size_bytes": path.stat().st_size,
            "build_s": time.perf_counter() - t0}


def run(frames: int = 600, jobs: tuple[int, ...] = (1, 2, 3), repeats: int = 3,
        formats: tuple[str, ...] = ("mcap", "bag")) -> dict[str, Any]:
    """Simulate a corridor bag of each format and :func:`bench_jobs` it."""
    out: dict[str, Any] = {"frames": frames, "jobs_list": list(jobs), "repeats": repeats,
                           "cpus": os.cpu_count(), "formats": {}}
    for fmt in formats:
        with tempfile.TemporaryDirectory(prefix="bench_jobs_") as tmp:
            bag = Path(tmp) / f"corridor{SUFFIX[fmt]}"
            info = simulate_bag(bag, frames)
            out["formats"][fmt] = {"label": LABEL[fmt], "bag_info": info,
                                   **bench_jobs(bag, jobs=jobs, repeats=repeats, workdir=tmp)}
    return out


def print_report(res: dict[str, Any]) -> None:
    for r in res["formats"].values():
        print(f"{r['label']}:")
        for j, x in r["by_jobs"].items():
            a = r.get("amdahl")
            pred = ""
            if a and j != "1":
                cores = min(int(j), res.get("cpus") or os.cpu_count() or 1)
                p = a["cpu_efficiency"] * predict(a["serial_share"], cores)
                pred = f"; Amdahl from --jobs 2 on {cores} cores: {p:.2f}x"
            print(f"  --jobs {j} ({x['jobs_used']} used): {x['frames']} frames in "
                  f"{x['wall_s']:.2f} s = {x['frames_per_s']:.1f} frames/s, "
                  f"{x['ratio']:.2f}x --jobs 1{pred}; CPU ms/frame main "
                  f"{x['main_cpu_ms_per_frame']:.2f}, workers {x['worker_cpu_ms_per_frame']:.2f}; "
                  f"output {'identical' if x['identical'] else 'DIFFERS (FAIL)'}")
        a = r.get("amdahl")
        if a:
            print(f"  serial share s = {a['main_ms']:.2f} / ({a['main_ms']:.2f} + "
                  f"{a['workers_ms']:.2f}) = {a['serial_share']:.3f}; Amdahl: "
                  + ", ".join(f"{c} cores {a['speedup'][str(c)]:.2f}x" for c in AMDAHL_CORES)
                  + f"; the main process alone bounds it at {a['main_bound']:.1f}x; against "
                    f"--jobs 1 all times c1 / (m + w) = {a['one_process_ms']:.2f} / "
                    f"{a['main_ms'] + a['workers_ms']:.2f} = {a['cpu_efficiency']:.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=None, help="a bag (default: simulated)")
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--jobs", default="1,2,3", help="comma-separated N (1 is always run)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--format", default="mcap,bag", help="simulated formats: mcap,bag")
    ap.add_argument("--json", action="store_true", help="print the raw figures as JSON")
    args = ap.parse_args(argv)
    jobs = tuple(int(j) for j in args.jobs.split(","))
    if args.bag is not None:
        res = {"cpus": os.cpu_count(), "formats": {args.bag.name: {
            "label": str(args.bag), **bench_jobs(args.bag, jobs=jobs, repeats=args.repeats)}}}
    else:
        res = run(args.frames, jobs, args.repeats, tuple(args.format.split(",")))
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print_report(res)
    return 0 if all(x["identical"] for r in res["formats"].values()
                    for x in r["by_jobs"].values()) else 1


def _child_main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="bench_jobs.py _child")
    p.add_argument("bag", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--jobs", type=int, required=True)
    p.add_argument("--json", type=Path, required=True)
    a = p.parse_args(argv)
    a.json.write_text(json.dumps(_child(a.bag, a.out, a.jobs)), encoding="utf-8")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_child":
        _child_main(sys.argv[2:])
    else:
        sys.exit(main())
