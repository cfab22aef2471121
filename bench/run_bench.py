"""Run every benchmark in one session and write bench/RESULTS.md and bench/results.json.

Sections (``--only`` takes a comma-separated subset of these names):

- ``reader``:  bench_read.run   — our reader vs a bare rosbags loop, per format;
- ``extract``: bench_extract.run — four scans + RANSAC from one 28,800-point frame;
- ``fusion``:  bench_fusion.run — ms per fusion per strategy on 720 beams (room and hall);
- ``sim``:     bench_sim.run    — VLP-16 simulator frames/s;
- ``over``:    bench_over.run   — ``simulate --over`` (smoke over a recording) frames/s;
- ``odometry``: bench_odometry.run — ``odometry`` scans/s per topic (720 beams, kiss-icp);
- ``fuse``:    bench_fuse.run_speed  — the whole ``fuse`` vs a bare read of the same bag;
- ``bounds``:  bench_bounds.run — the floors under the ``fuse`` figures (zstd, memory bandwidth,
  the CDR walk, the writer) and what bounds each stage;
- ``latency``: ``scanfusion fuse`` of a one-frame bag, a new process each time;
- ``jobs``:    bench_jobs.run — ``fuse --jobs 1, 2, 3`` (all CPUs), and the Amdahl table;
- ``scale``:   bench_scale.run — a sweep on a dask cluster of 1 and 2 workers;
- ``memory``:  bench_fuse.run_memory — peak RSS of fuse on a 1-minute vs a 10-minute bag, with
  ``--jobs 1`` and ``--jobs 2``.

The process pins itself to one CPU (``--cpu``, default 0) and sets OMP_NUM_THREADS=1 before
numpy is imported, so every in-process figure is a one-core figure; the fuse and memory
children pin themselves to the same CPU. The machine is assumed noisy: each benchmark
interleaves its repetitions and keeps the best, and targets are ratios within this run or
frames/s on one core. A missed target is reported as MISS; for a MISS of the fuse or fusion
targets a cProfile of the code in question is added to the section. A section that crashes is
reported as ERROR and the exit status is 1; a MISS does not change the exit status. A check
that is not a speed target (the outputs of ``--jobs N`` against ``--jobs 1``) is PASS or FAIL.

    .venv/bin/python bench/run_bench.py --out bench/RESULTS.md            # `make bench`
    .venv/bin/python bench/run_bench.py --out /tmp/R.md --quick           # smoke run
    .venv/bin/python bench/run_bench.py --out /tmp/R.md --only fusion,sim
    .venv/bin/python bench/run_bench.py --render bench/results.json      # rewrite RESULTS.md
    .venv/bin/python bench/run_bench.py --only jobs,fuse --keep bench/results.json

``--keep JSON`` runs the ``--only`` sections and takes every other section of a saved
results.json as it is (its figures, verdicts and the notes of that run), adding a note of what
was kept from which run; without it a partial run's report holds only what it ran.

The report is rendered from the figures alone (``render(doc)``), so ``--render`` rewrites it from
a saved results.json without running anything (after a change to the report's text).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import datetime as dt  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from importlib import metadata  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
sys.path.insert(0, str(BENCH))

SECTIONS = ("reader", "extract", "fusion", "sim", "over", "odometry", "fuse", "bounds",
            "latency", "jobs", "scale", "memory")
TITLES = {"reader": "Reader", "extract": "Extraction", "fusion": "Fusion",
          "sim": "Simulator", "over": "Smoke over a recording",
          "odometry": "Odometry (kiss-icp)", "fuse": "Whole fuse",
          "bounds": "What bounds the one-core figures",
          "latency": "One-frame latency",
          "jobs": "fuse --jobs", "scale": "Cluster scaling", "memory": "Streaming memory"}
READ_TARGET = 1.2
EXTRACT_TARGET_MS = 1.0  # the benchmark frame
EXTRACT_CORRIDOR_TARGET_MS = 2.0  # the simulated corridor frames
LATENCY_TARGET_S = 1.0  # `scanfusion fuse` of a one-frame bag, warm cache
JOBS_TARGET = 1.7  # --jobs 2 over --jobs 1 on this 2-core machine (issue 22: both formats)
#: "grid-based within a few times the others": read as <= 5x each of the other strategies.
GRID_FEW_TIMES = 5.0
PROFILE_TOP = 12

#: benchmark sizes: full run, and --quick (a smoke run of the machinery, not a measurement)
SIZES: dict[str, dict[str, dict[str, Any]]] = {
    "full": {
        "reader": {"frames": 300, "points": 28800, "repeats": 5},
        "extract": {"n_frames": 50, "corridor_frames": 30},
        "fusion": {"repeats": 200},
        "sim": {"n_frames": 20},
        "over": {"n_frames": 40},
        "odometry": {"n_frames": 300},
        "fuse": {"frames": 300, "repeats": 3},
        "memory": {"short": 600, "long": 6000, "jobs": (1, 2)},
        "profile": {"frames": 100},
        "latency": {"repeats": 5},
        "bounds": {"frames": 300, "repeats": 5},
        "jobs": {"frames": 600, "jobs": (1, 2, 3), "repeats": 3},
        "scale": {"tasks": 8},
    },
    "quick": {
        "reader": {"frames": 30, "points": 28800, "repeats": 2},
        "extract": {"n_frames": 5, "corridor_frames": 5},
        "fusion": {"repeats": 20},
        "sim": {"n_frames": 2},
        "over": {"n_frames": 3},
        "odometry": {"n_frames": 30},
        "fuse": {"frames": 50, "repeats": 2},
        "memory": {"short": 60, "long": 600, "jobs": (1, 2)},
        "profile": {"frames": 20},
        "latency": {"repeats": 2},
        "bounds": {"frames": 30, "repeats": 2},
        "jobs": {"frames": 60, "jobs": (1, 2, 3), "repeats": 1},
        "scale": {"tasks": 2},
    },
}


# --------------------------------------------------------------------------- run context
def pin_parent(cpu: int | None) -> list[int]:
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    allowed = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu if cpu in allowed else allowed[0]})
    return sorted(os.sched_getaffinity(0))


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def machine_info(affinity: list[int]) -> dict[str, Any]:
    import numpy as np

    dirty = [line[3:] for line in _git("status", "--porcelain").splitlines()
             if line[3:].startswith(("scanfusion_cli/", "pyproject.toml"))]
    return {
        "machine": os.uname().machine,
        "cpu_model": cpu_model(),
        "cpus": os.cpu_count(),
        "affinity": affinity,
        "kernel": f"{os.uname().sysname} {os.uname().release}",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "rosbags": _version("rosbags"),
        "mcap": _version("mcap"),
        "scanfusion": _version("scanfusion"),
        "git": (_git("rev-parse", "--short", "HEAD") or "unknown")
        + (" + uncommitted changes to the package" if dirty else ""),
        "package_changes": dirty,
    }


def command_line() -> str:
    exe = Path(sys.executable)
    try:
        exe_s = str(exe.relative_to(ROOT))
    except ValueError:
        exe_s = str(exe)
    script = Path(sys.argv[0]).resolve()
    try:
        script_s = str(script.relative_to(ROOT))
    except ValueError:
        script_s = str(script)
    return " ".join([exe_s, script_s, *sys.argv[1:]])


# ------------------------------------------------------------------------------ sections
def run_reader(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_read

    return bench_read.run(**sz)


def run_extract(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_extract

    res = bench_extract.run(sz["n_frames"])
    corridor = bench_extract.run_corridor(sz["corridor_frames"])
    return {**res, "corridor_ms": corridor["ms"], "corridor_frames": corridor["frames"]}


def run_fusion(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_fusion

    out: dict[str, Any] = {"beams": bench_fusion.N_BEAMS, "repeats": sz["repeats"], "scenes": {}}
    for scene in ("room", "hall"):
        out["scenes"][scene] = bench_fusion.run(scene, **sz)
    return out


def run_sim(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_sim

    return bench_sim.run(**sz)


def run_over(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_over

    return bench_over.run(**sz)


def run_odometry(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_odometry

    return bench_odometry.run(**sz)


def run_fuse(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_fuse

    return bench_fuse.run_speed(cpu=cpu, **sz)


def run_memory(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_fuse

    return bench_fuse.run_memory(cpu=cpu, **sz)


def run_latency(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    """Wall time of ``scanfusion fuse`` (the console script, a new process each time) of a
    one-frame bag, after one untimed run (warm page cache and .pyc files); best of N. The
    children run without PYTHONDONTWRITEBYTECODE (set in some shells and CI images), so that
    the untimed run leaves the .pyc files a pip install compiles: without them each start
    compiles the package's 45 modules from source again (about 0.2 s here)."""
    import subprocess
    import tempfile

    from scanfusion_cli.sim.simulate import simulate

    exe = Path(sys.executable).with_name("scanfusion")
    times = []
    with tempfile.TemporaryDirectory(prefix="bench_latency_") as tmp:
        bag = Path(tmp) / "one.mcap"
        simulate("corridor", bag, frames=1, seed=0, start_s=10.0, force=True)
        cmd = [str(exe), "fuse", str(bag), "-o", str(Path(tmp) / "out.mcap"), "--force"]
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        subprocess.run(cmd, check=True, capture_output=True, env=env)
        for _ in range(sz["repeats"]):
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, env=env)
            times.append(time.perf_counter() - t0)
    return {"best_s": min(times), "times_s": times, "target_s": LATENCY_TARGET_S}


def _all_cpus() -> Any:
    """Widen this process's affinity to every CPU for a parallel section (returns the old)."""
    had = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if had is not None:
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    return had


def run_jobs(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_jobs

    had = _all_cpus()  # the children are not pinned either
    try:
        return bench_jobs.run(frames=sz["frames"], jobs=tuple(sz["jobs"]),
                              repeats=sz["repeats"])
    finally:
        if had is not None:
            os.sched_setaffinity(0, had)


def run_bounds(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_bounds

    return bench_bounds.run(**sz)


def run_scale(sz: dict[str, Any], cpu: int | None) -> dict[str, Any]:
    import bench_scale

    return bench_scale.run(**sz)


RUNNERS: dict[str, Callable[[dict[str, Any], int | None], dict[str, Any]]] = {
    "reader": run_reader, "extract": run_extract, "fusion": run_fusion, "sim": run_sim,
    "over": run_over, "odometry": run_odometry, "fuse": run_fuse, "bounds": run_bounds,
    "latency": run_latency, "jobs": run_jobs,
    "scale": run_scale, "memory": run_memory,
}


def profile_gridbased(repeats: int) -> dict[str, Any]:
    """cProfile of the grid-based strategy on the hall scene (its worst case)."""
    import bench_fuse
    import bench_fusion

    from scanfusion_cli.config import FusionParams
    from scanfusion_cli.fusion import STRATEGIES, fix_radar

    params = FusionParams()
    lidar, radar = bench_fusion.scene("hall")
    fixed = fix_radar(radar, params)
    fn = STRATEGIES["gridbased"]
    fn(lidar, fixed, params)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(repeats):
        fn(lidar, fixed, params)
    prof.disable()
    return {"scene": "hall", "calls": repeats, **bench_fuse.profile_rows(prof, PROFILE_TOP)}


# ------------------------------------------------------------------------------ verdicts
def verdict(ok: bool | None, check: bool = False) -> str:
    """PASS / MISS of a target (``check``: PASS / FAIL of a correctness check); n/a for None."""
    return "n/a" if ok is None else ("PASS" if ok else ("FAIL" if check else "MISS"))


def tverdict(t: dict[str, Any]) -> str:
    """The verdict of a target row of :func:`judge`."""
    return verdict(t["ok"], bool(t.get("check")))


def judge(name: str, res: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets of one section: [{"target", "ok", "measured"}]."""
    if name == "reader":
        fmts = res["formats"]
        worst = max(fmts.values(), key=lambda r: r["ratio"])
        missed = [r["label"] for r in fmts.values() if r["ratio"] > READ_TARGET]
        worst_cpu = max(r.get("ratio_cpu", float("nan")) for r in fmts.values())
        return [{"target": f"ours + numpy conversion <= {READ_TARGET:g}x the bare loop "
                           f"(every format)",
                 "ok": not missed,
                 "measured": f"worst {worst['ratio']:.2f}x ({worst['label']})"
                             + (f"; above target: {', '.join(missed)}" if missed else "")
                             + f"; in CPU time the worst is {worst_cpu:.2f}x"}]
    if name == "extract":
        return [{"target": f"benchmark frame: <= {EXTRACT_TARGET_MS:g} ms/frame on one core",
                 "ok": res["total_ms"] <= EXTRACT_TARGET_MS,
                 "measured": f"{res['total_ms']:.2f} ms/frame (CPU time "
                             f"{res.get('total_cpu_ms', float('nan')):.2f} ms)"},
                {"target": f"simulated corridor frames: <= {EXTRACT_CORRIDOR_TARGET_MS:g} "
                           f"ms/frame on one core",
                 "ok": res["corridor_ms"] <= EXTRACT_CORRIDOR_TARGET_MS,
                 "measured": f"{res['corridor_ms']:.2f} ms/frame "
                             f"({res['corridor_frames']:.0f} frames)"}]
    if name == "latency":
        return [{"target": f"`scanfusion fuse` of a one-frame bag, warm cache: <= "
                           f"{res['target_s']:g} s wall",
                 "ok": res["best_s"] <= res["target_s"],
                 "measured": f"{res['best_s']:.2f} s (best of {len(res['times_s'])})"}]
    if name == "jobs":
        return judge_jobs(res)
    if name == "scale":
        if res["ratio"] is None:
            return [{"target": f"2 dask workers >= {res['target_ratio']:g}x 1", "ok": None,
                     "measured": f"n/a: {res['cpus']} CPU"}]
        return [{"target": f"2 dask workers >= {res['target_ratio']:g}x 1 worker (sweep tasks)",
                 "ok": res["ratio"] >= res["target_ratio"],
                 "measured": f"{res['ratio']:.2f}x ({res['w1_tasks_per_s']:.2f} -> "
                             f"{res['w2_tasks_per_s']:.2f} tasks/s)"}]
    if name == "fusion":
        out = []
        for scene, r in res["scenes"].items():
            others = {k: r[k] for k in ("heuristic", "model")}
            ratio = r["gridbased"] / min(others.values())
            out.append({"target": f"{scene}: grid-based within a few times the others "
                                  f"(read as <= {GRID_FEW_TIMES:g}x the fastest other)",
                        "ok": ratio <= GRID_FEW_TIMES,
                        "measured": f"{ratio:.1f}x heuristic, "
                                    f"{r['gridbased'] / r['model']:.1f}x model"})
        return out
    if name == "sim":
        return [{"target": f">= {res['target_fps']:g} frames/s on one core (every scenario)",
                 "ok": res["min_frame_fps"] >= res["target_fps"],
                 "measured": f"slowest {res['min_frame_fps']:.0f} frames/s"}]
    if name == "over":
        return [{"target": f"`simulate --over` end to end: >= {res['target_fps']:g} frames/s of "
                           f"{res['points']:,.0f}-point clouds on one core",
                 "ok": res["over_fps"] >= res["target_fps"],
                 "measured": f"{res['over_fps']:.0f} frames/s (the smoke alone: "
                             f"{res['frame_fps']:.0f} frames/s)"}]
    if name == "odometry":
        import bench_odometry

        worst = min(res["topics"].items(), key=lambda kv: kv[1]["odometry_sps"])
        return [{"target": f"`odometry`: >= {bench_odometry.TARGET_SPS:g} scans/s per topic "
                           f"of 720-beam scans on one core",
                 "ok": res["worst_odometry_sps"] >= bench_odometry.TARGET_SPS,
                 "measured": f"worst {worst[1]['odometry_sps']:.0f} scans/s ({worst[0]}); "
                             f"registration alone {worst[1]['register_sps']:.0f} scans/s"}]
    if name == "fuse":
        out = []
        for r in res["formats"].values():
            fps = r.get("target_fps", res["target_fps"])  # per format since issue 22
            out.append({"target": f"{r['label']}: >= {fps:g} frames/s on one core",
                        "ok": r["fps_ok"],
                        "measured": f"{r['fuse_fps']:.0f} frames/s (in CPU time "
                                    f"{r['fuse_cpu_fps']:.0f})"})
            judged = r["label"].startswith("MCAP")  # the ratio target is the zstd MCAP's
            out.append({"target": f"{r['label']}: <= {res['target_read_ratio']:g}x a bare "
                                  f"AnyReader read" + ("" if judged else " (reported only)"),
                        "ok": r["ratio_ok"] if judged else None,
                        "measured": f"{r['ratio']:.1f}x (in CPU time {r['ratio_cpu']:.1f}x)"})
        return out
    if name == "memory":
        return judge_memory(res)
    if name == "bounds":
        z = res["zstd"]
        return [{"target": "the floors on this machine (measured, no target)", "ok": None,
                 "measured": f"zstd {z['zstd_mb_per_s']:.0f} MB/s = "
                             f"{res['zstd_ms_per_frame']:.2f} ms/frame; memory copy "
                             f"{res['memory']['copy_gb_per_s']:.1f} GB/s = "
                             f"{res['memory_ms_per_frame']:.3f} ms/frame; the CDR walk "
                             f"{res['walks']['cdr']['rosbags_ms']:.3f} ms; the MCAP writer "
                             f"{res['writer']['mcap']['ms_per_frame']:.2f} ms/frame"}]
    raise KeyError(name)


def judge_jobs(res: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets of the jobs section: the speedup, and the outputs as a check."""
    out = []
    for r in res["formats"].values():
        bj = r["by_jobs"]
        if "2" in bj:
            out.append({"target": f"{r['label']}: --jobs 2 >= {JOBS_TARGET:g}x --jobs 1",
                        "ok": bj["2"]["ratio"] >= JOBS_TARGET,
                        "measured": f"{bj['2']['ratio']:.2f}x ({bj['1']['frames_per_s']:.0f}"
                                    f" -> {bj['2']['frames_per_s']:.0f} frames/s)"})
        others = [j for j in bj if j != "1"]
        bad = [j for j in others if not bj[j]["identical"]]
        out.append({"target": f"{r['label']}: every output of --jobs "
                              f"{', '.join(others)} byte-identical to --jobs 1's",
                    "ok": not bad, "check": True,
                    "measured": f"differs: --jobs {', '.join(bad)}" if bad else
                                f"identical ({r['repeats']} runs each)"})
    return out


def judge_memory(res: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets of the memory section (--jobs 1, and each N > 1)."""
    tgt = (f"peak RSS of the {res['long_frames']}-frame bag within "
           f"{100 * res['target_growth']:.0f} % of the {res['short_frames']}-frame bag's")
    if res.get("skipped"):
        return [{"target": tgt, "ok": None, "measured": f"skipped: {res['skipped']}"}]
    out = []
    for r in res["formats"].values():
        out.append({"target": f"{r['label']}: {tgt}", "ok": r["ok"],
                    "measured": f"{100 * r['growth']:+.1f} %"})
        for j in res.get("jobs", [1])[1:]:
            g = r[f"jobs{j}"]
            gw = g["growth_workers"]
            out.append({"target": f"{r['label']}, --jobs {j}: {tgt}, for the main process "
                                  f"and for the sum over its workers",
                        "ok": g["ok"],
                        "measured": f"main {100 * g['growth_main']:+.1f} %, workers "
                                    + ("n/a (no worker seen)" if gw is None
                                       else f"{100 * gw:+.1f} %")})
    return out


# ------------------------------------------------------------------------------ markdown
def _mib(b: float) -> str:
    return f"{b / 2**20:.1f}"


def _profile_md(prof: dict[str, Any], what: str) -> list[str]:
    lines = [f"Profile ({what}; cProfile, total {prof['total_s']:.2f} s of own time), top "
             f"{len(prof['by_tottime'])} functions by own time:", "",
             "| function | calls | own s | own share | cumulative s |", "|---|---:|---:|---:|---:|"]
    for r in prof["by_tottime"]:
        lines.append(f"| `{r['function']}` | {r['ncalls']} | {r['tottime']:.3f} | "
                     f"{100 * r['tottime'] / prof['total_s']:.1f} % | {r['cumtime']:.3f} |")
    lines += ["", "By cumulative time:", "", "| function | calls | cumulative s | share |",
              "|---|---:|---:|---:|"]
    for r in prof["by_cumtime"]:
        lines.append(f"| `{r['function']}` | {r['ncalls']} | {r['cumtime']:.3f} | "
                     f"{100 * r['cumtime'] / prof['total_s']:.1f} % |")
    return lines


def md_reader(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    lines = [f"{res['frames']} frames x {res['points']:,} XYZIRT points (+ a 200-beam "
             f"LaserScan after each), written per format with the libraries' own writers "
             f"(tests/helpers/bagfactory.py); only the LiDAR topic is read. (a) floor: a bare "
             f"rosbags "
             f"`AnyReader` loop deserialising every cloud (bare mcap ros1: mcap's reader + "
             f"rosbags' `deserialize_ros1`, as AnyReader refuses that profile; chunk CRCs "
             f"checked in every MCAP floor, as AnyReader and ours do); (b) ours: "
             f"`open_bag().messages()` + `cloud_from_msg`. Best of {res['repeats']} interleaved "
             f"runs after a warm-up; malloc thresholds fixed: {res['steady_malloc']}.", "",
             "| format | size (MB) | (a) floor frames/s | (b) ours frames/s | (a) ms/frame | "
             "(b) ms/frame | ratio b/a | ratio b/a in CPU time | target |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in res["formats"].values():
        lines.append(f"| {r['label']} | {r['size_mb']:.0f} | {r['floor_fps']:.0f} | "
                     f"{r['ours_fps']:.0f} | {1e3 / r['floor_fps']:.2f} | "
                     f"{1e3 / r['ours_fps']:.2f} | {r['ratio']:.2f} | "
                     f"{r.get('ratio_cpu', float('nan')):.2f} | "
                     f"{verdict(r['ratio'] <= READ_TARGET)} |")
    lines += ["", "The target is judged on wall time (best of N); the CPU-time ratio (the "
              "process's own CPU seconds, best of N) is the cross-check: other work holding "
              "the CPU inflates the first, hardly the second."]
    return lines


def md_extract(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    lines = [f"`extract_scans` on one synthetic {res['points']:,.0f}-point VLP-16 frame "
             f"(bench_extract.make_frame: a 12 x 7 m room, a box, a smoke blob), default "
             f"parameters, one core; mean of a run of calls, best of 3.", "",
             "| measure | ms/frame |", "|---|---:|",
             f"| all four scans + RANSAC (total) | {res['total_ms']:.2f} |",
             f"| the same in CPU time of the process | "
             f"{res.get('total_cpu_ms', float('nan')):.2f} |",
             f"| of which RANSAC (two line fits + wall-beam test) | {res['ransac_ms']:.2f} |",
             f"| of which binning (the rest) | {res['binning_ms']:.2f} |"]
    rd = all_res.get("reader")
    if rd and "formats" in rd:
        for r in rd["formats"].values():
            lines.append(f"| bare read of a same-size frame, {r['label']}: floor / ours "
                         f"(read + deserialise + convert) | {1e3 / r['floor_fps']:.2f} / "
                         f"{1e3 / r['ours_fps']:.2f} |")
    else:
        lines.append("| bare read of a same-size frame | n/a (reader section not run) |")
    fz = all_res.get("fuse")
    if fz and "formats" in fz:
        for r in fz["formats"].values():
            b = r["best"]
            ms = 1e3 * b["stage_seconds"]["extract"] / b["frames"]
            lines.append(f"| for comparison: `extract` stage inside fuse, simulated corridor "
                         f"frames, {r['label']} | {ms:.2f} |")
    lines.append(f"| `extract_scans` on {res.get('corridor_frames', 0):.0f} simulated corridor "
                 f"frames (mean, best of 3) | {res.get('corridor_ms', float('nan')):.2f} |")
    lines += ["", f"Frames/s: {res['fps']:.0f}; lines found: {res['cut_lines']:.0f} (cut), "
              f"{res['slam_lines']:.0f} (SLAM)."]
    return lines


def md_fusion(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    sc = res["scenes"]
    names = list(sc)
    lines = [f"Median ms per call (after a warm-up, {res['repeats']} calls) fusing a "
             f"{res['beams']}-beam LiDAR scan with a 200-beam radar scan, default parameters, "
             f"one core. room: 8 x 7 m (beams to 5.3 m); hall: 40 x 30 m (beams to 25 m at its "
             f"corners, inside the default 30 m grid_radius: the grid-based strategy's cost "
             f"grows with the beams' length).", "",
             "| strategy | " + " | ".join(f"{n} (ms)" for n in names) + " |",
             "|---|" + "---:|" * len(names)]
    for key in ("heuristic", "model", "gridbased", "fix_radar"):
        lines.append(f"| {key} | " + " | ".join(f"{sc[n][key]:.3f}" for n in names) + " |")
    for other in ("heuristic", "model"):
        lines.append(f"| ratio gridbased / {other} | "
                     + " | ".join(f"{sc[n]['gridbased'] / sc[n][other]:.1f}x" for n in names)
                     + " |")
    return lines


def md_sim(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    import bench_sim

    lines = [f"VLP-16 at 0.2 deg ({res['rays']:,.0f} rays a frame), one core. cast: the ray "
             f"casting alone; frame: one whole LiDAR frame (casting, smoke, noise, intensity, the "
             f"Cloud), the target's measure; simulate: end to end into an MCAP (radar, /tf, "
             f"/odom, serialisation, zstd).", "",
             "| scenario | cast frames/s | frame frames/s | simulate frames/s |",
             "|---|---:|---:|---:|"]
    for n in bench_sim.SCENARIOS:
        lines.append(f"| {n} | {res[f'{n}_cast_fps']:.0f} | {res[f'{n}_frame_fps']:.0f} | "
                     f"{res[f'{n}_simulate_fps']:.0f} |")
    return lines


def md_over(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    return [f"`simulate --over` on {res['frames']:.0f} frames of a simulated closed room "
            f"({res['points']:,.0f} points a cloud, /tf, /odom, radar) with a fog sphere in odom "
            f"({100 * res['smoky_share']:.1f} % of the rays cross it), one core. frame: the "
            f"smoke of one cloud (decode, placing, the smoke model, the new message); over: end "
            f"to end into an MCAP (read, smoke, the four truth scans, zstd), the target's "
            f"measure.", "",
            "| frame frames/s | over frames/s |", "|---:|---:|",
            f"| {res['frame_fps']:.0f} | {res['over_fps']:.0f} |"]


def md_odometry(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    lines = [f"`scanfusion odometry` on {res['frames']:.0f} frames of the clear corridor "
             f"(simulate corridor --seed 7, fused), one topic at a time, one core. register: "
             f"kiss-icp's registration of the decoded scans alone (best of 3); odometry: the "
             f"library end to end with that topic (read, registration, /odom reference, evo's "
             f"APE/RPE, files), the target's measure.", "",
             "| topic | beams | register scans/s | odometry scans/s | voxel m | APE m |",
             "|---|---:|---:|---:|---:|---:|"]
    for topic, r in res["topics"].items():
        lines.append(f"| {topic} | {r['beams']} | {r['register_sps']:.0f} | "
                     f"{r['odometry_sps']:.0f} | {r['voxel_m']:.2f} | {r['ape_rmse_m']:.3f} |")
    return lines


def md_fuse(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    lines = [f"`scanfusion_cli.pipeline.fuse` (read, extract, all three strategies, write MCAP "
             f"zstd, fsync) on {res['frames']} frames of the simulated `{res['scenario']}` "
             f"scenario from t = {res['start_s']:g} s (28,800-point clouds at 10 Hz, radar "
             f"LaserScan at 5 Hz, /tf and /odom at 50 Hz), in a child process pinned to CPU "
             f"{res['cpu']}. Floor: a bare rosbags `AnyReader` loop deserialising every message "
             f"of the same bag, in the same child, interleaved; best of {res['repeats']} each.",
             "", "| input | size (MB) | frames | bare read (s) | fuse (s) | bare read frames/s | "
             "fuse frames/s | fuse / bare | frames/s target | ratio target |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for r in res["formats"].values():
        lines.append(f"| {r['label']} | {r['bag']['size_bytes'] / 1e6:.0f} | "
                     f"{r['best']['frames']} | {r['bare_best_s']:.3f} | {r['fuse_best_s']:.3f} | "
                     f"{r['bare_fps']:.0f} | {r['fuse_fps']:.0f} | {r['ratio']:.1f}x | "
                     f"{verdict(r['fps_ok'])} | {verdict(r['ratio_ok'])} |")
    lines += ["", "The same in CPU time of the child (the cross-check on a shared machine; the "
              "targets are judged on wall time):", "",
              "| input | bare read CPU (s) | fuse CPU (s) | fuse frames/s (CPU) | fuse / bare "
              "(CPU) | CPU / wall of the fastest fuse |", "|---|---:|---:|---:|---:|---:|"]
    for r in res["formats"].values():
        lines.append(f"| {r['label']} | {min(r['bare_cpu_s']):.3f} | {min(r['fuse_cpu_s']):.3f} "
                     f"| {r['fuse_cpu_fps']:.0f} | {r['ratio_cpu']:.1f}x | "
                     f"{100 * r['cpu_share']:.0f} % |")
    for r in res["formats"].values():
        b = r["best"]
        st = b["stage_seconds"]
        wall = r["fuse_best_s"]
        rows = sorted(st.items(), key=lambda kv: kv[1], reverse=True)
        other = wall - sum(st.values())
        lines += ["", f"Stages of the fastest run, {r['label']} "
                  f"(`RunResult.timing.stage_seconds`; {b['frames']} frames, {b['paired']} "
                  f"paired, {b['radar_scans']} radar scans, "
                  f"{b['messages_written']} messages written):", "",
                  "| stage | s | ms/frame | share of fuse time |", "|---|---:|---:|---:|"]
        for k, v in rows:
            lines.append(f"| {k} | {v:.3f} | {1e3 * v / b['frames']:.2f} | "
                         f"{100 * v / wall:.1f} % |")
        lines.append(f"| (outside the stages: open, pairing, close) | {other:.3f} | "
                     f"{1e3 * other / b['frames']:.2f} | {100 * other / wall:.1f} % |")
        fusing = sum(v for k, v in st.items() if k.startswith("fuse:"))
        lines += ["", f"Slowest stage: **{rows[0][0]}** ({100 * rows[0][1] / wall:.0f} %); "
                  f"the three strategies together: {100 * fusing / wall:.0f} %."]
        rest = wall - st.get("extract", 0.0)
        if rest > 0.0:
            lines += ["", f"Everything but `extract` takes {1e3 * rest / b['frames']:.2f} "
                      f"ms/frame: were extraction free, fuse would run at "
                      f"{b['frames'] / rest:.0f} frames/s on this machine."]
        io = st.get("read", 0.0) + st.get("write", 0.0) + other
        if io > 0.0:
            ms = 1e3 / b["frames"]
            lines += ["", f"What bounds the speed: the I/O around the kernels. Reading "
                      f"(decompression and deserialisation) takes {ms * st.get('read', 0.0):.2f} "
                      f"ms/frame, writing (serialisation of the 14 scans and the passed-through "
                      f"messages, compression, fsync) {ms * st.get('write', 0.0):.2f} ms/frame, "
                      f"opening, pairing and closing {ms * other:.2f} ms/frame: "
                      f"{ms * io:.2f} ms/frame in all, a ceiling of {b['frames'] / io:.0f} "
                      f"frames/s with extraction and fusion free."]
    met = [t for t in judge("fuse", res) if t["ok"]]
    lines += ["", "Met: " + ("; ".join(f"{t['target']} ({t['measured']})" for t in met)
                            if met else "none of the targets") + "."]
    if "profile" in res:
        prof = res["profile"]
        lines += ["", *_profile_md(prof, f"one fuse of {prof['frames']} frames, "
                                         f"{prof['format']}")]
    return lines


def md_bounds(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    z, mem, wk, wr = res["zstd"], res["memory"], res["walks"], res["writer"]
    cdr, r1 = wk["cdr"], wk["ros1"]
    lines = [f"The floors under the one-core `fuse` figures, measured on this machine "
             f"(bench/bench_bounds.py, one core, best of {res['repeats']}) on the bench bag of "
             f"the fuse section ({res['frames']} corridor frames, a zstd MCAP of "
             f"{res['bag']['size_bytes'] / 1e6:.0f} MB):", "",
             "| floor | measured | per frame |", "|---|---:|---:|",
             f"| zstd decompression of the MCAP's {z['chunks']} chunks (mcap's StreamReader, "
             f"`zstandard.decompress` {z['zstandard']}; {z['compressed_bytes'] / 1e6:.1f} -> "
             f"{z['uncompressed_bytes'] / 1e6:.1f} MB) | {z['zstd_mb_per_s']:.0f} MB/s of "
             f"output | {res['zstd_ms_per_frame']:.2f} ms for the frame's "
             f"{res['zstd_bytes_per_frame'] / 1e3:.0f} KB (the cloud alone "
             f"{res['zstd_cloud_ms_per_frame']:.2f} ms) |",
             f"| CRC-32 of the uncompressed chunks (zlib, every reader checks it) | "
             f"{z['crc_mb_per_s']:.0f} MB/s | {res['crc_ms_per_frame']:.2f} ms |",
             f"| memory bandwidth: numpy copy of a {mem['bytes'] / 2**20:.0f} MB array | "
             f"{mem['copy_gb_per_s']:.1f} GB/s copied | {res['memory_ms_per_frame']:.3f} ms: the "
             f"cloud's {cdr['cloud_bytes'] / 1e3:.0f} KB read once and written once |",
             f"| the CDR walk: rosbags `deserialize_cdr` of one {cdr['points']:,}-point "
             f"PointCloud2 ({cdr['message_bytes'] / 1e3:.0f} KB) / the package's "
             f"`io.pointcloud2.parse` / a numpy view of its data | {_walk(cdr)} | the same |",
             f"| the ROS 1 walk: `deserialize_ros1` of the same cloud / `io.pointcloud2.parse` / "
             f"a numpy view | {_walk(r1)} | the same |"]
    for fmt, label in (("mcap", "MCAP (zstd)"), ("bag", "ROS 1 (uncompressed)")):
        w = wr[fmt]
        lines.append(f"| the writer, {label}: `open_writer` + `put` of one frame's "
                     f"{w['scans_per_frame']:.1f} scans and {w['others_per_frame']:.1f} "
                     f"passed-through messages, pre-encoded ({w['bytes_per_frame'] / 1e3:.0f} "
                     f"KB), open to fsync'ed close | {w['put_s']:.3f} s for {w['frames']} frames "
                     f"| {w['ms_per_frame']:.2f} ms |")
    fz = all_res.get("fuse")
    if fz and "formats" in fz:
        for fmt, r in fz["formats"].items():
            lines += ["", *bounds_table(fmt, r, res)]
    else:
        lines += ["", "(The table of what bounds each figure needs the fuse section's stages: "
                  "not in this run.)"]
    return lines


def _walk(w: dict[str, Any]) -> str:
    ours = w.get("reader_ms")
    return (f"{w['rosbags_ms']:.4f} / {'n/a' if ours is None else f'{ours:.4f}'} / "
            f"{w['view_ms']:.4f} ms")


def _floors(fmt: str, b: dict[str, Any]) -> dict[str, tuple[float | None, str]]:
    """stage -> (floor ms/frame, what sets it) for the fuse figures of input ``fmt``."""
    cdr, r1, mem = b["walks"]["cdr"], b["walks"]["ros1"], b["memory_ms_per_frame"]
    walk = cdr if fmt == "mcap" else r1
    w = b["writer"]["mcap"]["ms_per_frame"]  # the fuse section writes an MCAP
    if fmt == "mcap":
        read = (b["zstd_ms_per_frame"] + b["crc_ms_per_frame"] + cdr["rosbags_ms"],
                f"zstd: the frame's {b['zstd_bytes_per_frame'] / 1e3:.0f} KB at "
                f"{b['zstd']['zstd_mb_per_s']:.0f} MB/s ({b['zstd_ms_per_frame']:.2f}), their "
                f"CRC-32 ({b['crc_ms_per_frame']:.2f}), the CDR walk ({cdr['rosbags_ms']:.3f})")
    else:
        read = (mem + r1["rosbags_ms"],
                f"memory bandwidth: the file's cloud bytes copied once ({mem:.3f}), the ROS 1 "
                f"walk ({r1['rosbags_ms']:.3f}); uncompressed, no zstd")
    return {
        "read": read,
        "decode": (walk["view_ms"], "a numpy view of the cloud's data (no copy)"),
        "extract": (mem, "memory bandwidth: the cloud's bytes read once and written once "
                         "(the kernels are compute, far above it)"),
        "write": (w, f"the writer itself: put of the pre-encoded bytes ({w:.2f}; mcap's "
                     f"records, zstd, fsync); the rest is serialising the scans"),
    }


def bounds_table(fmt: str, r: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """'What bounds each figure' for one input of the fuse section."""
    best = r["best"]
    n = best["frames"]
    st = best["stage_seconds"]
    floors = _floors(fmt, b)
    lines = [f"What bounds each figure, one core, {r['label']} (the fuse section's fastest run: "
             f"{r['fuse_fps']:.0f} frames/s = {1e3 / r['fuse_fps']:.2f} ms/frame):", "",
             "| stage | ms/frame measured | floor ms/frame | what sets the floor |",
             "|---|---:|---:|---|"]
    total_floor = 0.0
    for k, v in sorted(st.items(), key=lambda kv: kv[1], reverse=True):
        fl, why = floors.get(k, (None, "none physical: compute on kilobytes a frame (720-beam "
                                       "scans)" if k.startswith(("fuse:", "radar")) else
                                 "not measured"))
        total_floor += fl or 0.0
        lines.append(f"| {k} | {1e3 * v / n:.2f} | {'-' if fl is None else f'{fl:.3f}'} | "
                     f"{why} |")
    other = r["fuse_best_s"] - sum(st.values())
    lines.append(f"| (outside the stages: open, pairing, close) | {1e3 * other / n:.2f} | - | "
                 f"- |")
    lines.append(f"| **whole fuse** | {1e3 / r['fuse_fps']:.2f} | {total_floor:.2f} | the sum "
                 f"of the floors: {1e3 / total_floor if total_floor else float('inf'):.0f} "
                 f"frames/s were every stage at its floor |")
    return lines


def md_latency(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    return [f"`scanfusion fuse one.mcap -o out.mcap --force` (the console script, a new process "
            f"each time: interpreter start, imports, open, one 28,800-point corridor frame, "
            f"all three strategies, write, fsync) after one untimed run; wall times "
            f"{', '.join(f'{t:.2f}' for t in res['times_s'])} s."]


def md_jobs(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    from bench_jobs import own_pieces_ms

    jl = ", ".join(str(j) for j in res["jobs_list"])
    lines = [f"`fuse` of {res['frames']} simulated corridor frames (28,800-point clouds; output "
             f"an MCAP, zstd) with `--jobs {jl}` (bench/bench_jobs.py): each run in a child "
             f"process of its own, not pinned ({res['cpus']} CPUs), after an untimed fuse of "
             f"the bag's first 0.5 s in that child; the N interleaved, best of "
             f"{res['repeats']}. Main CPU: the child's own (`getrusage(RUSAGE_SELF)` around "
             f"the call); workers' CPU: its reaped children's (`RUSAGE_CHILDREN`); both per "
             f"frame of the bag. Every output is compared byte for byte with the first "
             f"`--jobs 1` output.", "",
             "| input | jobs | processes | frames/s | wall (s) | ratio to --jobs 1 | main CPU "
             "ms/frame | of it, on pieces of its own (est.) | workers CPU ms/frame | "
             "output |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in res["formats"].values():
        for j, x in r["by_jobs"].items():
            lines.append(f"| {r['label']} | {j} | {x['jobs_used']} | {x['frames_per_s']:.0f} | "
                         f"{x['wall_s']:.2f} | {x['ratio']:.2f}x | "
                         f"{x['main_cpu_ms_per_frame']:.2f} | {own_pieces_ms(x):.2f} | "
                         f"{x['worker_cpu_ms_per_frame']:.2f} | "
                         f"{'identical' if x['identical'] else '**FAIL**: differs'} |")
    lines += md_amdahl(res)
    return lines


def md_amdahl(res: dict[str, Any]) -> list[str]:
    """The Amdahl table of the jobs section (bench_jobs.amdahl of each format's --jobs 2 run)."""
    import bench_jobs

    rows = [(r["label"], r["amdahl"]) for r in res["formats"].values() if "amdahl" in r]
    if not rows:
        return []
    cores = bench_jobs.AMDAHL_CORES
    lines = ["", "### Amdahl: what more cores would give", "",
             "The fastest `--jobs 2` run by stage (wall seconds per frame in the process that "
             "ran the stage, `RunResult.timing`: the main process's `main_stage_seconds`, in "
             "which `pieces` is the pieces it computed itself and `wait` its idle time; the "
             "pieces' stages, wherever they ran, are `stage_seconds` less the main process's "
             "`write`) and its measured CPU:", "",
             "| input | process | stages (ms/frame) | CPU ms/frame |", "|---|---|---|---:|"]
    for label, a in rows:
        for who, st, cpu in (("main", a["main_stages_ms"], f"{a['main_cpu_ms']:.2f}"),
                             ("the pieces (the worker and the main process), per frame of "
                              "the bag", a["worker_stages_ms"],
                              f"{a['workers_cpu_ms']:.2f} in the worker + "
                              f"{a['main_pieces_ms']:.2f} in the main process")):
            parts = ", ".join(f"{k} {v:.2f}" for k, v in
                              sorted(st.items(), key=lambda kv: kv[1], reverse=True))
            lines.append(f"| {label} | {who} | {parts or '-'} | {cpu} |")
    lines += ["", "Stage split from: " + "; ".join(f"{lb}: {a['split_from']}"
                                                   for lb, a in rows) + ".", "",
              "| input | serial m (main CPU less its pieces) | pieces w | serial share "
              "s = m / (m + w) | "
              + " | ".join(f"Amdahl {c} cores" for c in cores)
              + " | bound by the serial part (m + w) / m | --jobs 1 CPU c1 | c1 / (m + w) | "
              "check, 2 cores: Amdahl x c1 / (m + w) vs measured |",
              "|---|---:|---:|---:|" + "---:|" * len(cores) + "---:|---:|---:|---|"]
    for r in res["formats"].values():
        a = r.get("amdahl")
        if not a:
            continue
        lines.append(f"| {r['label']} | {a['main_ms']:.2f} | {a['workers_ms']:.2f} | "
                     f"{a['serial_share']:.3f} | "
                     + " | ".join(f"{a['speedup'][str(c)]:.2f}x" for c in cores)
                     + f" | {a['main_bound']:.1f}x | {a['one_process_ms']:.2f} | "
                       f"{a['cpu_efficiency']:.2f} | {a['vs_jobs1']['2']:.2f}x vs "
                       f"{r['by_jobs']['2']['ratio']:.2f}x |")
    lines += ["",
              "The model: with N cores (`--jobs N`: N - 1 workers and the main process) the "
              "pieces' CPU per frame w divides over the N processes and the main process's serial"
              " m does not, so the speedup over one process doing the same m + w is 1 / (s + (1 -"
              " s) / N) with s = m / (m + w) (Amdahl); the serial part alone caps it at (m + w) /"
              " m = 1 / s whatever N. m is the main process's CPU less the part spent on pieces "
              "of its own (it takes one when every worker is busy: parallel work; its CPU shared "
              "over its busy time, the run's wall time less `wait`, by the wall time of "
              "`pieces`), that is merging, writing, opening and closing. Against `--jobs 1` (the "
              "serial loop, c1 ms of CPU a frame) each figure is times c1 / (m + w): CPU the "
              "parallel path spends beyond the serial loop is lost whatever N. Assumptions: m per"
              " frame stays as measured (work per frame of the bag, not per worker); w divides "
              "evenly with no cost per extra worker (a worker's start and the margins each piece "
              "reads again are in w as measured with one worker, and grow with N); disk, memory "
              "bandwidth and the page cache do not saturate. The main process overlaps the "
              "workers (it merges and writes while they compute), so Amdahl's sum is the "
              "pessimistic reading and 1 / s the optimistic one. On this machine N = 2 is the "
              "check (last column; with 2 cores shared, a prediction for 3 would be for 2).", "",
              "To check it on a machine with more cores (its own `--jobs 2` run gives s, and "
              "each measured ratio is printed beside the prediction):", "", "```",
              ".venv/bin/python bench/bench_jobs.py --frames 600 --jobs 1,2,4,8,16 --repeats 3",
              "```"]
    return lines


def md_scale(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    return [f"A sweep of {res['tasks']} planar_points values over data_samples/fog_room.mcap "
            f"(all three strategies, fuse + metrics per task) on a dask LocalCluster of 1, then "
            f"2 worker processes (bench/bench_scale.py, the executor `--scheduler` uses): "
            f"{res['w1_tasks_per_s']:.2f} and {res['w2_tasks_per_s']:.2f} tasks/s."]


def _first(run: dict[str, Any], key: str) -> str:
    samples = run.get(key) or []
    return _mib(samples[0][1]) if samples else "n/a"


def md_memory(res: dict[str, Any], all_res: dict[str, Any]) -> list[str]:
    if res.get("skipped"):
        return [f"Skipped: {res['skipped']}."]
    f0 = next(iter(res["formats"].values()))
    how = f0["long"]["peak_how"]
    lines = [f"Peak RSS of a child process running `fuse` (all three strategies) on a "
             f"{res['short_frames']}-frame bag ({res['short_frames'] / 600:g} min at 10 Hz) and "
             f"on a {res['long_frames']}-frame bag ({res['long_frames'] / 600:g} min). Both bags "
             f"are {res['template_frames']} simulated corridor frames (with their radar, /tf, "
             f"/odom) repeated with shifted stamps, written with scanfusion's writer into a "
             f"temporary directory under /tmp and deleted afterwards. Peak: {how}; VmHWM is the "
             f"child's own /proc figure (a cross-check). Heap (RssAnon) is the anonymous part of "
             f"the RSS, without the mapped libraries, whose pages the kernel drops and reloads "
             f"under page-cache pressure (reading a 4 GB bag): growth that is there at the "
             f"first frame was allocated when the bag was opened (e.g. an index); the slope, a "
             f"least-squares fit of the heap sampled every {res['sample_every']} frames over "
             f"the second half of the long run, is growth while streaming.", "",
             f"| input | peak RSS {res['short_frames']} frames (MiB) | peak RSS "
             f"{res['long_frames']} frames (MiB) | growth | VmHWM short / long (MiB) | RSS "
             f"after imports (MiB) | heap at the first frame, short / long (MiB) | heap slope, "
             f"2nd half (MiB / 1000 frames) | fuse frames/s (long) | bag size long (GB) | "
             f"target |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in res["formats"].values():
        s, lg = r["short"], r["long"]
        slope = r["slope_mib_per_1000"]
        lines.append(f"| {r['label']} | {_mib(s['peak_rss_bytes'])} | "
                     f"{_mib(lg['peak_rss_bytes'])} | {100 * r['growth']:+.1f} % | "
                     f"{_mib(s['vmhwm_bytes'])} / {_mib(lg['vmhwm_bytes'])} | "
                     f"{_mib(lg['rss_after_imports'])} | {_first(s, 'anon_samples')} / "
                     f"{_first(lg, 'anon_samples')} | "
                     f"{'n/a' if slope is None else f'{slope:+.2f}'} | {lg['fps']:.0f} | "
                     f"{lg['bag']['size_bytes'] / 1e9:.2f} | {verdict(r['ok'])} |")
    return lines + md_memory_jobs(res)


def md_memory_jobs(res: dict[str, Any]) -> list[str]:
    """The --jobs N rows of the memory section (issue 22: the workers read the bag)."""
    more = res.get("jobs", [1])[1:]
    if not more:
        return []
    s, lg = res["short_frames"], res["long_frames"]
    lines = ["", f"The same bags fused with `--jobs {', '.join(str(j) for j in more)}` by a child "
             f"that is not pinned: the main process's peak (its VmHWM at the end) and, summed "
             f"over its workers, theirs (each worker's VmHWM and Pss read from /proc every "
             f"50 ms by the benchmark while it runs; a forked worker's VmHWM counts the pages it "
             f"shares with the main process, its Pss a share of them). The target is judged on "
             f"the main process's peak and the workers' VmHWM:", "",
             f"| input | jobs | workers seen | main peak {s} / {lg} frames (MiB) | growth | "
             f"workers' VmHWM summed {s} / {lg} (MiB) | growth | workers' Pss summed "
             f"{s} / {lg} (MiB) | growth | fuse frames/s (long) | target |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]

    def pct(g: float | None) -> str:
        return "n/a" if g is None else f"{100 * g:+.1f} %"

    for r in res["formats"].values():
        for j in more:
            a, b, g = r[f"short_jobs{j}"], r[f"long_jobs{j}"], r[f"jobs{j}"]
            lines.append(f"| {r['label']} | {j} | {b['workers_seen']} | "
                         f"{_mib(a['main_peak_bytes'])} / {_mib(b['main_peak_bytes'])} | "
                         f"{pct(g['growth_main'])} | {_mib(a['workers_hwm_sum_bytes'])} / "
                         f"{_mib(b['workers_hwm_sum_bytes'])} | {pct(g['growth_workers'])} | "
                         f"{_mib(a['workers_pss_sum_bytes'])} / "
                         f"{_mib(b['workers_pss_sum_bytes'])} | "
                         f"{pct(g.get('growth_workers_pss'))} | {b['fps']:.0f} | "
                         f"{verdict(g['ok'])} |")
    return lines


MD: dict[str, Callable[[dict[str, Any], dict[str, Any]], list[str]]] = {
    "reader": md_reader, "extract": md_extract, "fusion": md_fusion, "sim": md_sim,
    "over": md_over, "odometry": md_odometry, "fuse": md_fuse, "bounds": md_bounds,
    "latency": md_latency,
    "jobs": md_jobs, "scale": md_scale,
    "memory": md_memory,
}


def overall(targets: list[dict[str, Any]]) -> str:
    oks = [t["ok"] for t in targets]
    if any(t["ok"] is False and t.get("check") for t in targets):
        return "FAIL"
    if any(o is False for o in oks):
        return "MISS"
    if all(o is None for o in oks):
        return "n/a"
    return "PASS"


def render(doc: dict[str, Any]) -> str:
    meta = doc["meta"]
    res, verdicts, errors = doc["results"], doc["verdicts"], doc["errors"]
    quick = meta["quick"]
    lines = ["# scanfusion benchmarks", ""]
    if quick:
        lines += ["**Quick smoke run (`--quick`): reduced sizes, the figures are not "
                  "representative.**", ""]
    lines += [
        "Reproduce with `make bench` (it runs `.venv/bin/python bench/run_bench.py --out "
        "bench/RESULTS.md`, which also writes the raw figures to `bench/results.json`; "
        "`--quick` is a smoke run, `--only reader,fuse,...` runs some sections, `--render "
        "bench/results.json` rewrites this file from the saved figures). The figures "
        f"are from this machine: {meta['machine']['cpus']} cores, shared with other work and "
        "noisy. So the targets are ratios measured within the same run or frames/s on one "
        "core, repetitions are interleaved and the best of N is kept; the absolute figures "
        "will differ on another machine. The run is pinned to one CPU "
        f"({meta['machine']['affinity']}) with OMP_NUM_THREADS=1.", "", "Summary:", ""]
    for name in doc["sections"]:
        if name in errors:
            lines.append(f"- **{TITLES[name]}: ERROR** ({errors[name].splitlines()[-1]})")
            continue
        for t in verdicts[name]:
            lines.append(f"- **{TITLES[name]}: {tverdict(t)}** — {t['target']}: "
                         f"{t['measured']}")
    m = meta["machine"]
    la0, la1 = meta["loadavg_start"], meta["loadavg_end"]
    lines += [
        "", "## Run", "",
        f"- date: {meta['date']}",
        f"- machine: {m['machine']} (`uname -m`), {m['cpu_model']}, {m['cpus']} CPUs, "
        f"{m['kernel']}",
        f"- python {m['python']}, numpy {m['numpy']}, rosbags {m['rosbags']}, mcap {m['mcap']}, "
        f"scanfusion {m['scanfusion']} (git {m['git']})",
        "- uncommitted changes to the package at the time of the run: "
        + (", ".join(f"`{f}`" for f in m["package_changes"]) or "none"),
        f"- command: `{meta['command']}`",
        f"- load average (1, 5, 15 min) at start {la0[0]:.2f}, {la0[1]:.2f}, {la0[2]:.2f}; "
        f"at end {la1[0]:.2f}, {la1[1]:.2f}, {la1[2]:.2f}",
        f"- wall time: {meta['wall_s']:.0f} s ("
        + ", ".join(f"{n} {meta['section_s'][n]:.0f} s"
                    + (" (kept)" if n in meta.get("kept", []) else "")
                    for n in doc["sections"]) + ")",
        "- 1-min load average at the start of each section (other work on the machine): "
        + ", ".join(f"{n} {meta['section_load'][n]:.2f}" for n in doc["sections"]),
        *(f"- note: {n}" for n in meta.get("notes", [])),
    ]
    lines += before_after(res, BEFORE)
    lines += before_after_22(res, BEFORE22)
    for name in doc["sections"]:
        lines += ["", f"## {TITLES[name]}", ""]
        if name in errors:
            lines += ["**ERROR**: the benchmark crashed:", "", "```", errors[name].rstrip(),
                      "```"]
            continue
        lines += MD[name](res[name], res)
        lines += [""]
        for t in verdicts[name]:
            lines.append(f"- Target: {t['target']}. Measured: {t['measured']}. "
                         f"**{tverdict(t)}**")
        lines += ["", f"**{TITLES[name]}: {overall(verdicts[name])}**"]
        if name == "fusion" and "profile_gridbased" in doc:
            p = doc["profile_gridbased"]
            lines += ["", *_profile_md(p, f"{p['calls']} grid-based fusions, {p['scene']} scene")]
    return "\n".join(lines) + "\n"


#: The figures of the numpy code before the compiled kernels (issue 11), from the same
#: benchmarks: bench/results.json as committed at 719f14e (the run of git bf06068).
BEFORE = BENCH / "before.json"


def _fuse_fps(res: dict[str, Any], fmt: str) -> float | None:
    f = res.get("fuse", {}).get("formats", {}).get(fmt)
    return None if not f else f["best"]["frames"] / min(f["fuse_s"])


def _fuse_ratio(res: dict[str, Any], fmt: str) -> float | None:
    f = res.get("fuse", {}).get("formats", {}).get(fmt)
    return None if not f else min(f["fuse_s"]) / min(f["bare_s"])


def _stage_ms(res: dict[str, Any], fmt: str, stage: str) -> float | None:
    f = res.get("fuse", {}).get("formats", {}).get(fmt)
    if not f:
        return None
    return 1e3 * f["best"]["stage_seconds"].get(stage, 0.0) / f["best"]["frames"]


def before_after(now: dict[str, Any], path: Path) -> list[str]:
    """A table of the headline figures of ``path`` (an earlier results.json) next to this
    run's; nothing when the file is missing."""
    if not path.is_file():
        return []
    doc = json.loads(path.read_text(encoding="utf-8"))
    old, m = doc["results"], doc["meta"]

    def ext(r: dict[str, Any]) -> float | None:
        return r.get("extract", {}).get("total_ms")

    rows: list[tuple[str, Callable[[dict[str, Any]], float | None], str]] = [
        ("extraction, benchmark frame (ms/frame)", ext, "{:.2f}"),
        ("fuse, MCAP zstd (frames/s)", lambda r: _fuse_fps(r, "mcap"), "{:.0f}"),
        ("fuse, ROS 1 bag (frames/s)", lambda r: _fuse_fps(r, "bag"), "{:.0f}"),
        ("fuse / bare read, MCAP zstd", lambda r: _fuse_ratio(r, "mcap"), "{:.1f}x"),
        ("extract stage inside fuse, MCAP (ms/frame)",
         lambda r: _stage_ms(r, "mcap", "extract"), "{:.2f}"),
        ("fuse:gridbased stage, MCAP (ms/frame)",
         lambda r: _stage_ms(r, "mcap", "fuse:gridbased"), "{:.2f}"),
        ("read stage, MCAP (ms/frame)", lambda r: _stage_ms(r, "mcap", "read"), "{:.2f}"),
        ("write stage, MCAP (ms/frame)", lambda r: _stage_ms(r, "mcap", "write"), "{:.2f}"),
    ]
    out = ["", "## Before and after the compiled kernels", "",
           f"Before: {path.name}, the run of git {m['machine']['git']} ({m['date'][:10]}, the "
           "numpy code) on this machine with the same benchmarks; after: this run.", "",
           "| figure | before | after | after / before |", "|---|---:|---:|---:|"]
    for label, get, fmt in rows:
        a, b = get(old), get(now)
        if a is None or b is None:
            continue
        out.append(f"| {label} | {fmt.format(a)} | {fmt.format(b)} | {b / a:.2f} |")
    return out


#: The figures before issue 22 (parallel runs that scale): bench/results.json as committed
#: at ca07fba (the run of git d39481d, with the sections over and odometry of later runs).
BEFORE22 = BENCH / "before22.json"


def _jobs_row(res: dict[str, Any], fmt: str, n: int) -> dict[str, Any] | None:
    """The --jobs n row of the jobs section (the layout of issue 22, or the one before)."""
    f = res.get("jobs", {}).get("formats", {}).get(fmt)
    if not f:
        return None
    if "by_jobs" in f:
        got: dict[str, Any] | None = f["by_jobs"].get(str(n))
        return got
    row: dict[str, Any] | None = f.get(f"jobs_{n}")
    if row is not None and n != 1:
        row = {**row, "ratio": f["speedup"]}
    return row


def _get(row: dict[str, Any] | None, key: str) -> float | None:
    return None if row is None or row.get(key) is None else float(row[key])


def _jobs_get(res: dict[str, Any], fmt: str, key: str) -> float | None:
    return _get(_jobs_row(res, fmt, 2), key)


def _mem_growth(res: dict[str, Any], fmt: str) -> float | None:
    f = res.get("memory", {}).get("formats", {}).get(fmt)
    return None if not f else 100 * f["growth"]


def before_after_22(now: dict[str, Any], path: Path) -> list[str]:
    """Issue 22's figures of ``path`` (the results.json before it) next to this run's."""
    if not path.is_file():
        return []
    doc = json.loads(path.read_text(encoding="utf-8"))
    old, m = doc["results"], doc["meta"]
    Get = Callable[[dict[str, Any]], float | None]
    rows: list[tuple[str, Get, str, str]] = [
        ("`--jobs 2` vs `--jobs 1`, 600-frame ROS 1 bag",
         lambda r: _get(_jobs_row(r, "bag", 2), "ratio"), "{:.2f}x", f">= {JOBS_TARGET:g}x"),
        ("`--jobs 2` vs `--jobs 1`, 600-frame zstd MCAP",
         lambda r: _get(_jobs_row(r, "mcap", 2), "ratio"), "{:.2f}x", f">= {JOBS_TARGET:g}x"),
        ("one core, 28,800-point zstd MCAP (frames/s)", lambda r: _fuse_fps(r, "mcap"),
         "{:.0f}", ">= 250"),
        ("one core, 28,800-point ROS 1 bag (frames/s)", lambda r: _fuse_fps(r, "bag"),
         "{:.0f}", ">= 400"),
        ("extraction, bench frame (ms)", lambda r: r.get("extract", {}).get("total_ms"),
         "{:.2f}", f"<= {EXTRACT_TARGET_MS:g}"),
        ("whole `fuse` / a bare read, zstd MCAP", lambda r: _fuse_ratio(r, "mcap"), "{:.1f}x",
         "<= 3x"),
        ("memory, 6000 vs 600 frames, ROS 1 bag (growth of the peak, %)",
         lambda r: _mem_growth(r, "bag"), "{:+.1f}", "<= +10"),
        ("memory, 6000 vs 600 frames, zstd MCAP (growth of the peak, %)",
         lambda r: _mem_growth(r, "mcap"), "{:+.1f}", "<= +10"),
    ]
    for fmt, name in (("mcap", "zstd MCAP"), ("bag", "ROS 1 bag")):
        for key, who in (("main_cpu_ms_per_frame", "main process"),
                         ("worker_cpu_ms_per_frame", "workers")):
            rows.append((f"`--jobs 2`, {name}: CPU of the {who} (ms/frame)",
                         partial(_jobs_get, fmt=fmt, key=key), "{:.2f}", ""))
    for stage in ("read", "write"):
        rows.append((f"{stage} stage, one core, zstd MCAP (ms/frame)",
                     partial(_stage_ms, fmt="mcap", stage=stage), "{:.2f}", ""))
    out = ["", "## Before and after issue 22 (parallel runs that scale)", "",
           f"Before: {path.name}, bench/results.json before issue 22 (the run of git "
           f"{m['machine']['git']}, {m['date'][:10]}); after: this run.", "",
           "| figure | before | after | target |", "|---|---:|---:|---|"]
    for label, get, fmt, target in rows:
        a, b = get(old), get(now)
        if a is None and b is None:
            continue
        out.append(f"| {label} | {'-' if a is None else fmt.format(a)} | "
                   f"{'-' if b is None else fmt.format(b)} | {target} |")
    return out


def keep_sections(doc: dict[str, Any], saved_path: Path) -> None:
    """Take every section of the saved results.json that this run did not run (``--keep``)."""
    saved = json.loads(saved_path.read_text(encoding="utf-8"))
    ran = set(doc["sections"])
    kept = [n for n in saved["sections"] if n not in ran and n in SECTIONS]
    meta, old = doc["meta"], saved["meta"]
    for n in kept:
        res = saved["results"].get(n)
        if res is not None:
            doc["results"][n] = res
            try:
                doc["verdicts"][n] = judge(n, res)  # today's targets
            except (KeyError, TypeError):
                doc["verdicts"][n] = saved["verdicts"].get(n, [])
        if n in saved["errors"]:
            doc["errors"][n] = saved["errors"][n]
        for key in ("section_s", "section_load", "sizes"):
            if n in old.get(key, {}):
                meta[key][n] = old[key][n]
    doc["sections"] = [n for n in SECTIONS if n in ran or n in kept]
    meta["kept"] = kept
    # where each kept section was measured: the saved run, or the run it had kept it from
    origin = {n: old.get("origin", {}).get(n, f"{old['date']} (git {old['machine']['git']})")
              for n in kept}
    meta["origin"] = origin
    notes = [x for x in old.get("notes", []) if any(f"section {n} " in x for n in kept)]
    for run_of in dict.fromkeys(origin.values()):
        names = [n for n in kept if origin[n] == run_of]
        notes.append(f"section{'s' if len(names) > 1 else ''} {', '.join(names)} kept from the "
                     f"run of {run_of} (`--keep {saved_path.name}`), not run again")
    meta["notes"] = [*meta.get("notes", []), *notes]


# ---------------------------------------------------------------------------------- main
def parse_only(text: str | None) -> tuple[str, ...]:
    if not text:
        return SECTIONS
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in SECTIONS]
    if bad:
        raise SystemExit(f"run_bench.py: unknown section(s) {', '.join(bad)}; choose from "
                         f"{', '.join(SECTIONS)}")
    return tuple(n for n in SECTIONS if n in names)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Run scanfusion's benchmarks; write RESULTS.md "
                                             "and results.json.")
    ap.add_argument("--out", type=Path, default=BENCH / "RESULTS.md",
                    help="the markdown report (default bench/RESULTS.md)")
    ap.add_argument("--json", type=Path, default=None,
                    help="the raw figures (default: results.json beside --out)")
    ap.add_argument("--quick", action="store_true", help="smoke run with small sizes")
    ap.add_argument("--only", default=None,
                    help=f"comma-separated sections to run: {','.join(SECTIONS)}")
    ap.add_argument("--cpu", type=int, default=0, help="the CPU to pin to (default 0)")
    ap.add_argument("--no-profile", action="store_true",
                    help="do not profile the code behind a missed fuse/fusion target")
    ap.add_argument("--keep", type=Path, default=None, metavar="JSON",
                    help="take the sections not run from this saved results.json")
    ap.add_argument("--render", type=Path, default=None, metavar="JSON",
                    help="run nothing: write --out again from a saved results.json")
    args = ap.parse_args(argv)
    if args.render is not None:
        saved = json.loads(args.render.read_text(encoding="utf-8"))
        args.out.write_text(render(saved), encoding="utf-8")
        print(f"[run_bench] wrote {args.out} from {args.render}", flush=True)
        return 0
    sections = parse_only(args.only)
    json_path = args.json or args.out.with_name("results.json")
    sizes = SIZES["quick" if args.quick else "full"]

    affinity = pin_parent(args.cpu)
    t_start = time.perf_counter()
    doc: dict[str, Any] = {
        "meta": {"date": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                 "command": command_line(), "quick": args.quick, "cpu": args.cpu,
                 "machine": machine_info(affinity), "loadavg_start": list(os.getloadavg()),
                 "section_s": {}, "section_load": {},
                 "sizes": {k: sizes[k] for k in sections}},
        "sections": list(sections), "results": {}, "verdicts": {}, "errors": {},
    }
    for name in sections:
        print(f"[run_bench] {name} ...", flush=True)
        doc["meta"]["section_load"][name] = os.getloadavg()[0]
        t0 = time.perf_counter()
        try:
            res = RUNNERS[name](sizes[name], args.cpu)
            doc["results"][name] = res
            doc["verdicts"][name] = judge(name, res)
            if (name == "fuse" and not args.no_profile
                    and any(t["ok"] is False for t in doc["verdicts"][name])):
                import bench_fuse

                res["profile"] = bench_fuse.profile_fuse(cpu=args.cpu, top=PROFILE_TOP,
                                                         **sizes["profile"])
            if (name == "fusion" and not args.no_profile
                    and any(t["ok"] is False for t in doc["verdicts"][name])):
                doc["profile_gridbased"] = profile_gridbased(sizes["fusion"]["repeats"])
        except Exception:
            doc["errors"][name] = traceback.format_exc()
            print(doc["errors"][name], file=sys.stderr, flush=True)
        doc["meta"]["section_s"][name] = time.perf_counter() - t0
        for t in doc["verdicts"].get(name, []):
            print(f"[run_bench]   {tverdict(t)}: {t['target']}: {t['measured']}",
                  flush=True)
    doc["meta"]["wall_s"] = time.perf_counter() - t_start
    doc["meta"]["loadavg_end"] = list(os.getloadavg())
    if args.keep is not None:
        keep_sections(doc, args.keep)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(doc, indent=1, default=float) + "\n", encoding="utf-8")
    args.out.write_text(render(doc), encoding="utf-8")
    print(f"[run_bench] wrote {args.out} and {json_path} in {doc['meta']['wall_s']:.0f} s",
          flush=True)
    return 1 if doc["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
