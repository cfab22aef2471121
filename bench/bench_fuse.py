"""Benchmark of the whole ``fuse`` (read, extract, all three strategies, write MCAP), and its
streaming memory.

Speed (:func:`run_speed`): the ``corridor`` scenario is simulated (``frames`` VLP-16 revolutions
of 28,800 points at 10 Hz, the MPR at 5 Hz, /tf and /odom at 50 Hz) into a bag of each format in
``formats``. A child process pinned to one CPU (``os.sched_setaffinity``) and with
``OMP_NUM_THREADS=1`` then times, interleaved (a, b, a, b, ...) after one untimed warm-up read,
``repeats`` times each:

(a) floor: a bare rosbags ``AnyReader`` loop over the same bag that deserialises every message
    of every topic (what ``fuse`` reads: clouds, radar, /tf, /tf_static, /odom);
(b) ``scanfusion_cli.pipeline.fuse(bag, out.mcap)`` with the default configuration (all three
    strategies), wall time of the call (opening the bag to the closed, fsync'ed output).

The best of each is kept. Targets (issue 22): frames / time(b) >= 250 frames/s on one core for
the zstd MCAP and >= 400 frames/s for the ROS 1 bag (:data:`TARGET_FPS`; 25x and 40x the
sensor's real time) and, for the zstd MCAP, time(b) / time(a) <= 3, judged on wall time; the
same figures in CPU time of the child are the cross-check on a shared machine (other work
holding the CPU inflates wall time, not CPU time; ``cpu_share`` = CPU / wall of the fastest
fuse). The per-stage
seconds of the fastest fuse (``RunResult.timing.stage_seconds``) show where the time
goes.

Memory (:func:`run_memory`): peak RSS of a child process that runs ``fuse`` on a ``short``-frame
bag and on a ``long``-frame bag (600 vs 6000 frames: 1 vs 10 minutes at 10 Hz). The peak is the
child's ``ru_maxrss`` as ``/usr/bin/time -v`` reports it (the child also reads its own VmHWM
from /proc as a cross-check). Not ``os.wait4`` / ``getrusage(RUSAGE_CHILDREN)`` of a child
started straight from this process: Linux carries the parent's RSS at fork (with vfork, which
subprocess uses, the parent's peak) over exec into the child's ru_maxrss, so those report the
benchmark's own footprint (~95 MB after building a bag) instead of fuse's; they are the fallback
when GNU time is absent, stated as an upper bound. Simulating 6000 frames would take minutes
and ~3.5 GB, so both bags are built the same way from one window of ``template_frames``
simulated frames repeated with shifted stamps (log times and header stamps; /tf_static once),
written with scanfusion's writer (ROS 1 ``.bag``: rosbags' rosbag1 writer, uncompressed;
``.mcap``: zstd) into a temporary directory under /tmp that is removed afterwards. The child
also samples its current RSS and anonymous RSS (RssAnon: the heap, without the mapped
libraries) every ``sample_every`` frames, so growth within one run is visible too. Target:
peak(long) <= 1.1 x peak(short). The same two bags are then fused with ``--jobs 2`` (issue 22:
the workers read the bag themselves) by a child that is not pinned: its own peak (VmHWM, read at
the end) and the sum over its workers of theirs (:class:`Watch`: each worker's VmHWM and Pss read
from /proc every 50 ms by this process while it runs; GNU time's figure would be the largest of
the processes, not a sum) are each flat when the long bag's is within 10 % of the short bag's
(judged on VmHWM; Pss, which shares a forked worker's pages with the main process, is shown).
Skipped, with the reason, when the temporary directory has less than 10 GB free.

    python bench/bench_fuse.py [--quick]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SCENARIO = "corridor"
#: Seconds into the scenario where the simulated window starts (the robot is driving by then).
START_S = 10.0
#: frames/s of the whole fuse on one core, per input format (issue 22's targets)
TARGET_FPS: dict[str, float] = {"mcap": 250.0, "bag": 400.0}
TARGET_READ_RATIO = 3.0
TARGET_MEM_GROWTH = 0.10
MIN_FREE_BYTES = 10 * 10**9
SUFFIX = {"mcap": ".mcap", "bag": ".bag"}
LABEL = {"mcap": "MCAP (ros2, zstd)", "bag": "ROS 1 bag (uncompressed)"}


# ------------------------------------------------------------------------------- helpers
def pin(cpu: int | None) -> list[int]:
    """Pin this process to ``cpu`` (or to the first CPU it may use if ``cpu`` is not among
    them); returns the affinity in force. No-op where sched_setaffinity does not exist."""
    if not hasattr(os, "sched_setaffinity"):
        return []
    allowed = sorted(os.sched_getaffinity(0))
    if cpu is not None:
        os.sched_setaffinity(0, {cpu if cpu in allowed else allowed[0]})
    return sorted(os.sched_getaffinity(0))


def bare_read(path: Path) -> int:
    """(a) the floor: a bare AnyReader loop deserialising every message; returns the count."""
    from rosbags.highlevel import AnyReader

    from scanfusion_cli.io.typestore import ros2_store

    n = 0
    with AnyReader([path], default_typestore=ros2_store()) as reader:
        for con, _, raw in reader.messages(connections=reader.connections):
            reader.deserialize(raw, con.msgtype)
            n += 1
    return n


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _rss_now() -> int:
    """Current resident set size in bytes (0 where /proc is not available)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _anon_now() -> int:
    """Current anonymous resident memory (RssAnon: the heap, not the mapped libraries, whose
    pages the kernel may drop and reload under page-cache pressure), bytes; 0 without /proc."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _maxrss_bytes(ru: Any) -> int:
    # Linux reports ru_maxrss in KiB, macOS in bytes
    return int(ru.ru_maxrss) * (1 if sys.platform == "darwin" else 1024)


def _tmp_parent() -> str | None:
    return "/tmp" if os.path.isdir("/tmp") else None


def _result_dict(res: Any) -> dict[str, Any]:
    return {
        "frames": res.scans.frames, "paired": res.pairing.paired,
        "unpaired": res.pairing.unpaired, "radar_scans": res.pairing.radar_scans,
        "points_sum": res.scans.points_sum, "messages_written": res.messages_written,
        "warnings": res.scans.warnings, "skipped": res.damage.skipped,
        "partial": res.damage.partial, "stage_seconds": dict(res.timing.stage_seconds),
        "wall_seconds": res.timing.wall_seconds,
    }


#: GNU time: its child's ru_maxrss is clean. A child forked straight from this process is not:
#: Linux carries the parent's RSS at fork (vfork: its peak) over exec into the child's ru_maxrss.
GNU_TIME = "/usr/bin/time" if os.access("/usr/bin/time", os.X_OK) else None


class Watch:
    """Peaks of the processes below a benchmark child (its workers), sampled from this process
    (a thread in the child would change it: issue 22's pipeline forks its workers only from a
    process running one thread). Per pid, the largest VmHWM (the kernel's peak RSS; a forked
    worker's counts the pages it still shares with the main process) and the largest Pss
    (smaps_rollup: shared pages divided among their sharers) seen every ``every_s``."""

    def __init__(self, every_s: float = 0.05) -> None:
        self.every_s = every_s
        self.hwm: dict[int, int] = {}
        self.pss: dict[int, int] = {}

    def sample(self, main_pid: int) -> None:
        for pid in _descendants(main_pid):
            kib = _status_kib(pid, "VmHWM:")
            if kib:
                self.hwm[pid] = max(self.hwm.get(pid, 0), kib * 1024)
            pss = _pss_kib(pid)
            if pss:
                self.pss[pid] = max(self.pss.get(pid, 0), pss * 1024)

    def wait(self, proc: Any) -> tuple[int, Any]:
        """Sample until ``proc`` exits; returns its (wait status, rusage)."""
        main_pid = None
        while True:
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                return status, ru
            if main_pid is None:  # under GNU time: the interpreter is time's child
                kids = _descendants(proc.pid)
                main_pid = kids[0] if GNU_TIME is not None and kids else \
                    (proc.pid if GNU_TIME is None else None)
            if main_pid is not None:
                self.sample(main_pid)
            time.sleep(self.every_s)

    def record(self) -> dict[str, Any]:
        return {"workers_seen": len(self.hwm),
                "worker_hwm_bytes": sorted(self.hwm.values()),
                "workers_hwm_sum_bytes": sum(self.hwm.values()),
                "worker_pss_bytes": sorted(self.pss.values()),
                "workers_pss_sum_bytes": sum(self.pss.values())}


def _pss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/smaps_rollup", encoding="ascii") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _spawn(args: list[str], cpu: int | None, watch: Watch | None = None
           ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run ``bench_fuse.py _child <args>`` in a fresh interpreter (under ``/usr/bin/time -v``
    where present); returns (the JSON it wrote, its peak RSS: ``bytes`` and ``how``). With
    ``watch``, its workers are sampled while it runs."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with tempfile.TemporaryDirectory(prefix="bench_fuse_child_", dir=_tmp_parent()) as tmp:
        out = Path(tmp) / "result.json"
        tfile = Path(tmp) / "time.txt"
        cmd = [sys.executable, str(Path(__file__).resolve()), "_child", *args, "--json", str(out)]
        if cpu is not None:
            cmd += ["--cpu", str(cpu)]
        if GNU_TIME is not None:
            cmd = [GNU_TIME, "-v", "-o", str(tfile), *cmd]
        proc = subprocess.Popen(cmd, env=env)
        if watch is not None:
            status, ru = watch.wait(proc)
        else:
            _, status, ru = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            raise RuntimeError(f"benchmark child {' '.join(args[:1])} exited {proc.returncode}")
        data = json.loads(out.read_text(encoding="utf-8"))
        peak: dict[str, Any] = {"bytes": _maxrss_bytes(ru), "how": "os.wait4 ru_maxrss "
                                "(includes this process's RSS at fork: an upper bound)"}
        if GNU_TIME is not None:
            for line in tfile.read_text(encoding="utf-8", errors="replace").splitlines():
                if "Maximum resident set size" in line:
                    peak = {"bytes": int(line.rsplit(":", 1)[1]) * 1024,
                            "how": "ru_maxrss of the child, by /usr/bin/time -v"}
    return data, peak


def _vmhwm() -> int:
    """This process's own peak RSS (VmHWM, bytes), 0 where /proc is not available."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


# ------------------------------------------------------------------------------ children
def _child_speed(bag: Path, out: Path, repeats: int) -> dict[str, Any]:
    from scanfusion_cli.pipeline import fuse

    n_msgs = bare_read(bag)  # warm-up: page cache, lazy imports, typestores
    bare_s: list[float] = []
    fuse_s: list[float] = []
    bare_cpu: list[float] = []
    fuse_cpu: list[float] = []
    results: list[dict[str, Any]] = []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        n = bare_read(bag)
        bare_s.append(time.perf_counter() - t0)
        bare_cpu.append(time.process_time() - c0)
        if n != n_msgs:
            raise RuntimeError(f"bare read of {bag}: {n} messages, then {n_msgs}")
        t0, c0 = time.perf_counter(), time.process_time()
        res = fuse(bag, out, force=True)
        fuse_s.append(time.perf_counter() - t0)
        fuse_cpu.append(time.process_time() - c0)
        results.append(_result_dict(res))
    best = min(range(repeats), key=fuse_s.__getitem__)
    return {"messages": n_msgs, "bare_s": bare_s, "fuse_s": fuse_s, "bare_cpu_s": bare_cpu,
            "fuse_cpu_s": fuse_cpu, "best": results[best], "output_bytes": _size(out)}


def _descendants(pid: int) -> list[int]:
    """The processes below ``pid`` (children, theirs, ...), from /proc/PID/task/*/children."""
    out: list[int] = []
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for t in tasks:
            try:
                with open(f"/proc/{p}/task/{t}/children", encoding="ascii") as f:
                    kids = [int(x) for x in f.read().split()]
            except (OSError, ValueError):
                continue
            out += kids
            todo += kids
    return out


def _status_kib(pid: int, key: str) -> int:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(key):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _child_memory(bag: Path, out: Path, sample_every: int, jobs: int = 1) -> dict[str, Any]:
    from scanfusion_cli.pipeline import fuse

    forced: list[str] = []
    if jobs > 1:
        import bench_jobs

        forced = bench_jobs.force_workers()  # the --quick bags are below the small-bag rule

    samples: list[tuple[int, int]] = []
    anon: list[tuple[int, int]] = []

    def progress(done: int, total: int) -> None:
        del total
        if done == 1 or done % sample_every == 0:
            samples.append((done, _rss_now()))
            anon.append((done, _anon_now()))

    rss_imports = _rss_now()
    anon_imports = _anon_now()
    peak_imports = _vmhwm()
    t0 = time.perf_counter()
    res = fuse(bag, out, force=True, progress=progress, jobs=jobs)
    wall = time.perf_counter() - t0
    return {"rss_after_imports": rss_imports, "peak_after_imports": peak_imports,
            "anon_after_imports": anon_imports, "rss_samples": samples, "anon_samples": anon,
            "wall_s": wall, "result": _result_dict(res), "jobs": jobs,
            "jobs_used": res.timing.jobs, "forced": forced,
            "ru_maxrss_self": _maxrss_bytes(resource.getrusage(resource.RUSAGE_SELF))}


def _child_profile(bag: Path, out: Path, top: int) -> dict[str, Any]:
    from scanfusion_cli.pipeline import fuse

    fuse(bag, out, force=True)  # warm-up
    prof = cProfile.Profile()
    prof.enable()
    res = fuse(bag, out, force=True)
    prof.disable()
    return {"frames": res.scans.frames, **profile_rows(prof, top)}


def profile_rows(prof: cProfile.Profile, top: int) -> dict[str, Any]:
    """The ``top`` functions by own time (tottime) and by cumulative time of a profile."""
    st = pstats.Stats(prof)
    raw: dict[Any, Any] = st.stats  # type: ignore[attr-defined]
    # own times sum to the profiled time; a cumulative time may exceed that sum slightly
    # (profiler overhead), so shares are taken of the larger of the two
    total = max(sum(v[2] for v in raw.values()), max((v[3] for v in raw.values()), default=0.0))

    def name(key: tuple[str, int, str]) -> str:
        file, line, func = key
        if file == "~":
            return func
        parts = Path(file).parts
        for anchor in ("scanfusion_cli", "site-packages"):
            if anchor in parts:
                i = parts.index(anchor)
                parts = parts[i + (anchor == "site-packages"):]
                break
        else:
            parts = parts[-2:]
        return f"{'/'.join(parts)}:{line}({func})"

    def rows(col: int) -> list[dict[str, Any]]:
        keys = sorted(raw, key=lambda k: raw[k][col], reverse=True)[:top]
        return [{"function": name(k), "ncalls": raw[k][1], "tottime": raw[k][2],
                 "cumtime": raw[k][3]} for k in keys]

    return {"total_s": total, "by_tottime": rows(2), "by_cumtime": rows(3)}


# -------------------------------------------------------------------------------- bags
def simulate_bag(path: Path, frames: int, seed: int = 0) -> dict[str, Any]:
    """Simulate ``frames`` corridor frames into ``path`` (format by suffix)."""
    from scanfusion_cli.sim.simulate import simulate

    t0 = time.perf_counter()
    res = simulate(SCENARIO, path, frames=frames, seed=seed, start_s=START_S, force=True)
    return {"frames": res.frames, "radar_scans": res.radar_scans, "messages": res.messages,
            "points": res.points, "size_bytes": _size(path),
            "build_s": time.perf_counter() - t0}


def _headers(msg: Any) -> list[Any]:
    """The std_msgs/Header objects of a message (its own, or those of TFMessage transforms)."""
    hdr = getattr(msg, "header", None)
    if hdr is not None:
        return [hdr]
    return [t.header for t in getattr(msg, "transforms", ())]


def repeated_bag(template: Path, path: Path, frames: int) -> dict[str, Any]:
    """Write ``frames`` LiDAR frames to ``path`` by repeating every message of the bag
    ``template`` with log times and header stamps shifted by whole template windows (the
    template's LiDAR frame count / rate); /tf_static only once."""
    from rosbags.highlevel import AnyReader

    from scanfusion_cli.contract import LIDAR_TOPIC, TF_STATIC_TOPIC
    from scanfusion_cli.io.typestore import ros2_store
    from scanfusion_cli.io.writer import open_writer
    from scanfusion_cli.sim.scenario import find_scenario, load_scenario
    from scanfusion_cli.sim.simulate import _ensure_ros1_types

    t0 = time.perf_counter()
    store = ros2_store()
    rate = load_scenario(find_scenario(SCENARIO)).lidar.rate_hz
    period = round(1e9 / rate)
    msgs: list[tuple[str, str, int, Any, list[tuple[Any, int]]]] = []
    with AnyReader([template], default_typestore=store) as reader:
        for con, t, raw in reader.messages(connections=reader.connections):
            msg = reader.deserialize(raw, con.msgtype)
            hdrs = [(h, h.stamp.sec * 1_000_000_000 + h.stamp.nanosec) for h in _headers(msg)]
            msgs.append((con.topic, con.msgtype, int(t), msg, hdrs))
    tpl_frames = sum(1 for m in msgs if m[0] == LIDAR_TOPIC)
    first_lidar = min(m[2] for m in msgs if m[0] == LIDAR_TOPIC)
    window = tpl_frames * period
    end = first_lidar + frames * period  # exclusive: frames LiDAR frames in all
    time_cls = store.types["builtin_interfaces/msg/Time"]
    fmt = "bag" if path.suffix == ".bag" else "mcap"
    if fmt == "bag":
        _ensure_ros1_types()  # tf2_msgs/TFMessage for the Noetic store (as simulate does)
    written = lidar = 0
    with open_writer(path, fmt, force=True) as w:
        rep = 0
        while True:
            off = rep * window
            if first_lidar + off >= end:
                break
            for topic, msgtype, t, msg, hdrs in msgs:
                if (rep and topic == TF_STATIC_TOPIC) or t + off >= end:
                    continue
                for h, stamp in hdrs:
                    s = stamp + off
                    h.stamp = time_cls(sec=s // 1_000_000_000, nanosec=s % 1_000_000_000)
                w.add_topic(topic, msgtype)
                w.write(topic, t + off, msg)
                written += 1
                lidar += topic == LIDAR_TOPIC
            rep += 1
    if lidar != frames:
        raise RuntimeError(f"{path}: wrote {lidar} LiDAR frames, wanted {frames}")
    return {"frames": lidar, "messages": written, "template_frames": tpl_frames,
            "size_bytes": _size(path), "build_s": time.perf_counter() - t0}


# ---------------------------------------------------------------------------- the runs
def run_speed(frames: int = 300, formats: tuple[str, ...] = ("mcap", "bag"), repeats: int = 3,
              cpu: int | None = 0) -> dict[str, Any]:
    """Whole-fuse speed per input format (see the module doc)."""
    out: dict[str, Any] = {"scenario": SCENARIO, "start_s": START_S, "frames": frames,
                           "repeats": repeats, "cpu": cpu, "target_fps": dict(TARGET_FPS),
                           "target_read_ratio": TARGET_READ_RATIO, "formats": {}}
    with tempfile.TemporaryDirectory(prefix="bench_fuse_", dir=_tmp_parent()) as tmp:
        for fmt in formats:
            bag = Path(tmp) / f"corridor{SUFFIX[fmt]}"
            info = simulate_bag(bag, frames)
            data, peak = _spawn(["speed", str(bag), str(Path(tmp) / "fused.mcap"),
                                 "--repeats", str(repeats)], cpu)
            a, b = min(data["bare_s"]), min(data["fuse_s"])
            ca, cb = min(data["bare_cpu_s"]), min(data["fuse_cpu_s"])
            n = data["best"]["frames"]
            out["formats"][fmt] = {
                "label": LABEL[fmt], "bag": info, **data, "peak_rss_bytes": peak["bytes"],
                "target_fps": TARGET_FPS[fmt],
                "bare_best_s": a, "fuse_best_s": b, "fuse_fps": n / b, "bare_fps": n / a,
                "ratio": b / a, "fuse_cpu_fps": n / cb, "ratio_cpu": cb / ca,
                "cpu_share": cb / b,
                "fps_ok": n / b >= TARGET_FPS[fmt], "ratio_ok": b / a <= TARGET_READ_RATIO,
            }
            bag.unlink()
    return out


def profile_fuse(frames: int = 100, fmt: str = "mcap", top: int = 15,
                 cpu: int | None = 0) -> dict[str, Any]:
    """cProfile of one fuse run (after a warm-up run) on a simulated bag, in a pinned child."""
    with tempfile.TemporaryDirectory(prefix="bench_fuse_prof_", dir=_tmp_parent()) as tmp:
        bag = Path(tmp) / f"corridor{SUFFIX[fmt]}"
        simulate_bag(bag, frames)
        data, _ = _spawn(["profile", str(bag), str(Path(tmp) / "fused.mcap"),
                          "--top", str(top)], cpu)
    return {"format": fmt, **data}


def run_memory(short: int = 600, long: int = 6000, formats: tuple[str, ...] = ("bag", "mcap"),
               template_frames: int = 20, cpu: int | None = 0,
               sample_every: int | None = None,
               jobs: tuple[int, ...] = (1, 2)) -> dict[str, Any]:
    """Peak RSS of a fuse child on a short and a long bag, per format (see the module doc);
    with each N > 1 of ``jobs`` too: the main process's peak and the sum of its workers'."""
    every = sample_every or max(long // 30, 1)
    out: dict[str, Any] = {"short_frames": short, "long_frames": long, "jobs": list(jobs),
                           "template_frames": template_frames, "target_growth": TARGET_MEM_GROWTH,
                           "sample_every": every, "formats": {}, "skipped": None}
    with tempfile.TemporaryDirectory(prefix="bench_fuse_mem_", dir=_tmp_parent()) as tmp:
        free = shutil.disk_usage(tmp).free
        out["free_bytes"] = free
        if free < MIN_FREE_BYTES:
            out["skipped"] = (f"only {free / 1e9:.1f} GB free in {tmp} (< "
                              f"{MIN_FREE_BYTES / 1e9:.0f} GB needed for the "
                              f"{long}-frame bag)")
            return out
        template = Path(tmp) / "template.mcap"
        out["template"] = simulate_bag(template, template_frames)
        for fmt in formats:
            row: dict[str, Any] = {"label": LABEL[fmt]}
            for key, n in (("short", short), ("long", long)):
                bag = Path(tmp) / f"{key}{SUFFIX[fmt]}"
                info = repeated_bag(template, bag, n)
                each = str(every if key == "long" else max(n // 30, 1))
                fused = str(Path(tmp) / "fused.mcap")
                data, peak = _spawn(["memory", str(bag), fused, "--sample-every", each], cpu)
                row[key] = {"bag": info, **data, "peak_rss_bytes": peak["bytes"],
                            "peak_how": peak["how"],
                            "fps": data["result"]["frames"] / data["wall_s"]}
                for j in jobs[1:]:  # not pinned: the workers take the other cores
                    watch = Watch()
                    data, _ = _spawn(["memory", str(bag), fused, "--sample-every", each,
                                      "--jobs", str(j)], None, watch)
                    row[f"{key}_jobs{j}"] = {**data, **watch.record(),
                                             "main_peak_bytes": data["vmhwm_bytes"],
                                             "fps": data["result"]["frames"] / data["wall_s"]}
                bag.unlink()
                (Path(tmp) / "fused.mcap").unlink(missing_ok=True)
            p_s, p_l = row["short"]["peak_rss_bytes"], row["long"]["peak_rss_bytes"]
            row["growth"] = p_l / p_s - 1.0
            row["ok"] = row["growth"] <= TARGET_MEM_GROWTH
            row["slope_mib_per_1000"] = _slope(row["long"]["anon_samples"])
            for j in jobs[1:]:
                s_, l_ = row[f"short_jobs{j}"], row[f"long_jobs{j}"]
                g_main = l_["main_peak_bytes"] / s_["main_peak_bytes"] - 1.0
                g_work = (l_["workers_hwm_sum_bytes"] / s_["workers_hwm_sum_bytes"] - 1.0
                          if s_["workers_hwm_sum_bytes"] else None)
                g_pss = (l_["workers_pss_sum_bytes"] / s_["workers_pss_sum_bytes"] - 1.0
                         if s_["workers_pss_sum_bytes"] else None)
                row[f"jobs{j}"] = {"growth_main": g_main, "growth_workers": g_work,
                                   "growth_workers_pss": g_pss,
                                   "ok": g_main <= TARGET_MEM_GROWTH and g_work is not None
                                   and g_work <= TARGET_MEM_GROWTH}
            out["formats"][fmt] = row
    return out


def _slope(samples: list[list[int]]) -> float | None:
    """Least-squares slope of memory (MiB) per 1000 frames over the second half of samples."""
    pts = samples[len(samples) // 2:]
    if len(pts) < 2:
        return None
    xs = [p[0] / 1000 for p in pts]
    ys = [p[1] / 2**20 for p in pts]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    den = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / den if den else None


def run(quick: bool = False, cpu: int | None = 0) -> dict[str, Any]:
    """Both measurements: ``{"speed": run_speed(...), "memory": run_memory(...)}``."""
    if quick:
        return {"speed": run_speed(frames=50, repeats=2, cpu=cpu),
                "memory": run_memory(short=60, long=600, cpu=cpu)}
    return {"speed": run_speed(cpu=cpu), "memory": run_memory(cpu=cpu)}


# -------------------------------------------------------------------------------- main
def _child_main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="bench_fuse.py _child")
    p.add_argument("what", choices=("speed", "memory", "profile"))
    p.add_argument("bag", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--cpu", type=int)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sample-every", type=int, default=100)
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--jobs", type=int, default=1)
    a = p.parse_args(argv)
    affinity = pin(a.cpu)
    if a.what == "speed":
        data = _child_speed(a.bag, a.out, a.repeats)
    elif a.what == "memory":
        data = _child_memory(a.bag, a.out, a.sample_every, a.jobs)
    else:
        data = _child_profile(a.bag, a.out, a.top)
    data["affinity"] = affinity
    data["vmhwm_bytes"] = _vmhwm()
    a.json.write_text(json.dumps(data), encoding="utf-8")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_child":
        _child_main(sys.argv[2:])
    else:
        ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
        ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
        res = run(quick=ap.parse_args().quick)
        print(json.dumps(res, indent=1, default=str))
