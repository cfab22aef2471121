"""What a `fuse` or `extract` run did: :class:`RunResult`, made of small frozen records, and the
lines that report it.

A result renders itself (:meth:`RunResult.report`): the summary (frames, scans, pairing, the
source-share table, time per stage) is the run's result and goes to stdout; warnings, notes,
damage, "wrote ..." and the last line of a partial or interrupted run are messages and go to
stderr. The command line only prints those lines and exits with :attr:`RunResult.exit_code`.
"""

from __future__ import annotations

import math
import signal
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from scanfusion_cli.contract import Source
from scanfusion_cli.errors import (
    EXIT_HANGUP,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_PARTIAL,
    count,
    human_size,
    one_line,
)

#: deg: a radar yaw from /tf_static further than this from the one applied is reported.
MOUNT_YAW_TOL_DEG = 1.0


class Shares(NamedTuple):
    """Source shares of one fused topic over the run."""

    frames: int
    mean_a_radar: float  # mean over the frames of n_radar / (n_radar + n_lidar + n_fused)
    share_lidar: float  # of all beams with a return, over the run
    share_radar: float
    share_fused: float


@dataclass
class ShareStats:
    """Running sums of the source codes of one fused topic (an accumulator of the run)."""

    frames: int = 0
    a_radar_sum: float = 0.0
    lidar: int = 0
    radar: int = 0
    fused: int = 0
    none: int = 0

    def add(self, codes: npt.NDArray[Any]) -> None:
        """Add one fused scan's source codes (its ``intensities``)."""
        self.add_counts(source_counts(codes))

    def add_counts(self, counts: tuple[int, int, int, int]) -> None:
        """Add one fused scan's beam counts per source code (none, LiDAR, radar, fused)."""
        n_none, n_l, n_r, n_f = counts
        self.frames += 1
        self.lidar += n_l
        self.radar += n_r
        self.fused += n_f
        self.none += n_none
        valid = n_l + n_r + n_f
        self.a_radar_sum += n_r / valid if valid else 0.0

    def summary(self) -> Shares:
        valid = self.lidar + self.radar + self.fused
        return Shares(
            frames=self.frames,
            mean_a_radar=self.a_radar_sum / self.frames if self.frames else 0.0,
            share_lidar=self.lidar / valid if valid else 0.0,
            share_radar=self.radar / valid if valid else 0.0,
            share_fused=self.fused / valid if valid else 0.0,
        )


def source_counts(codes: npt.NDArray[Any]) -> tuple[int, int, int, int]:
    """(none, LiDAR, radar, fused) beam counts of a fused scan's source codes."""
    counts = np.bincount(np.asarray(codes).astype(np.int64), minlength=4)
    return (int(counts[Source.NONE]), int(counts[Source.LIDAR]), int(counts[Source.RADAR]),
            int(counts[Source.FUSED]))


@dataclass(frozen=True, slots=True)
class ScanStats:
    """The LiDAR half: frames read and what their virtual scans hold."""

    frames: int = 0
    empty_frames: int = 0  # clouds without a point
    points_sum: int = 0
    #: per LiDAR scan key (contract.LIDAR_SCAN_TOPICS): beams with a return, summed over frames
    beams_sum: Mapping[str, int] = field(default_factory=dict)
    #: per LiDAR scan key: RANSAC lines, summed over frames
    lines_sum: Mapping[str, int] = field(default_factory=dict)
    warnings: int = 0  # warnings the extraction gave (ScanWarning and others), all frames
    warning_first: str | None = None
    target_frame: str = ""  # the frame of the scans ('' = the cloud's own)
    untransformed: int = 0  # clouds left out: no transform into target_frame at their stamp
    untransformed_first: str | None = None


@dataclass(frozen=True, slots=True)
class Pairing:
    """How LiDAR frames met radar scans (`fuse` only)."""

    radar_scans: int = 0
    paired: int = 0
    unpaired: int = 0
    max_dt_s: float = 0.0  # |pairing time of the frame - that of its scan|
    mean_dt_s: float = 0.0
    sync_clock: str = "header"  # what frames were paired by (SyncParams.sync_clock)
    sync_tolerance_s: float = 0.0
    #: median (header stamp - log time) of the radar scans minus that of the LiDAR frames, s
    #: (the first CLOCK_SAMPLES of each); None without both
    clock_skew_s: float | None = None
    radar_period_s: float | None = None  # median interval of those radar scans' log times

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


@dataclass(frozen=True, slots=True)
class RadarMount:
    """Where the (first LaserScan) radar sits: the yaw applied to it, and what tf says.

    With a tf link between the radar's frame and the LiDAR's (``from_tf``), the mount from tf
    (translation and yaw) is applied, with MPR_Version's offset (the unit's own bearing
    convention); Rotation_calibration is not: a non-zero value that disagrees with tf is
    reported. Without a link, MPR_Version + Rotation_calibration turn the radar; a link that
    only showed up after the scans were turned (tf_static set, from_tf False) is compared
    with the yaw applied, as before the mount came from tf.
    """

    lidar_frame: str | None = None  # frame_id of the first LiDAR frame
    radar_frame: str | None = None  # and of the first radar scan
    offset_deg: float = 0.0  # MPR_Version + Rotation_calibration
    rotation_calibration_deg: float = 0.0  # of which Rotation_calibration
    #: the radar frame's pose in the LiDAR frame from the tf tree (x, y m, yaw rad), when the
    #: bag links the two frames and they differ
    tf_static: tuple[float, float, float] | None = None
    from_tf: bool = False  # the mount applied to the scans came from tf

    @property
    def yaw_mismatch_deg(self) -> float | None:
        """Tf's yaw of the radar in the LiDAR frame minus Rotation_calibration (from_tf) or
        minus the yaw applied (MPR_Version + Rotation_calibration, without a link when the
        scans were turned), degrees in (-180, 180]; None without a link."""
        if self.tf_static is None:
            return None
        ref = self.rotation_calibration_deg if self.from_tf else self.offset_deg
        d = (math.degrees(self.tf_static[2]) - ref) % 360.0
        return d - 360.0 if d > 180.0 else d

    @property
    def disagrees(self) -> bool:
        """Tf turns the radar by more than MOUNT_YAW_TOL_DEG from the yaw the parameters say:
        from_tf, a Rotation_calibration set (non-zero) that tf overrides; else the yaw
        applied."""
        d = self.yaw_mismatch_deg
        if d is None or abs(d) <= MOUNT_YAW_TOL_DEG:
            return False
        return not self.from_tf or self.rotation_calibration_deg != 0.0


@dataclass(frozen=True, slots=True)
class RadarStats:
    """One radar of a run: its topic and type, the scans read, the LiDAR frames it served (its
    scan within sync_tolerance) and missed, the clouds that could not be moved into the
    LiDAR's frame (no tf link: the first reason), its frame, and where its mount came from
    ('tf', 'parameters': MPR_Version + Rotation_calibration, 'same frame')."""

    topic: str
    msgtype: str = "sensor_msgs/msg/LaserScan"
    frame_id: str | None = None
    scans: int = 0
    served: int = 0
    missed: int = 0
    unplaced: int = 0
    unplaced_first: str | None = None
    mount: str = ""

    @property
    def kind(self) -> str:
        return self.msgtype.rsplit("/", 1)[-1]


@dataclass(frozen=True, slots=True)
class Damage:
    """What of the input did not make it into the output, and why."""

    partial: str | None = None  # the run ended early at damage: what and where
    interrupted: bool = False  # a first SIGINT/SIGTERM/SIGHUP ended it early
    signal: int | None = None  # which one
    skipped: int = 0  # messages and chunks left out (keep_going)
    skipped_chunks: int = 0  # of which damaged chunks (their messages are not counted)
    skipped_first: str | None = None
    notes: tuple[str, ...] = ()  # damage that lost nothing, e.g. an index

    @property
    def complete(self) -> bool:
        """True when every message of the input made it into the output."""
        return self.partial is None and not self.interrupted and not self.skipped


@dataclass(frozen=True, slots=True)
class Timing:
    """Where a run spent its time: wall seconds per stage and in all."""

    stage_seconds: Mapping[str, float] = field(default_factory=dict)  # wall s per stage
    wall_seconds: float = 0.0
    jobs: int = 1  # processes that computed frames (1: all in this process)
    #: wall s per stage spent in the main process (--jobs 1: all of them; with more, what the
    #: main process itself did: merging and writing the pieces, and the frames it computed)
    main_stage_seconds: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RunResult:
    """What a `fuse` or `extract` run did (see the records); :meth:`report` renders it."""

    command: str  # "fuse" or "extract"
    input: str
    output: str
    lidar_topic: str
    radar_topic: str | None
    algorithms: tuple[str, ...]
    scans: ScanStats
    pairing: Pairing | None  # None for `extract`
    mount: RadarMount
    damage: Damage
    timing: Timing
    #: strategy -> fused kind -> shares
    shares: Mapping[str, Mapping[str, Shares]] = field(default_factory=dict)
    messages_written: int = 0
    output_bytes: int | None = None  # size of the output (a rosbag2 folder: its files)
    window_s: tuple[float | None, float | None] = (None, None)  # --start, --end
    radars: tuple[RadarStats, ...] = ()  # per radar (fuse)

    def share_table(self) -> list[dict[str, Any]]:
        """Rows (strategy, kind, frames, mean_a_radar, share_lidar, share_radar, share_fused)."""
        return [{"strategy": strat, "kind": kind, **sh._asdict()}
                for strat, kinds in self.shares.items() for kind, sh in kinds.items()]

    # ------------------------------------------------------------------------- rendering
    @property
    def exit_code(self) -> int:
        """0 complete; EXIT_PARTIAL damaged input; 130 SIGINT/SIGTERM, 129 SIGHUP."""
        d = self.damage
        if d.interrupted:
            return EXIT_HANGUP if d.signal == signal.SIGHUP else EXIT_INTERRUPTED
        if d.partial or d.skipped:
            return EXIT_PARTIAL
        return EXIT_OK

    def report(self) -> tuple[list[str], list[str]]:
        """(stdout lines: the summary, stderr lines: warnings, notes, what was written, and
        the last line of a run that ended early)."""
        err = self._warning_lines()
        if self.output_bytes is not None:
            err.append(f"wrote {self.output} ({human_size(self.output_bytes)}, "
                       f"{self.messages_written} messages)")
        last = self._outcome_line()
        if last:
            err.append(last)
        return self._summary_lines(), err

    def _summary_lines(self) -> list[str]:
        s, t = self.scans, self.timing
        verb = "fused" if self.command == "fuse" else "extracted"
        rate = s.frames / t.wall_seconds if t.wall_seconds > 0 else 0.0
        jobs = f", {t.jobs} jobs" if t.jobs > 1 else ""
        out = [f"{verb} {count(s.frames, 'frame')} of {self.lidar_topic}"
               f"{_window(self.window_s)} in "
               f"{t.wall_seconds:.1f} s ({rate:.0f} frames/s{jobs})"]
        if s.frames:
            beams = ", ".join(f"{k} {v / s.frames:.0f}" for k, v in s.beams_sum.items())
            out.append(f"  mean points per cloud {s.points_sum / s.frames:.0f}; mean beams "
                       f"with a return per scan: {beams}")
            out.append(f"  mean RANSAC lines per frame: 2D cut "
                       f"{s.lines_sum.get('cut', 0) / s.frames:.1f}, SLAM scan "
                       f"{s.lines_sum.get('slam', 0) / s.frames:.1f}")
        if s.empty_frames:
            out.append(f"  {s.empty_frames} clouds were empty (their scans hold no return)")
        p = self.pairing
        if p is not None:
            by = " by log time" if p.sync_clock == "log" else ""
            out.append(f"  radar {self.radar_topic}: {p.radar_scans} scans; {p.paired} frames "
                       f"paired{by} (|dt| mean {p.mean_dt_s * 1e3:.0f} ms, max "
                       f"{p.max_dt_s * 1e3:.0f} ms), {p.unpaired} unpaired")
            out.extend(self._radar_lines())
        rows = self.share_table()
        if rows:
            out.append(f"  {'strategy':<10} {'scan':<10} {'frames':>6} {'A_Radar':>8} "
                       f"{'LiDAR':>7} {'radar':>7} {'fused':>7}")
            out.extend(f"  {r['strategy']:<10} {r['kind']:<10} {r['frames']:>6} "
                       f"{r['mean_a_radar']:>8.3f} {r['share_lidar']:>7.1%} "
                       f"{r['share_radar']:>7.1%} {r['share_fused']:>7.1%}" for r in rows)
        stages = ", ".join(f"{k} {v:.2f}" for k, v in
                           sorted(t.stage_seconds.items(), key=lambda kv: -kv[1]))
        out.append(f"  time per stage (s): {stages}")
        return out

    def _radar_lines(self) -> list[str]:
        """Per radar (several, or a mount from tf): what it served and missed."""
        rs = self.radars
        if len(rs) < 2 and not any(r.mount == "tf" or r.unplaced for r in rs):
            return []
        return [f"    {r.topic} ({r.kind}, frame '{r.frame_id or '?'}', mount from "
                f"{r.mount or 'nothing'}): {r.scans} scans, served {r.served} frames, missed "
                f"{r.missed}" + (f", {r.unplaced} clouds left out" if r.unplaced else "")
                for r in rs]

    def _warning_lines(self) -> list[str]:
        s, p, m, d = self.scans, self.pairing, self.mount, self.damage
        out = []
        if s.warnings:
            out.append(f"scanfusion: warning: {s.warnings} frames: {s.warning_first}")
        if s.untransformed:
            out.append(f"scanfusion: warning: {s.untransformed} clouds left out, no transform "
                       f"into target_frame '{s.target_frame}' at their stamp (first: "
                       f"{s.untransformed_first})")
        if p is not None and p.unpaired:
            if p.clocks_disagree and p.clock_skew_s is not None:
                way_out = (f"the radar's header stamps are {p.clock_skew_s:+.3f} s off the "
                           f"LiDAR's for messages logged together: if the sensors stamp with "
                           f"different clocks, pair by log time with --set sync_clock=log")
            else:
                way_out = "raise it with --set sync_tolerance=SECONDS if the radar is slow"
            out.append(f"scanfusion: warning: {p.unpaired} frames had no radar scan within "
                       f"sync_tolerance: they have LiDAR scans but no fused scans; {way_out}")
        out.extend(f"scanfusion: warning: radar {r.topic}: {r.unplaced} clouds left out: "
                   f"{one_line(r.unplaced_first or '?')}" for r in self.radars if r.unplaced)
        if m.disagrees and m.tf_static is not None and m.from_tf:
            x, y, yaw = m.tf_static
            out.append(f"scanfusion: warning: the tf tree turns the radar frame "
                       f"'{m.radar_frame}' by {math.degrees(yaw):+.1f} deg in "
                       f"'{m.lidar_frame}' ({math.hypot(x, y):.2f} m from it), but "
                       f"Rotation_calibration is {m.rotation_calibration_deg:+g} deg: the "
                       f"mount from tf was used (Rotation_calibration applies to a radar "
                       f"frame the tree does not link to the LiDAR's)")
        elif m.disagrees and m.tf_static is not None:
            x, y, yaw = m.tf_static
            fix = m.rotation_calibration_deg + (m.yaw_mismatch_deg or 0.0)
            fix = (fix + 180.0) % 360.0 - 180.0
            out.append(f"scanfusion: warning: /tf_static turns the radar frame "
                       f"'{m.radar_frame}' by {math.degrees(yaw):+.1f} deg in "
                       f"'{m.lidar_frame}' ({math.hypot(x, y):.2f} m from it), but the radar "
                       f"scans were turned by {m.offset_deg:+.1f} deg (MPR_Version + "
                       f"Rotation_calibration): if /tf_static is right, "
                       f"--set Rotation_calibration={fix:g}")
        if d.skipped:
            out.append(f"scanfusion: note: skipped {self._skipped_what()} (first: "
                       f"{d.skipped_first})")
        out.extend(f"scanfusion: note: {note}" for note in d.notes)
        return out

    def _skipped_what(self) -> str:
        d = self.damage
        what = f"{d.skipped - d.skipped_chunks} undecodable messages"
        if d.skipped_chunks:
            what += f" and {d.skipped_chunks} damaged chunks"
        return what

    def _outcome_line(self) -> str | None:
        d, n = self.damage, self.scans.frames
        if d.interrupted:
            name = signal.Signals(d.signal).name if d.signal else "a signal"
            return (f"scanfusion: interrupted: {self.output} is a valid file holding the {n} "
                    f"frames read so far ({name})")
        if d.partial:
            return (f"scanfusion: partial result: {one_line(d.partial)}; {self.output} holds "
                    f"the {n} frames before the damage")
        if d.skipped:
            return (f"scanfusion: partial result: skipped {self._skipped_what()} (first: "
                    f"{one_line(d.skipped_first or '?')}); {self.output} holds the other "
                    f"{n} frames")
        return None


def _window(window: tuple[float | None, float | None]) -> str:
    start, end = window
    if start is None and end is None:
        return ""
    return f" from {start or 0.0:g} s to " + ("the end" if end is None else f"{end:g} s")
