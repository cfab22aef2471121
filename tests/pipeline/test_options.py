"""`fuse`/`extract` options and signals: the time window (exact boundaries), which topics pass
through, progress lines in logs, stdout vs stderr, SIGHUP (a real process, a real signal)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from scanfusion_cli.campaign.tasks import TaskOptions
from scanfusion_cli.cli import console, main
from scanfusion_cli.contract import FUSED_KINDS, LIDAR_SCAN_TOPICS, RADAR_FIXED_TOPIC, fused_topic
from scanfusion_cli.io import open_bag, ros2_store, scan_from_msg
from scanfusion_cli.io.outputs import temporaries
from scanfusion_cli.pipeline import PipelineError, extract, fuse
from tests.helpers.bagfactory import STAMP0, make_cloud, make_scan, write_bag

SCANFUSION = str(Path(sys.executable).with_name("scanfusion"))
MS = 1_000_000
S = 1_000_000_000
T = ros2_store().types
SLAM = LIDAR_SCAN_TOPICS["slam"]


def _hdr(stamp: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=stamp // S, nanosec=stamp % S), frame_id=frame)


def _tf_static(stamp: int) -> Any:
    tr = T["geometry_msgs/msg/TransformStamped"](
        header=_hdr(stamp, "base_link"), child_frame_id="velodyne",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.4),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    return T["tf2_msgs/msg/TFMessage"](transforms=[tr])


def _odom(stamp: int) -> Any:
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["nav_msgs/msg/Odometry"](
        header=_hdr(stamp, "odom"), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
            covariance=np.zeros(36)))


def timed_run() -> Iterator[tuple[str, int, Any]]:
    """/tf_static at 0 s (the bag's first message); LiDAR frames at 1.0, 1.1, ..., 1.9 s, each
    with /odom 10 ms and a radar scan 30 ms after it: the last message is at 1.93 s."""
    rng = np.random.default_rng(5)
    yield "/tf_static", STAMP0, _tf_static(STAMP0)
    for i in range(10):
        t = STAMP0 + S + i * 100 * MS
        yield "/velodyne_points", t, make_cloud(500, rng, stamp_ns=t)[0]
        yield "/odom", t + 10 * MS, _odom(t + 10 * MS)
        yield "/mpr_scan", t + 30 * MS, make_scan(200, rng, stamp_ns=t + 30 * MS)


@pytest.fixture(scope="module")
def timed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp("w") / "timed.mcap", "mcap", timed_run())


def _topics(path: Path) -> tuple[Counter[str], list[int]]:
    with open_bag(path) as bag:
        msgs = list(bag.messages())
    stamps = [scan_from_msg(m.msg).stamp_ns for m in msgs if m.topic == SLAM]
    return Counter(m.topic for m in msgs), stamps


FRAME = [STAMP0 + S + i * 100 * MS for i in range(10)]


# ----------------------------------------------------------------------------- window
def test_window_start_is_in_end_is_out(tmp_path: Path, timed: Path) -> None:
    """[1.2 s, 1.5 s): the frame logged at exactly 1.2 s is in, the one at exactly 1.5 s out;
    /tf_static from 0 s is kept; /odom and radar only inside."""
    res = fuse(timed, tmp_path / "o.mcap", start_s=1.2, end_s=1.5)
    counts, stamps = _topics(tmp_path / "o.mcap")
    assert stamps == FRAME[2:5]
    assert res.scans.frames == 3 and res.pairing.radar_scans == 3 and res.pairing.paired == 3
    assert counts["/tf_static"] == 1 and counts["/odom"] == 3
    assert counts[RADAR_FIXED_TOPIC] == 3
    assert counts[fused_topic("heuristic", "slam", None)] == 3
    out, _ = res.report()
    assert out[0].startswith("fused 3 frames of /velodyne_points from 1.2 s to 1.5 s in ")


def test_window_one_nanosecond_either_side(tmp_path: Path, timed: Path) -> None:
    """A start 1 ns after a frame leaves it out; an end 1 ns after a frame takes it in."""
    res = extract(timed, tmp_path / "o.mcap", start_s=1.200000001, end_s=1.500000001)
    _, stamps = _topics(tmp_path / "o.mcap")
    assert stamps == FRAME[3:6] and res.scans.frames == 3


def test_window_open_ends(tmp_path: Path, timed: Path) -> None:
    extract(timed, tmp_path / "a.mcap", end_s=1.1)
    assert _topics(tmp_path / "a.mcap")[1] == FRAME[:1]
    extract(timed, tmp_path / "b.mcap", start_s=1.85)
    assert _topics(tmp_path / "b.mcap")[1] == FRAME[9:]
    extract(timed, tmp_path / "c.mcap", start_s=0.0)
    assert _topics(tmp_path / "c.mcap")[1] == FRAME


def _cli(*args: str) -> Any:
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.mark.parametrize(("args", "text"), [
    (["--start", "1.931"], "--start 1.931 s is after the bag's end: it is 1.930 s long"),
    (["--start", "1.93"], "no LiDAR frame from 1.93 s to the end (the bag is 1.930 s long"),
    (["--start", "1.5", "--end", "1.5"], "--end 1.5 s must be after --start 1.5 s"),
    (["--start", "-1"], "--start must be a finite number of seconds >= 0"),
    (["--end", "0.5"], "no LiDAR frame from 0 s to 0.5 s"),
])
def test_window_errors_are_one_line(tmp_path: Path, timed: Path, args: list[str],
                                    text: str) -> None:
    out = tmp_path / "o.mcap"
    r = _cli("fuse", str(timed), "-o", str(out), *args)
    lines = r.stderr.splitlines()
    assert r.exit_code == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith("scanfusion: error: ") and text in lines[0], lines[0]
    assert not out.exists() and not temporaries(tmp_path)


# ------------------------------------------------------------------------ passthrough
def test_passthrough_default_none_and_named(tmp_path: Path, timed: Path) -> None:
    fuse(timed, tmp_path / "d.mcap")
    fuse(timed, tmp_path / "n.mcap", passthrough=())
    fuse(timed, tmp_path / "o.mcap", passthrough=("/odom",))
    d, n, o = (_topics(tmp_path / f"{x}.mcap")[0] for x in "dno")
    assert d["/tf_static"] == 1 and d["/odom"] == 10
    assert "/tf_static" not in n and "/odom" not in n and n[SLAM] == 10
    assert "/tf_static" not in o and o["/odom"] == 10
    r = _cli("fuse", str(timed), "-o", str(tmp_path / "c.mcap"), "--no-passthrough")
    assert r.exit_code == 0 and "/odom" not in _topics(tmp_path / "c.mcap")[0]
    # the LiDAR and radar topics too (issue 21.2): processed and copied, once each
    fuse(timed, tmp_path / "l.mcap", passthrough=("/velodyne_points", "/mpr_scan", "/odom"))
    lc = _topics(tmp_path / "l.mcap")[0]
    assert lc["/velodyne_points"] == lc[SLAM] == 10 and lc["/odom"] == 10
    assert lc["/mpr_scan"] == lc["/mpr_scan_fixed"] > 0


@pytest.mark.parametrize(("args", "text"), [
    (["--passthrough", "/nope"], "--passthrough /nope: no such topic; topics: /mpr_scan, "),
    (["--passthrough", "/odom", "--no-passthrough"], "give --passthrough TOPIC or "
                                                     "--no-passthrough, not both"),
])
def test_passthrough_errors_are_one_line(tmp_path: Path, timed: Path, args: list[str],
                                         text: str) -> None:
    r = _cli("fuse", str(timed), "-o", str(tmp_path / "o.mcap"), *args)
    lines = r.stderr.splitlines()
    assert r.exit_code == 1 and len(lines) == 1 and text in lines[0], r.stderr


def test_passthrough_of_a_written_topic_is_refused(tmp_path: Path) -> None:
    """A bag that holds a topic of ours already: copying it would clash with what we write."""
    rng = np.random.default_rng(1)
    msgs = [*timed_run(), (SLAM, STAMP0 + 5 * MS, make_scan(100, rng, stamp_ns=STAMP0))]
    bag = write_bag(tmp_path / "in.mcap", "mcap", sorted(msgs, key=lambda m: m[1]))
    with pytest.raises(PipelineError, match="scanfusion writes that topic itself"):
        extract(bag, tmp_path / "o.mcap", passthrough=(SLAM,))
    extract(bag, tmp_path / "o.mcap")  # by default it is not copied: ours replaces it
    assert _topics(tmp_path / "o.mcap")[0][SLAM] == 10


# ---------------------------------------------------------------- progress and streams
def test_progress_lines_in_a_log_and_the_summary_on_stdout(
        tmp_path: Path, timed: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """stderr is no terminal: a plain line per interval (0 s here: every frame) with frames,
    share, rate and ETA; the summary on stdout; "wrote" on stderr."""
    monkeypatch.setattr(console, "PROGRESS_EVERY_S", 0.0)
    r = _cli("fuse", str(timed), "-o", str(tmp_path / "o.mcap"), "--jobs", "1")
    assert r.exit_code == 0
    prog = [x for x in r.stderr.splitlines() if x.startswith("fusing: ")]
    assert len(prog) == 10
    assert prog[0].startswith("fusing: 1 frames of ~10 (10%), ") and "ETA " in prog[0]
    assert prog[-1].startswith("fusing: 10 frames of ~10 (100%), ") and "frames/s" in prog[-1]
    assert r.stdout.splitlines()[0].startswith("fused 10 frames of /velodyne_points in ")
    assert "fusing:" not in r.stdout and "wrote " not in r.stdout
    assert r.stderr.splitlines()[-1].startswith(f"wrote {tmp_path / 'o.mcap'} (")


# ---------------------------------------------------------------------------- SIGHUP
@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from scanfusion_cli.sim import simulate

    path = tmp_path_factory.mktemp("sim") / "corridor.mcap"
    simulate("corridor", path, seed=3, frames=60)
    return path


#: The CLI as a user starts it, but with workers for any bag size and a progress line per
#: frame (stderr is a pipe): the test knows when frames are being fused.
CLI = ("import sys; from scanfusion_cli.pipeline import segments; "
       "from scanfusion_cli.cli import console, main; segments.MIN_FRAMES_PER_WORKER = 1; "
       "segments.MIN_PIECE_FRAMES = 2; segments.PIECE_FRAMES = 5; "
       "console.PROGRESS_EVERY_S = 0.0; "
       "sys.argv[0] = 'scanfusion'; main()")


def _start(*args: str, **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", CLI, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _wait_for_frames(p: subprocess.Popen[str], frames: int) -> list[str]:
    """Read stderr until the progress says ``frames`` frames are written; the lines read."""
    assert p.stderr is not None
    seen = []
    for line in p.stderr:
        seen.append(line)
        words = line.split()
        if len(words) > 1 and words[0].endswith("ing:") and int(words[1]) >= frames:
            return seen
    pytest.fail(f"the run ended before {frames} frames: {''.join(seen)}")


def _one_count(counts: dict[str, int]) -> int:
    """Every LiDAR and fused topic holds the same number of messages: that number."""
    k = {counts.get(t, 0) for t in LIDAR_SCAN_TOPICS.values()} | \
        {counts.get(fused_topic(a, kind, None), 0) for a in ("heuristic", "model", "gridbased")
         for kind in FUSED_KINDS}
    assert len(k) == 1, counts
    return k.pop()


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_sighup_completes_the_output_and_exits_129(tmp_path: Path, long_run: Path,
                                                   check_mcap: Any, jobs: str) -> None:
    out = tmp_path / "out.mcap"
    p = _start("fuse", str(long_run), "-o", str(out), "--jobs", jobs)
    seen = _wait_for_frames(p, 5)
    p.send_signal(signal.SIGHUP)
    stdout, rest = p.communicate(timeout=240)
    stderr = "".join(seen) + rest
    assert p.returncode == 129, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("scanfusion: interrupted: ") and last.endswith("(SIGHUP)"), stderr
    assert "Traceback" not in stderr
    k = _one_count(check_mcap(out))  # valid, complete, no temporary
    assert 5 <= k < 60
    assert stdout.startswith(f"fused {k} frames of ")


def test_sighup_with_the_terminal_gone(tmp_path: Path, long_run: Path, check_mcap: Any
                                       ) -> None:
    """The ssh session dropped: stdout and stderr lead nowhere (their reader has gone), then
    SIGHUP. The output is completed all the same and the exit status is 129."""
    out = tmp_path / "out.mcap"
    p = _start("fuse", str(long_run), "-o", str(out), "--jobs", "2")
    _wait_for_frames(p, 5)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()
    p.stderr.close()
    p.send_signal(signal.SIGHUP)
    assert p.wait(timeout=240) == 129
    assert 5 <= _one_count(check_mcap(out)) < 60


def test_sighup_under_nohup_is_ignored(tmp_path: Path, long_run: Path) -> None:
    """SIGHUP ignored when the run starts (as `nohup` does): the run goes on to the end."""
    out = tmp_path / "out.mcap"
    p = subprocess.Popen([SCANFUSION, "extract", str(long_run), "-o", str(out), "--jobs", "2",
                          "--end", "2.0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    time.sleep(1.0)
    os.kill(p.pid, signal.SIGHUP)  # (a run already done is a zombie until reaped: no error)
    _, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    with open_bag(long_run) as bag:
        t0 = bag.info.start_ns
        want = sum(1 for m in bag.messages(["/velodyne_points"]) if m.log_time_ns < t0 + 2 * S)
    assert _topics(out)[0][SLAM] == want


# ------------------------------------------------ Ctrl-C to the process group, with workers
def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out.extend(int(x) for x in (task / "children").read_text().split())
    return out


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return True
    return state == "Z"


@pytest.mark.parametrize("second", [False, True], ids=["Ctrl-C", "Ctrl-C then SIGTERM"])
def test_ctrl_c_to_the_process_group_with_workers(tmp_path: Path, long_run: Path,
                                                  check_mcap: Any, second: bool) -> None:
    """What a terminal's Ctrl-C does: SIGINT to the whole foreground process group. The
    workers (in a session of their own) keep serving the main process, which completes the
    output (exit 130, every topic k frames); a second signal abandons it (no file, no
    temporary). Either way no worker outlives the run."""
    out = tmp_path / "out.mcap"
    p = _start("fuse", str(long_run), "-o", str(out), "--jobs", "3", start_new_session=True)
    seen = _wait_for_frames(p, 5)
    workers = _children(p.pid)
    assert len(workers) == 2  # (--jobs 3: the main process computes pieces too)
    os.killpg(p.pid, signal.SIGINT)
    if second:
        p.send_signal(signal.SIGTERM)
    stdout, rest = p.communicate(timeout=240)
    stderr = "".join(seen) + rest
    assert p.returncode == 130, stderr
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    deadline = time.monotonic() + 10
    while not all(_gone(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert all(_gone(w) for w in workers)
    if second:
        assert last.startswith("scanfusion: interrupted: the output was abandoned"), stderr
        assert not out.exists() and not temporaries(tmp_path)
        return
    assert last.startswith("scanfusion: interrupted: ") and last.endswith("(SIGINT)"), stderr
    assert 5 <= _one_count(check_mcap(out)) < 60
    assert stdout.startswith("fused ") and ", 3 jobs)" in stdout.splitlines()[0]


# ------------------------------------------- the window in metrics, sweep and batch (14.4)
def _log_counts(path: Path, lo_ns: int, hi_ns: int) -> Counter[str]:
    """Messages per topic logged in [lo, hi), read with the mcap library itself."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return Counter(ch.topic for _, ch, m in make_reader(f).iter_messages()
                       if lo_ns <= m.log_time < hi_ns)


def test_metrics_window_takes_the_scans_logged_inside(tmp_path: Path, timed: Path) -> None:
    """metrics --start 1.2 --end 1.5 of a whole fused run counts, per scan topic, exactly the
    scans the file logs in [1.2 s, 1.5 s) from its first message (/tf_static at 0 s): the
    frames at 1.2, 1.3 and 1.4 s; a start 1 ns later drops the first of them."""
    from scanfusion_cli.evaluate.metrics import evaluate

    fused = tmp_path / "all.mcap"
    fuse(timed, fused, algorithms=("heuristic",))
    full = evaluate(fused)
    rows = evaluate(fused, start_s=1.2, end_s=1.5).rows
    expect = _log_counts(fused, STAMP0 + 1200 * MS, STAMP0 + 1500 * MS)
    got = Counter(r["topic"] for r in rows)
    assert got == {t: expect[t] for t in got} and set(got) == {r["topic"] for r in full.rows}
    slam = sorted(r["t_s"] for r in rows if r["topic"] == SLAM)
    assert slam == pytest.approx([1.2, 1.3, 1.4], abs=1e-9)
    later = evaluate(fused, start_s=1.200000001, end_s=1.5).rows
    assert sorted(r["t_s"] for r in later if r["topic"] == SLAM) == pytest.approx([1.3, 1.4])
    r = _cli("metrics", str(fused), "--start", "1.5", "--end", "1.2")
    assert r.exit_code == 1 and r.stderr.strip().splitlines() == [
        "scanfusion: error: --end 1.2 s must be after --start 1.5 s"], r.stderr
    r = _cli("metrics", str(fused), "--start", "1.2", "--end", "1.5")
    assert r.exit_code == 0, r.stderr
    slam_line = next(line for line in r.stdout.splitlines() if line.startswith(SLAM))
    assert slam_line.split()[1] == "3", slam_line  # the totals: 3 scans of the topic


def test_batch_and_sweep_fuse_the_window_and_key_their_results_by_it(
        tmp_path: Path, timed: Path) -> None:
    """batch/sweep --end 1.5: every task fuses the frames before 1.5 s (5 of the 10); the
    window is part of what made a result, so another --end recomputes, the same one reuses."""
    from scanfusion_cli.campaign.batch import batch
    from scanfusion_cli.campaign.executors import SerialExecutor
    from scanfusion_cli.campaign.sweep import sweep

    out = tmp_path / "b"
    res = batch([timed], out,
                TaskOptions(algorithms=("heuristic",), executor=SerialExecutor(), end_s=1.5))
    assert res.ok == 1 and res.rows[0]["frames"] == 5
    again = batch([timed], out,
                  TaskOptions(algorithms=("heuristic",), executor=SerialExecutor(), end_s=1.5))
    assert (again.computed, again.reused) == (0, 1)
    other = batch([timed], out,
                  TaskOptions(algorithms=("heuristic",), executor=SerialExecutor(), start_s=1.25,
                              end_s=1.5))
    assert other.computed == 1 and other.rows[0]["frames"] == 2  # 1.3 and 1.4 s
    sw = sweep(timed, {"dF": [0.2, 0.3]}, tmp_path / "s",
               TaskOptions(algorithms=("heuristic",), executor=SerialExecutor(), start_s=1.0,
                           end_s=1.3),
               plot=False)
    import pandas as pd

    table = pd.read_csv(sw.table)
    assert set(table["frames"]) == {3}  # 1.0, 1.1 and 1.2 s
    r = _cli("batch", str(timed), "-o", str(tmp_path / "c"), "--start", "nan")
    assert r.exit_code == 1 and "--start must be a finite number of seconds >= 0" in r.stderr
    assert not (tmp_path / "c").exists()


def test_metrics_of_a_window_without_a_scan_is_one_line_and_writes_nothing(
        tmp_path: Path, timed: Path) -> None:
    """Issue 24.9: [0.5 s, 1.0 s) holds no scan of the fused run (the first frame is logged
    at 1.0 s, the end is exclusive): one line, exit 1, neither the table nor the figure
    written (before: `ValueError: max()` and a 1-byte table; with --plot a line blaming an
    `extract` output). One nanosecond more holds the 1.0 s frame."""
    fused = tmp_path / "all.mcap"
    fuse(timed, fused, algorithms=("heuristic",))
    line = (f"scanfusion: error: {fused}: no scan is logged from 0.5 s to 1 s (--start/--end, "
            f"seconds from the file's first message; it spans 1.930 s): nothing to evaluate; "
            f"widen the window")
    for extra in (["-o", str(tmp_path / "t.csv")], ["--plot", str(tmp_path / "p.png")],
                  ["-o", str(tmp_path / "t.csv"), "--plot", str(tmp_path / "p.svg")]):
        r = _cli("metrics", str(fused), "--start", "0.5", "--end", "1.0", *extra)
        assert r.exit_code == 1 and r.stderr.strip().splitlines() == [line], r.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["all.mcap"]
    r = _cli("metrics", str(fused), "--start", "0.5", "--end", "1.000000001", "-o",
             str(tmp_path / "t.csv"))
    assert r.exit_code == 0, r.stderr
    slam_line = next(x for x in r.stdout.splitlines() if x.startswith(SLAM))
    assert slam_line.split()[1] == "1"
