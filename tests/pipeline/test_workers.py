"""`--jobs N`: the output of any number of processes is byte for byte the output of one.

- Real worker processes (segments' thresholds lowered so that small bags are cut in pieces):
  every input format x every output format with /tf, /tf_static, /odom, `--jobs 1, 2, 3`; the
  samples; a slow radar, pairing by log time; a radar mount published once on /tf (a piece
  needs the tf history from the bag's start); a damaged cloud with and without --keep-going
  and a bag cut short (the serial run says it); a worker killed mid-run; an interrupt; every
  output `cmp`-equal to jobs=1.
- The workers: one thread each (numpy's BLAS capped), they ignore SIGINT, `--jobs 0` is one
  error line; what the main process holds does not grow with the bag.
"""

from __future__ import annotations

import filecmp
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from scanfusion_cli.campaign.tasks import TaskOptions
from scanfusion_cli.cli import main
from scanfusion_cli.config import load_config
from scanfusion_cli.io import ros2_store
from scanfusion_cli.pipeline import extract, fuse, segments, workers
from scanfusion_cli.pipeline.loop import LidarSlot
from tests.helpers.bagfactory import STAMP0, make_cloud, make_scan, synthetic_run, write_bag

SAMPLES = Path(__file__).resolve().parents[2] / "data_samples"
MS = 1_000_000
T = ros2_store().types


@pytest.fixture
def small_bags_use_workers(monkeypatch: pytest.MonkeyPatch) -> None:
    small_pieces(monkeypatch)


def small_pieces(monkeypatch: pytest.MonkeyPatch, frames: int = 6) -> None:
    """Bags of a few frames cut in pieces of about ``frames`` (a real run: 150)."""
    monkeypatch.setattr(segments, "MIN_FRAMES_PER_WORKER", 1)
    monkeypatch.setattr(segments, "MIN_PIECE_FRAMES", 2)
    monkeypatch.setattr(segments, "PIECE_FRAMES", frames)


def _same(a: Path, b: Path) -> None:
    if a.is_dir():  # a rosbag2 folder: every file
        names = sorted(p.name for p in a.iterdir())
        assert names == sorted(p.name for p in b.iterdir())
        for n in names:
            _same(a / n, b / n)
        return
    assert a.stat().st_size > 0
    assert filecmp.cmp(a, b, shallow=False), f"{a} and {b} differ"


def _both(src: Path, tmp: Path, fn: Any = fuse, jobs: tuple[int, ...] = (2,), ext: str = ".mcap",
          parallel: bool = True, **kw: Any) -> tuple[Any, Any]:
    """Run with jobs=1 and each of ``jobs`` (the output under one name, in a folder per run:
    a .db3 and a rosbag2 folder hold their own name); assert the outputs are identical and
    (with ``parallel``) that the runs were parallel; return the results of 1 and the last."""
    def out(n: int) -> Path:
        (tmp / f"j{n}").mkdir(exist_ok=True)
        return tmp / f"j{n}" / f"out{ext}"

    r1 = fn(src, out(1), jobs=1, **kw)
    assert r1.timing.jobs == 1
    rn = r1
    for n in jobs:
        rn = fn(src, out(n), jobs=n, **kw)
        if parallel:
            assert rn.timing.jobs == n, rn.timing
        _same(out(1), out(n))
        # the same warnings, notes and last line
        assert r1.report()[1] == [x.replace(f"/j{n}/", "/j1/") for x in rn.report()[1]]
        assert (r1.scans.frames, _paired(r1), r1.damage, r1.share_table(), r1.mount,
                r1.radars, r1.pairing) == \
            (rn.scans.frames, _paired(rn), rn.damage, rn.share_table(), rn.mount, rn.radars,
             rn.pairing)
    return r1, rn


def _paired(res: Any) -> tuple[int, int] | None:
    """(paired, unpaired) of a `fuse` result; None for `extract` (no pairing)."""
    return None if res.pairing is None else (res.pairing.paired, res.pairing.unpaired)


def _tf(stamp: int, static: bool) -> Any:
    h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="odom" if not static else
        "base_link")
    tr = T["geometry_msgs/msg/TransformStamped"](
        header=h, child_frame_id="velodyne" if static else "base_link",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=0.1 * (stamp % 7), y=0.0, z=0.4),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    return T["tf2_msgs/msg/TFMessage"](transforms=[tr])


def _mount_tf(stamp: int) -> Any:
    """base_link -> mpr: 0.35 m ahead, 0.1 m left, turned 20 deg."""
    import math

    h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="base_link")
    yaw = math.radians(20.0)
    tr = T["geometry_msgs/msg/TransformStamped"](
        header=h, child_frame_id="mpr",
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=0.35, y=0.1, z=0.2),
            rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                       w=math.cos(yaw / 2))))
    return T["tf2_msgs/msg/TFMessage"](transforms=[tr])


def _odom(stamp: int) -> Any:
    h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="odom")
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=stamp * 1e-10 % 5, y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                           angular=T["geometry_msgs/msg/Vector3"](x=0, y=0,
                                                                                  z=0)),
        covariance=np.zeros(36))
    return T["nav_msgs/msg/Odometry"](header=h, child_frame_id="base_link", pose=pose,
                                      twist=twist)


def run_with_poses(frames: int, *, radar_every: int = 1, radar_delay_ns: int = 30 * MS,
                   seed: int = 3, bad: frozenset[int] = frozenset(),
                   mount_once: bool = False) -> Iterator[Any]:
    """Clouds at 10 Hz (those in ``bad`` with truncated data), a radar scan every
    ``radar_every``-th frame ``radar_delay_ns`` later, /tf and /odom at 50 Hz, /tf_static
    first. ``mount_once``: the radar's frame ('mpr') hangs off base_link by one /tf message
    before the first cloud (a driver publishing its mount once, on /tf)."""
    rng = np.random.default_rng(seed)
    yield "/tf_static", STAMP0 - MS, _tf(STAMP0 - MS, True)
    if mount_once:
        yield "/tf", STAMP0 - MS // 2, _mount_tf(STAMP0 - MS // 2)
    for i in range(frames):
        t = STAMP0 + i * 100 * MS
        msg, _ = make_cloud(400, rng, stamp_ns=t)
        if i in bad:
            msg.data = msg.data[:700]
        yield "/velodyne_points", t, msg
        for k in range(5):
            tk = t + k * 20 * MS + 5 * MS
            yield "/tf", tk, _tf(tk, False)
            yield "/odom", tk + MS, _odom(tk + MS)
        if i % radar_every == 0:
            tr = t + radar_delay_ns
            yield "/mpr_scan", tr, make_scan(200, rng, stamp_ns=tr)


# ------------------------------------------------------------------ real worker processes
_IN = {"bag": "in.bag", "rosbag2-sqlite3": "in_sqlite", "rosbag2-mcap": "in_mcap",
       "db3": "in.db3", "mcap": "in.mcap", "mcap-ros1": "in_ros1.mcap"}
_OUT = {"mcap": ".mcap", "bag": ".bag", "db3": ".db3", "rosbag2": ""}


@pytest.fixture(scope="module")
def poses_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same 36-frame run (a radar every 2nd frame) in every input format."""
    from tests.helpers.bagfactory import FORMATS

    d = tmp_path_factory.mktemp("formats")
    return {fmt: write_bag(d / _IN[fmt], fmt, run_with_poses(36, radar_every=2))
            for fmt in FORMATS}


@pytest.mark.parametrize("out", list(_OUT))
@pytest.mark.parametrize("fmt", list(_IN))
def test_every_format_jobs_1_2_3_byte_identical(tmp_path: Path, poses_bags: dict[str, Path],
                                               fmt: str, out: str,
                                               small_bags_use_workers: None) -> None:
    """Every input format x every output format, /tf, /tf_static and /odom in the bag: the
    output of --jobs 2 and 3 (6 pieces) is the file of --jobs 1, and so is the summary."""
    r1, _ = _both(poses_bags[fmt], tmp_path, jobs=(2, 3), ext=_OUT[out])
    assert r1.scans.frames == 36 and r1.pairing.paired > 20 and r1.pairing.unpaired == 0


@pytest.mark.parametrize("sample", ["corridor.bag", "fog_room.mcap", "fog_static.mcap"])
def test_samples_jobs_2_equal_jobs_1(tmp_path: Path, sample: str,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    small_pieces(monkeypatch, frames=3)
    r1, _ = _both(SAMPLES / sample, tmp_path, force=True)
    assert r1.scans.frames > 0 and r1.pairing.paired > 0


def test_extract_jobs_2_equals_jobs_1(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    small_pieces(monkeypatch, frames=3)
    _both(SAMPLES / "corridor.bag", tmp_path, fn=extract, jobs=(2, 3))


def test_the_cloud_and_radar_copied_too_jobs_2_equal_jobs_1(
        tmp_path: Path, small_bags_use_workers: None) -> None:
    """--passthrough of the LiDAR and radar topics (issue 21.2) and the metrics channel:
    written in the serial run's order by workers too."""
    r1, _ = _both(SAMPLES / "fog_room.mcap", tmp_path,
                  passthrough=("/velodyne_points", "/mpr_scan", "/tf_static"))
    assert r1.scans.frames == 20


@pytest.mark.parametrize("fmt", ["rosbag2-sqlite3", "mcap"])
def test_poses_slow_radar_and_log_time_pairing(tmp_path: Path, fmt: str,
                                               small_bags_use_workers: None) -> None:
    """/tf, /tf_static, /odom at 50 Hz; a radar every 15th frame (most frames unpaired, some
    waiting the full DECIDE_LAG_S, across the pieces' boundaries), and the same paired by log
    time."""
    bag = write_bag(tmp_path / "in", fmt, run_with_poses(40, radar_every=15))
    r1, _ = _both(bag, tmp_path, jobs=(2, 3))
    assert r1.pairing.unpaired > 0 and r1.pairing.paired > 0 and r1.scans.frames == 40
    (tmp_path / "log").mkdir()
    _both(bag, tmp_path / "log", config=load_config(overrides={"sync_clock": "log",
                                                               "sync_tolerance": 0.35}))


def test_a_mount_published_once_needs_the_history(tmp_path: Path,
                                                  small_bags_use_workers: None) -> None:
    """The radar's mount is one /tf message before the first cloud (kept by the serial run's
    tf buffer for the whole bag): a piece that starts later has not read it, notices the
    lookup it cannot answer, and runs again with the tf history from the bag's start."""
    bag = write_bag(tmp_path / "in.mcap", "mcap", run_with_poses(40, mount_once=True))
    r1, _ = _both(bag, tmp_path, jobs=(2, 3))
    assert r1.radars[0].mount == "tf" and r1.mount.from_tf
    assert r1.pairing.paired == 40


@pytest.mark.parametrize("keep_going", [False, True], ids=["stops", "keep-going"])
def test_damaged_clouds(tmp_path: Path, keep_going: bool, small_bags_use_workers: None
                        ) -> None:
    """Clouds 25 and 26 truncated (in a later piece): the run stops before 25 (partial), or
    skips both; the serial run says so, the same with jobs."""
    bag = write_bag(tmp_path / "bad.mcap", "mcap",
                    run_with_poses(36, bad=frozenset({25, 26})))
    r1, _ = _both(bag, tmp_path, jobs=(2, 3), parallel=False, keep_going=keep_going)
    if keep_going:
        assert r1.scans.frames == 34 and r1.damage.skipped == 2 and r1.damage.partial is None
    else:
        assert r1.scans.frames == 25 and "truncated message" in (r1.damage.partial or "")


def test_a_bag_cut_short(tmp_path: Path, small_bags_use_workers: None) -> None:
    src = write_bag(tmp_path / "in.mcap", "mcap", run_with_poses(30))
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    r1, _ = _both(cut, tmp_path, parallel=False)
    assert r1.damage.partial is not None and 0 < r1.scans.frames < 30


def test_a_worker_killed_mid_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                 small_bags_use_workers: None) -> None:
    """A worker killed (SIGKILL) as it takes its second piece: the main process computes
    that piece itself; the output is the serial run's."""
    bag = write_bag(tmp_path / "in.mcap", "mcap", run_with_poses(36, radar_every=2))
    real = workers.PiecePool.send
    sent = {"n": 0}

    def send(self: Any, piece: Any) -> None:
        real(self, piece)
        sent["n"] += 1
        if sent["n"] == 2:
            w = next(w for w in self.workers if piece in w.pieces)
            os.kill(w.proc.pid, signal.SIGKILL)

    monkeypatch.setattr(workers.PiecePool, "send", send)
    _both(bag, tmp_path, jobs=(3,))
    assert sent["n"] >= 2


def test_an_interrupt_leaves_whole_frames(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          small_bags_use_workers: None) -> None:
    """SIGINT while the pieces run: the output is a valid file of the frames of the pieces
    written so far, each with all its scans, and says it was interrupted."""
    from scanfusion_cli.io import open_bag

    bag = write_bag(tmp_path / "in.mcap", "mcap", run_with_poses(60))
    real = segments.Merger.write_ready

    def write_ready(self: Any) -> None:
        real(self)
        if self.next >= 2:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(segments.Merger, "write_ready", write_ready)
    r = fuse(bag, tmp_path / "o.mcap", jobs=2)
    assert r.damage.interrupted and r.damage.signal == signal.SIGINT
    assert 0 < r.scans.frames < 60
    with open_bag(tmp_path / "o.mcap") as out:
        counts = {t.name: t.count for t in out.info.topics}
    from scanfusion_cli.contract import LIDAR_SCAN_TOPICS

    for topic in LIDAR_SCAN_TOPICS.values():
        assert counts[topic] == r.scans.frames
    fused = [t for t in counts if "/fused_scan_" in t]
    assert len(fused) >= 3 and all(counts[t] == r.pairing.paired for t in fused)
    assert r.pairing.paired + r.pairing.unpaired == r.scans.frames


def test_workers_run_one_thread_each_and_ignore_sigint(tmp_path: Path) -> None:
    """After a piece of real work, each worker process has one thread (numpy's OpenBLAS
    would start one per core without the THREAD_ENV caps) and survives a SIGINT."""
    from scanfusion_cli.io import open_bag
    from scanfusion_cli.pipeline.options import RunOptions
    from scanfusion_cli.pipeline.runner import plan_run

    bag_path = write_bag(tmp_path / "in.mcap", "mcap", run_with_poses(20))
    opts = RunOptions(algorithms=("heuristic",), jobs=3)
    with open_bag(bag_path) as bag:
        plan = plan_run(bag_path, tmp_path / "o.mcap", opts, bag)
    with workers.PiecePool(plan, 2) as pool:
        pieces = [segments.Piece(0, None, STAMP0 + 1_000 * MS),
                  segments.Piece(1, STAMP0 + 1_000 * MS, None)]

        def batch() -> None:
            for p in pieces:
                pool.send(p)
            got: list[Any] = []
            while len(got) < 2:
                got += pool.wait()
            assert not pool.lost
            assert sorted(r.index for r in got) == [0, 1]
            assert sum(isinstance(s, LidarSlot) for r in got for _, s in r.records) \
                == 20  # each frame in one piece only

        batch()
        for w in pool.workers:
            assert os.getsid(w.proc.pid) != os.getsid(0)  # no terminal signal reaches it
            os.kill(w.proc.pid, signal.SIGINT)
        batch()
        for w in pool.workers:
            assert w.proc.poll() is None
            assert len(os.listdir(f"/proc/{w.proc.pid}/task")) == 1
    assert all(w.proc.poll() is not None for w in pool.workers)  # reaped
    assert not pool.spool.exists()


def test_fresh_interpreters_where_this_process_runs_threads(
        tmp_path: Path, poses_bags: dict[str, Path], small_bags_use_workers: None) -> None:
    """With a second thread running here a fork is not safe: the workers are fresh
    interpreters (their threads capped), and the output is the same."""
    import threading

    before = threading.active_count()
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        assert not workers._can_fork()
        _both(poses_bags["bag"], tmp_path, jobs=(3,))
    finally:
        stop.set()
        t.join()
    assert workers._can_fork() == (before == 1)  # (other tests may leave threads behind)


def test_thread_caps_are_what_keeps_numpy_single_threaded() -> None:
    """The check above can fail: without the caps numpy starts more threads here."""
    import subprocess
    import sys

    probe = "import numpy, os; print(len(os.listdir('/proc/self/task')))"
    env = {k: v for k, v in os.environ.items() if k not in workers.THREAD_ENV}
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: OpenBLAS starts no thread either way")
    free = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                          text=True, check=True)
    capped = subprocess.run([sys.executable, "-c", probe], env=workers._worker_env(),
                            capture_output=True, text=True, check=True)
    assert int(free.stdout) > 1 and int(capped.stdout) == 1


@pytest.mark.parametrize("jobs", ["0", "-2"])
def test_jobs_below_one_is_one_error_line(tmp_path: Path, jobs: str) -> None:
    r = CliRunner().invoke(main, ["fuse", str(SAMPLES / "fog_static.mcap"), "-o",
                                  str(tmp_path / "o.mcap"), "--jobs", jobs])
    assert r.exit_code == 1
    assert r.stderr.splitlines() == [f"scanfusion: error: --jobs must be at least 1 (worker "
                                     f"processes), got {jobs}"]
    assert not (tmp_path / "o.mcap").exists()


def test_sweep_tasks_fuse_in_their_own_process(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch,
                                               small_bags_use_workers: None) -> None:
    """`sweep` runs a pool of its own: its fuse calls start no workers."""
    from scanfusion_cli.campaign import sweep
    from scanfusion_cli.campaign.executors import SerialExecutor

    def refuse(*a: Any, **kw: Any) -> None:
        raise AssertionError("a sweep task started frame workers")

    monkeypatch.setattr(workers.PiecePool, "__init__", refuse)
    bag = write_bag(tmp_path / "in.mcap", "mcap", synthetic_run(20, 300))
    res = sweep.sweep(bag, {"planar_points": [50, 80]}, tmp_path / "sw",
                      TaskOptions(algorithms=("model",), executor=SerialExecutor()), plot=False)
    assert res.computed == 2 and res.failed == 0


def test_what_the_main_process_holds_does_not_grow_with_the_bag(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, small_bags_use_workers: None) -> None:
    """Memory flat in the bag's length: the pieces the merge holds (at most
    WINDOW_PER_PROCESS per process beyond the first not merged) and their slots (a piece: at
    most 6 frames of 14 slots: 4
    LiDAR scans in one, the radar scan, 10 /tf and /odom, the fused scans, the unpaired)
    stay under the same bound for 72 and for 216 frames, both longer than that window."""
    peaks: list[tuple[int, int]] = []
    real = segments.Merger.write_ready

    def write_ready(self: Any) -> None:
        held = len(self.buffer) + sum(len(r.records) for r in self.got.values())
        peaks[-1] = (max(peaks[-1][0], held), max(peaks[-1][1], len(self.got)))
        real(self)

    monkeypatch.setattr(segments.Merger, "write_ready", write_ready)
    for frames in (72, 216):
        peaks.append((0, 0))
        bag = write_bag(tmp_path / f"{frames}.mcap", "mcap", run_with_poses(frames))
        res = fuse(bag, tmp_path / f"{frames}.out.mcap", jobs=3, algorithms=("heuristic",))
        assert res.scans.frames == frames and res.timing.jobs == 3
    window = segments.WINDOW_PER_PROCESS * 3  # pieces, whatever the bag's length
    bound = window * 6 * 14  # slots (216 frames: 3024)
    (short, short_pieces), (long, long_pieces) = peaks
    assert max(short_pieces, long_pieces) <= window and max(short, long) <= bound, peaks


@pytest.mark.parametrize("name", ["nebula_vlp16_velodynescan_ros2/1673400471837873222",
                                  "einride_vlp16_recording_1000pkts.bin"],
                         ids=["VelodyneScan packets", "raw packet file"])
def test_real_recordings_jobs_2_equal_jobs_1(tmp_path: Path, realdata: Path, name: str,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Real VLP-16 data: raw VelodyneScan packets decoded in the workers (a rosbag2 folder:
    in pieces), and a packet capture's clouds (no time index: the serial run)."""
    small_pieces(monkeypatch, frames=2)
    r1, _ = _both(realdata / name, tmp_path, fn=extract, parallel=name.endswith("222"))
    assert r1.scans.frames >= 4 and r1.scans.points_sum > 10_000 * r1.scans.frames

@pytest.mark.parametrize("out_name", ["o.mcap", "o.bag"])
def test_a_stamp_the_output_cannot_hold_is_the_same_one_line(tmp_path: Path, out_name: str,
                                                             small_bags_use_workers: None
                                                             ) -> None:
    """Clouds stamped 0 and logged in 2040 (their scans' header stamps overflow ROS's int32
    seconds), serialised in the workers: the writer's own StampError, as with one job."""
    from scanfusion_cli.io.outputs import temporaries
    from scanfusion_cli.io.writer import StampError

    rng = np.random.default_rng(1)
    y2040 = 2_208_988_800 * 1_000_000_000
    msgs = []
    for i in range(4):
        t = y2040 + i * 100 * MS
        msgs.append(("/velodyne_points", t, make_cloud(300, rng, stamp_ns=0)[0]))
        msgs.append(("/mpr_scan", t + 30 * MS, make_scan(200, rng, stamp_ns=(i * 100 + 30) * MS)))
    bag = write_bag(tmp_path / "in.mcap", "mcap", msgs)
    errors = []
    for jobs in (1, 2):
        with pytest.raises(StampError) as ei:
            fuse(bag, tmp_path / out_name, jobs=jobs, algorithms=("heuristic",))
        errors.append(str(ei.value))
        assert not (tmp_path / out_name).exists() and temporaries(tmp_path) == []
    assert errors[0] == errors[1] and "2038-01-19" in errors[0], errors
