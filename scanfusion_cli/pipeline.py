"""The main job: stream a bag's frames through read -> pair -> extract -> fuse -> write.

:func:`fuse` is the library call behind `scanfusion fuse`; :func:`extract` behind
`scanfusion extract` (the LiDAR half only, no radar needed). Both return a result object and
print nothing. Memory is constant in the bag's length: only the frames waiting for their radar
partner (at most ``sync_tolerance`` plus :data:`DECIDE_LAG_S` of LiDAR time) are held.

Steps per message, in log-time order:

1. a LiDAR message (PointCloud2, or VelodyneScan packets decoded) -> Cloud -> the four virtual
   scans (written at once, stamped with the cloud's header stamp);
2. a radar LaserScan -> Scan -> /mpr_scan_fixed (written at the radar's stamp), kept for pairing;
3. a LiDAR frame is paired, once no closer radar scan can still arrive, with the radar scan
   nearest in time within ``sync_tolerance``, by header stamps or, with ``sync_clock=log``, by
   the times the bag logged them (sensors stamping with different clocks; the result's
   ``clock_skew_s`` shows when that is so); each strategy then fuses its three LiDAR scans
   with it; frames with no partner are counted, their LiDAR scans written, no fused scan;
4. /tf, /tf_static and /odom pass through, so the output alone can be mapped and evaluated.

A damaged bag (a read error in the middle, a message that cannot be decoded or processed)
stops the stream: the output is completed with everything before the damage and the result says
where it stopped (``partial``). With ``keep_going`` undecodable messages and damaged chunks are
skipped and counted instead (``skipped``; the result is partial too, since they are missing).

Interrupts (``handle_signals``, on by default in the main thread): the first SIGINT (Ctrl-C) or
SIGTERM makes the loop stop after the message in hand; the frames still waiting for their radar
partner are fused with what has been read, and the output is completed: a valid file holding
every frame read so far, each with all its scans (``interrupted``). A second signal, or a
KeyboardInterrupt raised some other way, abandons the output: no file is left, neither under its
name nor as a temporary. An error writing the output (disk full) likewise leaves no file.
"""

from __future__ import annotations

import bisect
import json
import math
import signal
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from scanfusion_cli import __version__
from scanfusion_cli.config import (
    FUSED_KINDS,
    LIDAR_SCAN_TOPICS,
    METADATA_NAME,
    RADAR_FIXED_TOPIC,
    Config,
    fused_topic,
)
from scanfusion_cli.errors import ScanfusionError
from scanfusion_cli.io import (
    ReaderError,
    TopicError,
    WriterError,
    cloud_from_msg,
    decode_scan_msg,
    open_bag,
    open_writer,
    ros2_store,
    scan_from_msg,
    scan_to_msg,
)
from scanfusion_cli.io.messages import stamp_ns as header_stamp_ns
from scanfusion_cli.io.typestore import to_ros2
from scanfusion_cli.poses import TfCollector
from scanfusion_cli.types import Scan, Source

PASSTHROUGH_TYPES = ("tf2_msgs/msg/TFMessage", "nav_msgs/msg/Odometry")
#: LiDAR time a frame waits beyond sync_tolerance for a late-logged radar scan.
DECIDE_LAG_S = 1.0

Progress = Callable[[int, int], None]


class PipelineError(ScanfusionError):
    """The pipeline cannot run on this input (e.g. no radar topic for `fuse`)."""


@dataclass
class ShareStats:
    """Running sums of the source codes of one fused topic."""

    frames: int = 0
    a_radar_sum: float = 0.0
    lidar: int = 0
    radar: int = 0
    fused: int = 0
    none: int = 0

    def add(self, codes: np.ndarray) -> None:
        counts = np.bincount(codes.astype(np.int64), minlength=4)
        n_l, n_r = int(counts[Source.LIDAR]), int(counts[Source.RADAR])
        n_f = int(counts[Source.FUSED])
        self.frames += 1
        self.lidar += n_l
        self.radar += n_r
        self.fused += n_f
        self.none += int(counts[Source.NONE])
        valid = n_l + n_r + n_f
        self.a_radar_sum += n_r / valid if valid else 0.0

    def summary(self) -> dict[str, float]:
        valid = self.lidar + self.radar + self.fused
        return {
            "frames": self.frames,
            "mean_a_radar": self.a_radar_sum / self.frames if self.frames else 0.0,
            "share_lidar": self.lidar / valid if valid else 0.0,
            "share_radar": self.radar / valid if valid else 0.0,
            "share_fused": self.fused / valid if valid else 0.0,
        }


@dataclass
class RunResult:
    """What a `fuse` or `extract` run did. ``partial`` / ``interrupted`` say if it stopped early."""

    input: str
    output: str
    lidar_topic: str
    radar_topic: str | None
    algorithms: tuple[str, ...]
    frames: int = 0
    paired: int = 0
    unpaired: int = 0
    radar_scans: int = 0
    skipped: int = 0  # messages and chunks left out (keep_going)
    skipped_chunks: int = 0  # of which damaged chunks (their messages are not counted)
    skipped_first: str | None = None
    notes: list[str] = field(default_factory=list)  # damage that lost nothing, e.g. an index
    empty_frames: int = 0
    warnings: int = 0
    warning_first: str | None = None
    points_sum: int = 0
    beams_sum: dict[str, int] = field(default_factory=dict)
    lines_sum: dict[str, int] = field(default_factory=dict)
    max_pair_dt_s: float = 0.0
    mean_pair_dt_s: float = 0.0
    shares: dict[str, dict[str, ShareStats]] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0
    messages_written: int = 0
    partial: str | None = None
    interrupted: bool = False
    sync_clock: str = "header"  # what frames were paired by (SyncParams.sync_clock)
    sync_tolerance_s: float = 0.0
    #: median (header stamp - log time) of the radar scans minus that of the LiDAR frames, s
    #: (the first CLOCK_SAMPLES of each); None without both
    clock_skew_s: float | None = None
    radar_period_s: float | None = None  # median interval of those radar scans' log times
    lidar_frame: str | None = None  # frame_id of the first LiDAR frame
    radar_frame: str | None = None  # and of the first radar scan
    radar_offset_deg: float = 0.0  # the yaw applied to the radar (MPR_Version + Rotation_cal.)
    rotation_calibration_deg: float = 0.0  # of which Rotation_calibration
    #: the radar frame's pose in the LiDAR frame from /tf_static (x, y m, yaw rad), when the
    #: bag links the two frames and they differ
    radar_mount: tuple[float, float, float] | None = None

    @property
    def mount_yaw_mismatch_deg(self) -> float | None:
        """/tf_static's yaw of the radar in the LiDAR frame minus the yaw applied to it
        (degrees, in (-180, 180]), when /tf_static links them; None otherwise."""
        if self.radar_mount is None:
            return None
        d = (math.degrees(self.radar_mount[2]) - self.radar_offset_deg) % 360.0
        return d - 360.0 if d > 180.0 else d

    @property
    def mount_disagrees(self) -> bool:
        """/tf_static turns the radar by more than MOUNT_YAW_TOL_DEG from the yaw applied."""
        d = self.mount_yaw_mismatch_deg
        return d is not None and abs(d) > MOUNT_YAW_TOL_DEG

    @property
    def clocks_disagree(self) -> bool:
        """Paired by header stamps, and those of the radar are further off the LiDAR's than
        ``sync_tolerance`` for messages logged together, more than a radar's latency explains
        (a scan stamped when its turn starts and logged when it ends is up to a period early):
        the sensors may stamp with different clocks (then ``sync_clock=log`` pairs them)."""
        if self.sync_clock != "header" or self.clock_skew_s is None:
            return False
        skew, tol = self.clock_skew_s, self.sync_tolerance_s
        if abs(skew) <= tol:
            return False
        return not -((self.radar_period_s or 0.0) + tol) <= skew < 0.0

    @property
    def complete(self) -> bool:
        """True when every message of the input made it into the output."""
        return self.partial is None and not self.interrupted and not self.skipped

    def share_table(self) -> list[dict[str, Any]]:
        """Rows (strategy, kind, frames, mean_a_radar, share_lidar, share_radar, share_fused)."""
        rows = []
        for strat, kinds in self.shares.items():
            for kind, st in kinds.items():
                rows.append({"strategy": strat, "kind": kind, **st.summary()})
        return rows


#: deg: a radar yaw from /tf_static further than this from the one applied is reported.
MOUNT_YAW_TOL_DEG = 1.0

#: Messages of each sensor whose (header stamp - log time) is kept for RunResult.clock_skew_s.
CLOCK_SAMPLES = 256


class _ClockCheck:
    """(header stamp - log time) of the first CLOCK_SAMPLES LiDAR frames and radar scans."""

    def __init__(self) -> None:
        self.lidar: list[int] = []
        self.radar: list[int] = []
        self.radar_log: list[int] = []

    def add_lidar(self, stamp_ns: int, log_ns: int) -> None:
        if len(self.lidar) < CLOCK_SAMPLES:
            self.lidar.append(stamp_ns - log_ns)

    def add_radar(self, stamp_ns: int, log_ns: int) -> None:
        if len(self.radar) < CLOCK_SAMPLES:
            self.radar.append(stamp_ns - log_ns)
            self.radar_log.append(log_ns)

    def skew_s(self) -> float | None:
        if not self.lidar or not self.radar:
            return None
        return float(np.median(self.radar) - np.median(self.lidar)) * 1e-9

    def radar_period_s(self) -> float | None:
        if len(self.radar_log) < 2:
            return None
        return float(np.median(np.diff(np.sort(self.radar_log)))) * 1e-9


class _Timer:
    def __init__(self, acc: dict[str, float]) -> None:
        self.acc = acc

    def add(self, stage: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.acc[stage] = self.acc.get(stage, 0.0) + (t1 - t0)
        return t1


@dataclass
class _Pending:
    stamp_ns: int
    scans: Any  # VirtualScans
    pair_ns: int | None = None  # the time it is paired by (sync_clock); None: stamp_ns

    @property
    def t(self) -> int:
        return self.stamp_ns if self.pair_ns is None else self.pair_ns


class Paired(NamedTuple):
    """A decided frame: its radar scan (None: none within the tolerance) and how far apart in
    pairing time they are (ns, 0 without a scan)."""

    item: _Pending
    scan: Scan | None
    dt_ns: int


class Pairer:
    """Pairs LiDAR frames with the radar scan nearest in time, streaming.

    The time is the frame's and the scan's pairing time: their header stamps, or their log
    times (``sync_clock``; ``pair_ns`` of :meth:`add_radar` and of the frame). A frame is decided
    once a radar scan at least ``tolerance`` after it has been seen (no closer one can follow in
    a time-ordered stream), or once the LiDAR has run ``tolerance + lag`` past it (the radar
    stopped or lags in the log), or at the end. Radar scans older than any frame still to come
    can be forgotten.
    """

    def __init__(self, tolerance_ns: int, lag_ns: int) -> None:
        self.tol = tolerance_ns
        self.lag = lag_ns
        self.radar_stamps: list[int] = []
        self.radar: list[Scan] = []
        self.pending: deque[_Pending] = deque()
        self.max_radar = -(2**62)
        self.max_lidar = -(2**62)

    def add_radar(self, scan: Scan, pair_ns: int | None = None) -> None:
        t = scan.stamp_ns if pair_ns is None else pair_ns
        i = bisect.bisect_right(self.radar_stamps, t)
        self.radar_stamps.insert(i, t)
        self.radar.insert(i, scan)
        self.max_radar = max(self.max_radar, t)

    def add_lidar(self, item: _Pending) -> None:
        self.pending.append(item)
        self.max_lidar = max(self.max_lidar, item.t)

    def _nearest(self, t: int) -> tuple[Scan | None, int]:
        i = bisect.bisect_left(self.radar_stamps, t)
        best: Scan | None = None
        best_dt = self.tol + 1
        for j in (i - 1, i):
            if 0 <= j < len(self.radar):
                dt = abs(self.radar_stamps[j] - t)
                if dt < best_dt:
                    best, best_dt = self.radar[j], dt
        return best, (best_dt if best is not None else 0)

    def ready(self, final: bool = False) -> list[Paired]:
        out = []
        while self.pending:
            f = self.pending[0]
            decided = (final or self.max_radar >= f.t + self.tol
                       or self.max_lidar >= f.t + self.tol + self.lag)
            if not decided:
                break
            self.pending.popleft()
            out.append(Paired(f, *self._nearest(f.t)))
        self._prune()
        return out

    def _prune(self) -> None:
        if self.pending:
            horizon = min(p.t for p in self.pending) - self.tol
        else:
            horizon = self.max_lidar - self.tol
        # keep the newest scan before the horizon too: a later frame may still pair with it
        k = bisect.bisect_left(self.radar_stamps, horizon) - 1
        if k > 0:
            del self.radar_stamps[:k]
            del self.radar[:k]


class _StopRequest:
    """SIGINT / SIGTERM during a run: the first sets :attr:`signum` (the loop stops at the next
    message and completes the output), a second raises KeyboardInterrupt (the output is
    abandoned). Only in the main thread, and never for a signal that is ignored (a worker
    process of `sweep` ignores SIGINT: the parent handles it)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old = signal.getsignal(sig)
                    if old is signal.SIG_IGN or old is None:
                        continue
                    signal.signal(sig, self._handler)
                    self._old[sig] = old
                except (ValueError, OSError):  # pragma: no cover - not the main interpreter
                    pass
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


class _NoStop:
    signum: int | None = None

    def __enter__(self) -> _NoStop:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def _stamp(msg: Any, log_time_ns: int) -> int:
    """The header stamp (ns), or the log time for messages stamped 0."""
    hdr = getattr(msg, "header", None)
    if hdr is None:
        return log_time_ns
    t = header_stamp_ns(hdr)
    return t if t > 0 else log_time_ns


def _metadata(cfg: Config, input_path: Path, lidar_topic: str, radar_topic: str | None,
              algorithms: tuple[str, ...], namespace: str | None) -> dict[str, str]:
    return {
        "version": __version__,
        "input": input_path.name,
        "lidar_topic": lidar_topic,
        "radar_topic": radar_topic or "",
        "algorithms": ",".join(algorithms),
        "namespace": "" if namespace is None else namespace,
        "config": json.dumps(cfg.as_dict(), sort_keys=True),
    }


def _resolve_algorithms(cfg: Config, algorithms: tuple[str, ...] | None) -> tuple[str, ...]:
    from scanfusion_cli.config import ALGORITHMS

    algs = cfg.sync.algorithms if algorithms is None else algorithms
    for a in algs:
        if a not in ALGORITHMS:
            raise PipelineError(f"unknown algorithm '{a}': choose from {', '.join(ALGORITHMS)}")
    return tuple(algs)


def fuse(
    input_path: str | Path,
    output_path: str | Path,
    *,
    config: Config | None = None,
    algorithms: tuple[str, ...] | None = None,
    lidar_topic: str | None = None,
    radar_topic: str | None = None,
    namespace: str | None = None,
    fmt: str | None = None,
    force: bool = False,
    keep_going: bool = False,
    lidar_model: str | None = None,
    progress: Progress | None = None,
    handle_signals: bool = True,
) -> RunResult:
    """Fuse a bag: the four LiDAR scans, /mpr_scan_fixed and three fused scans per strategy.

    algorithms: strategies to run (default: ``config.sync.Fusion_Algorithm``). namespace: the
    prefix of the fused topics; default ``/<strategy>/``, or the plain names of the document
    when a single strategy runs. Raises ScanfusionError subclasses for bad input; a damaged
    bag or an interrupt ends the run early with a complete output (see the result's
    ``partial`` and ``interrupted``, and the module docstring; ``handle_signals=False`` leaves
    SIGINT/SIGTERM alone: a KeyboardInterrupt then abandons the output).
    """
    cfg = config or Config()
    algs = _resolve_algorithms(cfg, algorithms)
    if namespace is None and len(algs) == 1:
        namespace = ""
    return _run(Path(input_path), Path(output_path), cfg, algs, lidar_topic, radar_topic,
                namespace, fmt, force, keep_going, lidar_model, progress, need_radar=True,
                handle_signals=handle_signals)


def extract(
    input_path: str | Path,
    output_path: str | Path,
    *,
    config: Config | None = None,
    lidar_topic: str | None = None,
    fmt: str | None = None,
    force: bool = False,
    keep_going: bool = False,
    lidar_model: str | None = None,
    progress: Progress | None = None,
    handle_signals: bool = True,
) -> RunResult:
    """The LiDAR half only: the four virtual 2D scans of every cloud (no radar needed)."""
    return _run(Path(input_path), Path(output_path), config or Config(), (), lidar_topic, None,
                None, fmt, force, keep_going, lidar_model, progress, need_radar=False,
                handle_signals=handle_signals)


def _run(inp: Path, out: Path, cfg: Config, algs: tuple[str, ...], lidar_topic: str | None,
         radar_topic: str | None, namespace: str | None, fmt: str | None, force: bool,
         keep_going: bool, lidar_model: str | None, progress: Progress | None,
         need_radar: bool, handle_signals: bool = True) -> RunResult:
    from scanfusion_cli.extract import extract_scans
    from scanfusion_cli.extract.scans import ScanWarning
    from scanfusion_cli.fusion import STRATEGIES, fix_radar

    t_start = time.perf_counter()
    store = ros2_store()
    with open_bag(inp, lidar_model=lidar_model) as bag:
        lidar = bag.find_topic("lidar", lidar_topic)
        radar = None
        if need_radar:
            try:
                radar = bag.find_topic("radar", radar_topic)
            except TopicError as err:
                if radar_topic is None and "no radar topic" in str(err):
                    raise PipelineError(
                        f"{inp}: no radar topic (no sensor_msgs/LaserScan): nothing to fuse "
                        f"with; `scanfusion extract` makes the LiDAR scans without radar"
                    ) from err
                raise
        passthrough = [t.name for t in bag.info.topics if t.msgtype in PASSTHROUGH_TYPES]
        topics = [lidar.name] + ([radar.name] if radar else []) + passthrough
        res = RunResult(input=str(inp), output=str(out), lidar_topic=lidar.name,
                        radar_topic=radar.name if radar else None, algorithms=algs)
        res.shares = {a: {k: ShareStats() for k in FUSED_KINDS} for a in algs}
        res.beams_sum = {k: 0 for k in LIDAR_SCAN_TOPICS}
        res.lines_sum = {k: 0 for k in LIDAR_SCAN_TOPICS}
        timer = _Timer(res.stage_seconds)
        pairer = Pairer(int(cfg.sync.sync_tolerance * 1e9), int(DECIDE_LAG_S * 1e9))
        by_log = cfg.sync.sync_clock == "log"
        res.sync_clock, res.sync_tolerance_s = cfg.sync.sync_clock, cfg.sync.sync_tolerance
        clocks = _ClockCheck()
        res.radar_offset_deg = cfg.fusion.radar_offset_deg
        res.rotation_calibration_deg = cfg.fusion.Rotation_calibration
        mounts = TfCollector()  # /tf_static only: where the radar sits on the LiDAR
        dt_sum = 0.0
        total = lidar.count
        is_packets = lidar.msgtype == "velodyne_msgs/msg/VelodyneScan"
        fused_topics = {(a, k): fused_topic(a, k, namespace) for a in algs for k in FUSED_KINDS}

        with open_writer(out, fmt, force=force, inputs=(inp,)) as writer, \
                (_StopRequest() if handle_signals else _NoStop()) as stop:
            writer.metadata(METADATA_NAME, _metadata(cfg, inp, lidar.name,
                                                     radar.name if radar else None, algs,
                                                     namespace))
            for topic in LIDAR_SCAN_TOPICS.values():
                writer.add_topic(topic, "sensor_msgs/msg/LaserScan")
            if radar:
                writer.add_topic(RADAR_FIXED_TOPIC, "sensor_msgs/msg/LaserScan")
            for topic in fused_topics.values():
                writer.add_topic(topic, "sensor_msgs/msg/LaserScan")

            def skip(err: _Bad) -> None:
                res.skipped += 1
                res.skipped_first = res.skipped_first or str(err)

            def emit(pairs: list[Paired]) -> None:
                nonlocal dt_sum
                for item, rscan, dt_ns in pairs:
                    if rscan is None:
                        if radar is not None:
                            res.unpaired += 1
                        continue
                    t0 = time.perf_counter()
                    fused = {}
                    try:
                        for a in algs:
                            fn = STRATEGIES[a]
                            try:
                                fused[a] = {k: fn(getattr(item.scans, src), rscan, cfg.fusion)
                                            for k, src in FUSED_KINDS.items()}
                            except ScanfusionError as err:
                                raise _Bad(f"fusing the frame at t = "
                                           f"{item.stamp_ns * 1e-9:.3f} s ({a}): {err}"
                                           ) from err
                            t0 = timer.add(f"fuse:{a}", t0)
                    except _Bad as err:
                        if not keep_going:
                            raise
                        skip(err)  # the frame keeps its LiDAR scans, gets no fused ones
                        continue
                    res.paired += 1
                    dt = dt_ns * 1e-9
                    dt_sum += dt
                    res.max_pair_dt_s = max(res.max_pair_dt_s, dt)
                    for a in algs:
                        for k, fs in fused[a].items():
                            res.shares[a][k].add(fs.intensities)
                            writer.write(fused_topics[(a, k)], item.stamp_ns,
                                         scan_to_msg(fs, store))
                    timer.add("write", t0)

            def on_lidar(m: Any) -> None:
                t0 = time.perf_counter()
                try:
                    cloud = (decode_scan_msg(m.msg, model=lidar_model, where=m.topic)
                             if is_packets else cloud_from_msg(m.msg))
                except ScanfusionError as err:
                    raise _Bad(f"LiDAR message at t = {m.log_time_ns * 1e-9:.3f} s: {err}"
                               ) from err
                t0 = timer.add("decode", t0)
                stamp = cloud.stamp_ns if cloud.stamp_ns > 0 else m.log_time_ns
                if res.lidar_frame is None:
                    res.lidar_frame = cloud.frame_id
                try:
                    with warnings.catch_warnings(record=True) as caught:
                        warnings.simplefilter("always", ScanWarning)
                        vs = extract_scans(cloud, cfg.extract)
                except ScanfusionError as err:
                    raise _Bad(f"LiDAR cloud at t = {m.log_time_ns * 1e-9:.3f} s: {err}"
                               ) from err
                for w in caught:
                    res.warnings += 1
                    res.warning_first = res.warning_first or str(w.message)
                t0 = timer.add("extract", t0)
                res.frames += 1
                n_pts = len(cloud)
                res.points_sum += n_pts
                if n_pts == 0:
                    res.empty_frames += 1
                for key, topic in LIDAR_SCAN_TOPICS.items():
                    sc = getattr(vs, key)
                    if sc.stamp_ns != stamp:
                        sc = _restamp(sc, stamp)
                    res.beams_sum[key] += int(np.isfinite(sc.ranges).sum())
                    lines = sc.extra.get("lines")
                    res.lines_sum[key] += len(lines.lines) if lines is not None else 0
                    writer.write(topic, stamp, scan_to_msg(sc, store))
                timer.add("write", t0)
                if radar is not None:
                    clocks.add_lidar(stamp, m.log_time_ns)
                    pairer.add_lidar(_Pending(stamp, _restamp_all(vs, stamp),
                                              m.log_time_ns if by_log else None))
                if progress is not None:
                    progress(res.frames, total)

            def on_radar(m: Any) -> None:
                t0 = time.perf_counter()
                try:
                    scan = scan_from_msg(m.msg)
                    if scan.stamp_ns <= 0:
                        scan = _restamp(scan, m.log_time_ns)
                    fixed = fix_radar(scan, cfg.fusion)
                except ScanfusionError as err:
                    raise _Bad(f"radar message at t = {m.log_time_ns * 1e-9:.3f} s: {err}"
                               ) from err
                t0 = timer.add("radar", t0)
                res.radar_scans += 1
                if res.radar_frame is None:
                    res.radar_frame = scan.frame_id
                writer.write(RADAR_FIXED_TOPIC, fixed.stamp_ns, scan_to_msg(fixed, store))
                clocks.add_radar(fixed.stamp_ns, m.log_time_ns)
                pairer.add_radar(fixed, m.log_time_ns if by_log else None)
                timer.add("write", t0)

            def on_other(m: Any) -> None:
                t0 = time.perf_counter()
                if m.topic.endswith("tf_static") and m.msgtype == "tf2_msgs/msg/TFMessage":
                    try:
                        mounts.add(m.msgtype, m.topic, m.msg)
                    except (AttributeError, TypeError, ValueError):  # not ours to judge
                        pass
                try:
                    stamp = _stamp(m.msg, m.log_time_ns)
                except Exception as err:  # a damaged bag's own definition of the type
                    raise _Bad(f"{m.topic} message at t = {m.log_time_ns * 1e-9:.3f} s has no "
                               f"usable header ({type(err).__name__})") from err
                try:
                    # the serialisers read fields by name: a message of the bag's own typestore
                    # (ROS 1 or 2) with the same fields is written as it is
                    writer.write(m.topic, stamp, m.msg)
                except WriterError:
                    raise
                except Exception:  # other fields: convert them
                    try:
                        msg = to_ros2(m.msg, m.msgtype)
                    except Exception as err:  # a damaged bag's own definition of the type
                        raise _Bad(f"{m.topic} message at t = {m.log_time_ns * 1e-9:.3f} s "
                                   f"cannot be converted ({type(err).__name__})") from err
                    writer.write(m.topic, stamp, msg)
                timer.add("write", t0)

            try:
                t0 = time.perf_counter()
                for m in bag.messages(topics, skip_bad=keep_going):
                    timer.add("read", t0)
                    try:
                        if m.topic == lidar.name:
                            on_lidar(m)
                        elif radar is not None and m.topic == radar.name:
                            on_radar(m)
                        else:
                            on_other(m)
                        if radar is not None:
                            emit(pairer.ready())
                    except _Bad as err:
                        if not keep_going:
                            raise ReaderError(f"{inp}: {err}; --keep-going skips such "
                                              f"messages") from err
                        skip(err)
                    if stop.signum is not None:
                        res.interrupted = True
                        break
                    t0 = time.perf_counter()
            except ReaderError as err:
                res.partial = str(err)
            if res.partial is None and bag.stats.damage:
                res.partial = f"{inp}: {bag.stats.damage}"
            if res.partial is not None and not res.frames:
                raise ReaderError(f"{res.partial} (no LiDAR frame could be read before it)")
            if radar is not None:
                try:
                    emit(pairer.ready(final=True))
                except _Bad as err:  # (with keep_going, emit skips it itself)
                    res.partial = res.partial or f"{inp}: {err}"
            res.messages_written = writer.count
        res.skipped += bag.stats.skipped
        res.skipped_chunks = bag.stats.skipped_chunks
        res.skipped_first = res.skipped_first or bag.stats.skipped_first
        if res.partial is None and bag.info.damage:
            res.notes.append(bag.info.damage)
        res.notes.extend(bag.stats.notes)
    res.mean_pair_dt_s = dt_sum / res.paired if res.paired else 0.0
    res.clock_skew_s, res.radar_period_s = clocks.skew_s(), clocks.radar_period_s()
    if res.lidar_frame and res.radar_frame and res.lidar_frame.lstrip("/") != \
            res.radar_frame.lstrip("/"):
        mount = mounts.relative(res.radar_frame, res.lidar_frame)
        if mount is not None:
            res.radar_mount = (float(mount.x), float(mount.y), float(mount.yaw))
    res.wall_seconds = time.perf_counter() - t_start
    return res


class _Bad(Exception):
    """One message that cannot be decoded or processed (internal: skipped with keep_going,
    else it ends the run as a partial result)."""


def _restamp(scan: Scan, stamp: int) -> Scan:
    from dataclasses import replace

    return replace(scan, stamp_ns=stamp)


def _restamp_all(vs: Any, stamp: int) -> Any:
    if all(getattr(vs, k).stamp_ns == stamp for k in LIDAR_SCAN_TOPICS):
        return vs
    return vs._replace(**{k: _restamp(getattr(vs, k), stamp) for k in LIDAR_SCAN_TOPICS})
