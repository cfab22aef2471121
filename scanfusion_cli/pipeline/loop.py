"""The run loop: :class:`FrameLoop`, one object per run (or per piece of a run), whose public
methods are the named steps, and :class:`Output`, which writes and counts what they make.

Per message, in the bag's reading order (:func:`drive` is the loop):

- **read** (:meth:`FrameLoop.read`): a message becomes its events (with target_frame a cloud
  first waits for its transform: :meth:`FrameLoop.admit`); a radar scan is fixed
  (/mpr_scan_fixed), a passed-through message serialised (its own bytes where the encodings
  agree: :func:`~.work.passthrough`);
- **extract** (:meth:`FrameLoop.extract`): a LiDAR message -> its four virtual scans;
- **pair** (:meth:`FrameLoop.pair`): by stamps alone, frames meet radar scans
  (:class:`~.pairing.MultiPairer`), once no closer radar scan can still come;
- **fuse** (:meth:`FrameLoop.fuse`): a decided pair -> every strategy's three fused scans;
- **write** (:meth:`FrameLoop.write`): each step hands what it made (a *slot*: a frame's four
  scans, a radar scan, a passed-through message, a frame's fused scans, a frame left unpaired)
  to the sink, in the order of the steps. With one process the sink is :meth:`Output.write`.

Nothing is speculative and nothing is undone: a step runs once, with everything known.

A piece of a parallel run (:mod:`.segments`) runs this same loop over a time segment of the bag
and its margins: ``owns`` says which messages are its own. It computes the scans of its own
frames only (the others are *phantoms*: present for the pairing, never extracted) and keeps
only its own slots, each under its key in the serial order (:data:`Key`); the main process
writes the pieces' slots by key with :meth:`Output.write`, so the file is the serial run's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from scanfusion_cli.config import Config
from scanfusion_cli.contract import (
    FUSED_KINDS,
    LASER_SCAN,
    LIDAR_SCAN_TOPICS,
    PASSTHROUGH_TYPES,
    RADAR_FIXED_TOPIC,
    TF_MESSAGE,
    fused_topic,
)
from scanfusion_cli.io.base import file_size
from scanfusion_cli.pipeline.frame_metrics import METRICS_SCHEMA_NAME, METRICS_TOPIC
from scanfusion_cli.pipeline.frame_metrics import message as metrics_message
from scanfusion_cli.pipeline.frame_metrics import schema_bytes as metrics_schema
from scanfusion_cli.pipeline.pairing import DECIDE_LAG_S, ClockCheck, Frame, MultiPairer
from scanfusion_cli.pipeline.result import (
    Damage,
    Pairing,
    RadarMount,
    RadarStats,
    RunResult,
    ScanStats,
    ShareStats,
    Timing,
)
from scanfusion_cli.pipeline.work import (
    Bad,
    Encoded,
    FrameOut,
    FusedOut,
    OutputStyle,
    encode_scan,
    frame_stamp,
    fuse_frame,
    lidar_frame,
    passthrough,
    radar_cloud_scan,
    radar_scan,
)
from scanfusion_cli.poses import PoseError
from scanfusion_cli.types import Scan

if TYPE_CHECKING:
    from scanfusion_cli.io import Bag, Message, TopicInfo
    from scanfusion_cli.io.writer import BagWriter
    from scanfusion_cli.pipeline.options import RunOptions
    from scanfusion_cli.poses import TfBuffer
    from scanfusion_cli.signals import StopRequest

#: ns: the span the radar's own velocity (radar_doppler_gate) is measured over in the tf tree
EGO_DT_NS = 100_000_000
#: A message's place in the reading order: (log time ns, how many messages of the same log time
#: came before it). Every read of the bag that starts at a log time gives a message the same.
Pos = tuple[int, int]
#: The place of the steps after the last message (the clouds still waiting, the end, the final
#: pairing): after every message.
END_POS: Pos = (2**63 - 1, 0)
#: A slot's place in the serial run's order: (the message whose reading made the step, the
#: step's index among that message's events, the slot's index in the step).
Key = tuple[Pos, int, int]


@dataclass(frozen=True)
class RunPlan:
    """What a run reads and writes, worked out from the options and the bag
    (:func:`~.runner.plan_run`), the same for every piece of the run."""

    input: Path
    output: Path
    options: RunOptions
    lidar: TopicInfo
    radar: TopicInfo | None  # the first radar (None: extract)
    passthrough: tuple[str, ...]
    namespace: str | None
    window_ns: tuple[int | None, int | None]
    total: int  # LiDAR frames expected (for progress; an estimate with a window)
    scan_time: float = 0.0  # s: the scans' scan_time (the parameter, or the LiDAR's period)
    fixed_frame: str | None = None  # /mpr_scan_fixed's frame: the LiDAR's (its first cloud's)
    radars: tuple[TopicInfo, ...] = ()  # every radar, in the order given (radar is the first)
    out: OutputStyle = field(default_factory=lambda: OutputStyle("mcap"))  # how the scans
    # are written (built once, by plan_run)

    @property
    def radar_list(self) -> tuple[TopicInfo, ...]:
        return self.radars or ((self.radar,) if self.radar is not None else ())

    @property
    def config(self) -> Config:
        return self.options.config

    @property
    def topics(self) -> list[str]:
        names = [self.lidar.name] + [r.name for r in self.radar_list] + list(self.passthrough)
        return list(dict.fromkeys(names))

    @property
    def copied_inputs(self) -> frozenset[str]:
        """The LiDAR and radar topics that are also copied to the output (--passthrough)."""
        return frozenset(t for t in (self.lidar.name, *(r.name for r in self.radar_list))
                         if t in self.passthrough)

    @property
    def fused_topics(self) -> list[str]:
        """In the order of fuse_frame's scans: per strategy, per FUSED_KINDS."""
        return [fused_topic(a, k, self.namespace) for a in self.options.algorithms
                for k in FUSED_KINDS]


# ------------------------------------------------------------------------------- events
class LidarEvent(NamedTuple):
    """A cloud read from the bag: its frame (None: a phantom, another piece's frame)."""

    pos: Pos
    log_ns: int
    stamp_ns: int
    out: FrameOut | None


class RadarEvent(NamedTuple):
    """A radar scan read from the bag, fixed up (/mpr_scan_fixed in the LiDAR's frame)."""

    pos: Pos
    log_ns: int
    fixed: Scan | None
    data: Encoded
    bad: Bad | None
    frame_id: str = ""  # the radar's own frame (/mpr_scan_fixed is in the LiDAR's)
    radar: int = 0  # which radar (RunPlan.radar_list)
    unplaced: str | None = None  # a cloud with no transform into the LiDAR's frame: why
    mount: str = ""  # where its mount came from: 'tf', 'parameters' or 'same frame'


class OtherEvent(NamedTuple):
    """A message passed through to the output (data b"" for another piece's message)."""

    pos: Pos
    log_ns: int
    topic: str
    stamp_ns: int
    msgtype: str
    data: Encoded
    bad: Bad | None


class EndEvent(NamedTuple):
    """The stream ended: at the bag's end, at damage (``read_error``), or at a signal."""

    read_error: str | None
    signum: int | None


class FinalEvent(NamedTuple):
    """Finish: the frames still waiting are paired with what has been read."""


Event = LidarEvent | RadarEvent | OtherEvent | EndEvent | FinalEvent


# -------------------------------------------------------------------------------- slots
# What a step leaves to be written and counted: plain values (a piece sends them to the main
# process), written by Output.write in the order of the steps.
class LidarSlot(NamedTuple):
    """A frame's four LiDAR scans (``out.scans`` dropped once fused: not written)."""

    log_ns: int
    out: FrameOut


class LidarBadSlot(NamedTuple):
    """A LiDAR message that gave no frame."""

    out: FrameOut


class RadarSlot(NamedTuple):
    """The fixed radar scan (its ``fixed`` scan kept for the counts)."""

    ev: RadarEvent


class OtherSlot(NamedTuple):
    """A passed-through message."""

    ev: OtherEvent


class UnpairedSlot(NamedTuple):
    """A frame that found no radar partner."""


class FusedSlot(NamedTuple):
    """A paired frame's fused scans (out None: a phantom's, never written)."""

    stamp_ns: int
    out: FusedOut | None
    dt_ns: int
    served: tuple[bool, ...] = (True,)  # per radar: it gave a scan to this frame
    merged: Scan | None = None  # several radars: the merged scan (written as /mpr_scan_fixed)


class FusedBadSlot(NamedTuple):
    """A frame whose fusion failed (keep_going: it keeps its LiDAR scans only)."""

    out: FusedOut


Slot = (LidarSlot | LidarBadSlot | RadarSlot | OtherSlot | UnpairedSlot | FusedSlot
        | FusedBadSlot)
#: Where the steps hand their slots: (the place of the message the slot is of, its key, it).
Sink = Callable[[Pos, Key, Slot], None]


# ------------------------------------------------------------------------------- output
@dataclass
class _RadarTally:
    scans: int = 0
    served: int = 0
    missed: int = 0
    unplaced: int = 0
    unplaced_first: str | None = None
    frame_id: str | None = None
    mount: str = ""


@dataclass
class Tally:
    """The run's counts, added to as slots are written (so in the serial run's order)."""

    frames: int = 0
    empty_frames: int = 0
    points_sum: int = 0
    beams_sum: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LIDAR_SCAN_TOPICS, 0))
    lines_sum: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LIDAR_SCAN_TOPICS, 0))
    warnings: int = 0
    warning_first: str | None = None
    radar_scans: int = 0
    paired: int = 0
    unpaired: int = 0
    dt_sum: float = 0.0
    max_dt_s: float = 0.0
    skipped: int = 0
    skipped_first: str | None = None
    lidar_frame: str | None = None
    radar_frame: str | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)
    shares: dict[str, dict[str, ShareStats]] = field(default_factory=dict)
    #: per radar (RunPlan.radar_list): scans read, frames served and missed, clouds that could
    #: not be placed (and why, the first), its frame and where its mount came from
    per_radar: list[_RadarTally] = field(default_factory=list)

    def add_time(self, stage: str, seconds: float) -> None:
        self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + seconds

    def skip(self, err: Bad) -> None:
        self.skipped += 1
        self.skipped_first = self.skipped_first or str(err)


class Output:
    """The write step's other half: writes each slot to the output and counts it, in the order
    the slots come (the steps' order; a parallel run's main process brings its pieces' slots
    in that order too)."""

    def __init__(self, plan: RunPlan, writer: BagWriter, progress: Any = None) -> None:
        self.plan, self.writer, self.progress = plan, writer, progress
        self.keep_going = plan.options.keep_going
        self.out = plan.out
        self.tally = Tally(shares={a: {k: ShareStats() for k in FUSED_KINDS}
                                   for a in plan.options.algorithms},
                           per_radar=[_RadarTally() for _ in plan.radar_list])
        self.clocks = ClockCheck()
        self.fused_topics = plan.fused_topics
        self.kinds = [(a, k) for a in plan.options.algorithms for k in FUSED_KINDS]
        #: the first LaserScan radar: the one the mount check (RadarMount) is about
        self.mount_radar = next((i for i, r in enumerate(plan.radar_list)
                                 if r.msgtype == LASER_SCAN), -1)
        self.seconds = 0.0  # s spent here (the main process's share of a parallel run)

    def write(self, slot: Slot) -> None:
        """Write one slot and count it."""
        t = self.tally
        t0 = time.perf_counter()
        if isinstance(slot, LidarSlot):
            self._frame(slot)
        elif isinstance(slot, RadarSlot):
            self._radar(slot.ev)
        elif isinstance(slot, OtherSlot):
            ev = slot.ev
            if ev.bad is not None:
                if self.keep_going:
                    t.skip(ev.bad)
            else:
                self.writer.put(ev.topic, ev.msgtype, ev.stamp_ns, ev.data)
        elif isinstance(slot, FusedSlot):
            self._fused(slot)
        elif isinstance(slot, UnpairedSlot):
            t.unpaired += 1
            for rt in t.per_radar:
                rt.missed += 1
        elif isinstance(slot, LidarBadSlot):
            if t.lidar_frame is None and slot.out.frame_id is not None:
                t.lidar_frame = slot.out.frame_id
            if self.keep_going and slot.out.bad is not None:
                t.skip(slot.out.bad)
        elif slot.out.bad is not None:  # FusedBadSlot
            t.skip(slot.out.bad)
        dt = time.perf_counter() - t0
        self.seconds += dt
        t.add_time("write", dt)

    def _frame(self, slot: LidarSlot) -> None:
        t, out = self.tally, slot.out
        if t.lidar_frame is None:
            t.lidar_frame = out.frame_id
        for text in out.warnings:
            t.warnings += 1
            t.warning_first = t.warning_first or text
        for stage, sec in out.seconds:
            t.add_time(stage, sec)
        t.frames += 1
        t.points_sum += out.points
        if out.points == 0:
            t.empty_frames += 1
        for key, topic, beams, lines, data in zip(LIDAR_SCAN_TOPICS, LIDAR_SCAN_TOPICS.values(),
                                                  out.beams, out.lines, out.encoded,
                                                  strict=True):
            t.beams_sum[key] += beams
            t.lines_sum[key] += lines
            self.writer.put(topic, LASER_SCAN, out.stamp_ns, data)
        if self.plan.radar is not None:
            self.clocks.add_lidar(out.stamp_ns, slot.log_ns)
        if self.progress is not None:
            self.progress(t.frames, self.plan.total)

    def _radar(self, ev: RadarEvent) -> None:
        t = self.tally
        if ev.bad is not None:
            if self.keep_going:
                t.skip(ev.bad)
            return
        rt = t.per_radar[ev.radar]
        rt.frame_id = rt.frame_id or ev.frame_id
        rt.mount = "tf" if ev.mount == "tf" else (rt.mount or ev.mount)
        if ev.fixed is None:  # (bad is None: a cloud that could not be placed)
            rt.unplaced += 1
            rt.unplaced_first = rt.unplaced_first or ev.unplaced
            return
        rt.scans += 1
        t.radar_scans += 1
        if ev.radar == self.mount_radar:  # the radar the mount check is about
            t.radar_frame = t.radar_frame or ev.frame_id or ev.fixed.frame_id
        if len(t.per_radar) == 1:  # several: the merged scans are written, per frame
            self.writer.put(RADAR_FIXED_TOPIC, LASER_SCAN, ev.fixed.stamp_ns, ev.data)
        if ev.radar == 0:
            self.clocks.add_radar(ev.fixed.stamp_ns, ev.log_ns)

    def _fused(self, slot: FusedSlot) -> None:
        t, out = self.tally, slot.out
        assert out is not None  # (a phantom's slot is never written)
        for stage, sec in out.seconds:
            t.add_time(stage, sec)
        if out.bad is not None:  # keep_going: the frame gets no fused scans
            t.skip(out.bad)
            return
        for rt, ok in zip(t.per_radar, slot.served, strict=False):
            rt.served += ok
            rt.missed += not ok
        stamp = slot.stamp_ns
        if slot.merged is not None:
            self.writer.put(RADAR_FIXED_TOPIC, LASER_SCAN, stamp,
                            encode_scan(replace(slot.merged, stamp_ns=stamp), self.out))
        t.paired += 1
        dt = slot.dt_ns * 1e-9
        t.dt_sum += dt
        t.max_dt_s = max(t.max_dt_s, dt)
        for (a, k), topic, counts, data in zip(self.kinds, self.fused_topics, out.counts,
                                               out.encoded, strict=True):
            t.shares[a][k].add_counts(counts)
            self.writer.put(topic, LASER_SCAN, stamp, data)
        if self.writer.holds_json:  # the per-frame metrics channel (frame_metrics)
            algorithms = self.plan.options.algorithms
            self.writer.write_json(METRICS_TOPIC, METRICS_SCHEMA_NAME,
                                   metrics_schema(algorithms), stamp,
                                   metrics_message(stamp, algorithms, out.counts))

    def mount(self, tf_mount: tuple[float, float, float] | None) -> RadarMount:
        """The radar-mount check: the parameters against the tf tree's mount ``tf_mount`` of
        the frames written (:func:`mount_in_tf`)."""
        t, f = self.tally, self.plan.config.fusion
        return RadarMount(lidar_frame=t.lidar_frame, radar_frame=t.radar_frame,
                          offset_deg=f.radar_offset_deg,
                          rotation_calibration_deg=f.Rotation_calibration, tf_static=tf_mount,
                          from_tf=(self.mount_radar >= 0
                                   and t.per_radar[self.mount_radar].mount == "tf"))

    def radar_stats(self) -> tuple[RadarStats, ...]:
        """Per radar: scans, frames served and missed, clouds left out, frame and mount."""
        return tuple(RadarStats(topic=r.name, msgtype=r.msgtype, frame_id=rt.frame_id,
                                scans=rt.scans, served=rt.served, missed=rt.missed,
                                unplaced=rt.unplaced, unplaced_first=rt.unplaced_first,
                                mount=rt.mount)
                     for r, rt in zip(self.plan.radar_list, self.tally.per_radar, strict=True))

    def result(self, *, damage: Damage, mount: RadarMount, untransformed: tuple[int, str | None],
               stage_seconds: dict[str, float], main_seconds: dict[str, float] | None,
               t_start: float, jobs: int) -> RunResult:
        """The run's result, once everything is written (``stage_seconds``: the steps' times,
        added to the writes'; ``main_seconds``: the main process's, None: all of them)."""
        plan, t = self.plan, self.tally
        pairing = None
        if plan.radar is not None:
            cfg = plan.config.sync
            pairing = Pairing(radar_scans=t.radar_scans, paired=t.paired, unpaired=t.unpaired,
                              max_dt_s=t.max_dt_s,
                              mean_dt_s=t.dt_sum / t.paired if t.paired else 0.0,
                              sync_clock=cfg.sync_clock, sync_tolerance_s=cfg.sync_tolerance,
                              clock_skew_s=self.clocks.skew_s(),
                              radar_period_s=self.clocks.radar_period_s())
        stages = dict(t.stage_seconds)
        for k, v in stage_seconds.items():
            stages[k] = stages.get(k, 0.0) + v
        return RunResult(
            command="fuse" if plan.options.fusing else "extract",
            input=str(plan.input), output=str(plan.output), lidar_topic=plan.lidar.name,
            radar_topic=",".join(r.name for r in plan.radar_list) or None,
            algorithms=plan.options.algorithms,
            scans=ScanStats(frames=t.frames, empty_frames=t.empty_frames,
                            points_sum=t.points_sum, beams_sum=dict(t.beams_sum),
                            lines_sum=dict(t.lines_sum), warnings=t.warnings,
                            warning_first=t.warning_first,
                            target_frame=plan.config.sync.target_frame,
                            untransformed=untransformed[0],
                            untransformed_first=untransformed[1]),
            pairing=pairing, mount=mount, damage=damage,
            timing=Timing(stage_seconds=stages, wall_seconds=time.perf_counter() - t_start,
                          jobs=jobs,
                          main_stage_seconds=dict(stages if main_seconds is None
                                                  else main_seconds)),
            shares={a: {k: st.summary() for k, st in kinds.items()}
                    for a, kinds in t.shares.items()},
            messages_written=self.writer.count,
            output_bytes=file_size(plan.output) if plan.output.exists() else None,
            window_s=(plan.options.start_s, plan.options.end_s),
            radars=self.radar_stats(),
        )


# ---------------------------------------------------------------------------- the steps
class FrameLoop:
    """One run's (or one piece's) reading state and its steps (see the module docstring).

    sink: where the slots go (:meth:`Output.write` for a whole run). owns: whether a message's
    place is this loop's own (None: every message; a piece computes and keeps only its own).
    tf: the tf buffer to fill (a piece's starts with the history its margins read).
    """

    def __init__(self, plan: RunPlan, sink: Sink, *, owns: Callable[[Pos], bool] | None = None,
                 tf: TfBuffer | None = None) -> None:
        from scanfusion_cli.io.writer import encoder_for
        from scanfusion_cli.poses import TfBuffer, TfWait

        self.plan, self.sink, self.owns = plan, sink, owns
        cfg = plan.config
        self.keep_going = plan.options.keep_going
        self.by_log = cfg.sync.sync_clock == "log"
        self.out = plan.out
        self.encode = encoder_for(plan.out.kind)
        self.radars = plan.radar_list
        self.radar_index = {r.name: i for i, r in enumerate(self.radars)}
        self.lidar_topic = plan.lidar.name
        self.pairer = MultiPairer(max(1, len(self.radars)), int(cfg.sync.sync_tolerance * 1e9),
                                  int(DECIDE_LAG_S * 1e9))
        self.merges: dict[tuple[int, ...], tuple[int, Scan]] = {}  # radar seqs -> (id, merged)
        self.merge_ids = 2**40  # the ids of merged scans (above every message's seq)
        # /tf, /tf_static, /odom as read (the last 10 s): where the radar sits, target_frame
        self.tf = tf if tf is not None else TfBuffer(max_age_ns=10**10)
        self.target = cfg.sync.target_frame
        self.waiting: Any = (TfWait(self.tf, self.target, int(DECIDE_LAG_S * 1e9))
                             if self.target else None)
        self.packets = plan.lidar.msgtype.endswith("VelodyneScan")
        self.extract_params = replace(cfg.extract, scan_time=plan.scan_time)
        self.seconds: dict[str, float] = {}  # the steps' own times (radar, passthrough)
        self.untransformed = 0  # own clouds left out: no transform into target_frame
        self.untransformed_first: str | None = None
        self.stop: str | None = None  # a bad message ended the run (without keep_going)
        self.end: EndEvent | None = None
        self.final_stop: str | None = None
        self.seq = 0  # the events read (a radar scan's number: the merges' key)
        self.pending_own = 0  # own frames not decided yet (a piece reads on until 0)
        self.waiting_own = 0  # own clouds waiting for their transform (likewise)
        self._pos: Pos = (-1, 0)  # the message being read
        self._ev = -1  # the step's index among its message's events
        self._slot = 0  # the slot's index in its step

    def _own(self, pos: Pos) -> bool:
        return self.owns is None or self.owns(pos)

    def _add_time(self, stage: str, seconds: float) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + seconds

    # ---------------------------------------------------------------------------- read
    def observe(self, m: Message) -> None:
        """A /tf, /tf_static or /odom message into the tf buffer (also one before --start)."""
        observe_tf(self.tf, m)

    def place(self, log_ns: int) -> None:
        """The next message read is logged at ``log_ns``: its place in the reading order."""
        t, k = self._pos
        self._pos = (log_ns, k + 1 if t == log_ns else 0)
        self._ev = -1

    def admit(self, m: Message) -> list[Event]:
        """The events a message makes (call :meth:`place` first): with target_frame a cloud
        waits (in arrival order, :class:`~scanfusion_cli.poses.TfWait`) until the buffer can
        place it at its stamp, at most DECIDE_LAG_S of log time; the clouds that waited long
        enough go before the message, those it places after it."""
        if self.waiting is None:
            self.observe(m)
            return [self.read(m, self._pos), *self._copy(m)]
        self.waiting.tick(m.log_time_ns)  # (before the message: a wait is at most that long)
        events = self._placed(self.waiting.ready())
        self.observe(m)
        if m.topic == self.lidar_topic:
            hdr = getattr(m.msg, "header", None)
            stamp = frame_stamp(m.msg, m.log_time_ns)
            frame = str(getattr(hdr, "frame_id", "")) if stamp is not None else self.target
            own = self._own(self._pos)
            self.waiting_own += own
            self.waiting.push((m._replace(msg=_own_data(m.msg)) if own else m, self._pos),
                              frame, m.log_time_ns if stamp is None else stamp, m.log_time_ns)
            events.extend(self._copy(m))
        else:
            events.append(self.read(m, self._pos))
        return events + self._placed(self.waiting.ready())

    def admit_rest(self) -> list[Event]:
        """At the end of the stream: the clouds still waiting (placed, or left out)."""
        self._pos, self._ev = END_POS, -1
        return [] if self.waiting is None else self._placed(self.waiting.ready(final=True))

    def _placed(self, released: list[Any]) -> list[Event]:
        out: list[Event] = []
        for p in released:
            m, pos = p.item
            self.waiting_own -= self._own(pos)
            if p.transform is None:  # pointcloud_to_laserscan drops such a cloud too
                if self._own(pos):
                    self.untransformed += 1
                    self.untransformed_first = self.untransformed_first or str(p.error)
                continue
            frame = str(getattr(getattr(m.msg, "header", None), "frame_id", ""))
            same = frame.lstrip("/") == self.target  # (an unreadable header: the frame says)
            out.append(self.read(m, pos, None if same else p.transform.matrix()))
        return out

    def read(self, m: Message, pos: Pos, transform: Any = None) -> Event:
        """A message as its event: a cloud's frame extracted (moved by ``transform``, a 4x4
        matrix into target_frame), a radar scan fixed, another message serialised."""
        if m.topic == self.lidar_topic:
            out = self.extract(m, transform) if self._own(pos) else None
            stamp = frame_stamp(m.msg, m.log_time_ns) if out is None else out.stamp_ns
            return LidarEvent(pos, m.log_time_ns, m.log_time_ns if stamp is None else stamp,
                              out)
        k = self.radar_index.get(m.topic)
        if k is not None:
            return self._read_radar(pos, k, m)
        return self._other(m, pos)

    def _copy(self, m: Message) -> list[Event]:
        """The copy of a LiDAR or radar message named by --passthrough (after its event)."""
        if m.topic not in self.plan.copied_inputs:
            return []
        return [self._other(m, self._pos)]

    def _other(self, m: Message, pos: Pos) -> OtherEvent:
        """A message copied to the output: serialised here (its bytes as they were where the
        input's encoding is the output's); another piece's is left as it is."""
        if not self._own(pos):
            return OtherEvent(pos, m.log_time_ns, m.topic, 0, "", b"", None)
        t0 = time.perf_counter()
        try:
            stamp, msgtype, data = passthrough(m.topic, m.msgtype, m.msg, m.log_time_ns,
                                               self.encode, raw=m.raw, encoding=m.encoding)
        except Bad as err:
            return OtherEvent(pos, m.log_time_ns, m.topic, 0, "", b"", err)
        self._add_time("write", time.perf_counter() - t0)
        return OtherEvent(pos, m.log_time_ns, m.topic, stamp, msgtype, data, None)
    def _read_radar(self, pos: Pos, k: int, m: Message) -> RadarEvent:
        """A radar message (LaserScan or PointCloud2) as /mpr_scan_fixed in the LiDAR's frame,
        by its mount in the tf buffer at its stamp (see :meth:`_radar_mount`)."""
        plan = self.plan
        t0 = time.perf_counter()
        frame = str(getattr(getattr(m.msg, "header", None), "frame_id", ""))
        stamp = frame_stamp(m.msg, m.log_time_ns) or m.log_time_ns
        mount, how, why = self._radar_mount(frame, stamp)
        try:
            if self.radars[k].msgtype == LASER_SCAN:
                pose = None if mount is None or how != "tf" else mount.planar()
                fixed = radar_scan(m.msg, m.log_time_ns, plan.config.fusion, plan.fixed_frame,
                                   None if pose is None else (pose.x, pose.y, pose.yaw))
                how = how if mount is not None else "parameters"
            elif mount is None:
                return RadarEvent(pos, m.log_time_ns, None, b"", None, frame, k, why, how)
            else:
                z_from = None
                if self.target:
                    z_from, _, why = self._radar_mount(frame, stamp, self.target)
                    if z_from is None:
                        return RadarEvent(pos, m.log_time_ns, None, b"", None, frame, k, why,
                                          how)
                ego = (self._ego_velocity(frame, stamp)
                       if plan.config.fusion.radar_doppler_gate > 0 else None)
                fixed = radar_cloud_scan(m.msg, m.log_time_ns, plan.config.fusion,
                                         float(plan.config.extract.min_point_range), mount,
                                         z_from, plan.fixed_frame, ego)
        except Bad as err:
            return RadarEvent(pos, m.log_time_ns, None, b"", err, frame, k)
        t1 = time.perf_counter()
        data = encode_scan(fixed, self.out) if self._own(pos) else b""
        self._add_time("radar", t1 - t0)
        self._add_time("write", time.perf_counter() - t1)
        return RadarEvent(pos, m.log_time_ns, fixed, data, None, frame, k, None, how)

    def _ego_velocity(self, frame: str, stamp_ns: int) -> Any:
        """(3,) m/s: the radar frame's velocity through its tree's root (odom), in its own
        frame, from the tf buffer over the EGO_DT_NS before the stamp (or before the newest
        transform read, when the stamp is past it); None where the tree holds no motion or
        cannot place the frame."""
        src = frame.lstrip("/")
        try:
            root = self.tf.root_of(src)
            if root == src or not self.tf.has_dynamic(root, src):
                return None
            t1 = min(stamp_ns, self.tf.newest_ns(root, src) or stamp_ns)
            a = self.tf.lookup(root, src, t1 - EGO_DT_NS)
            b = self.tf.lookup(root, src, t1)
        except PoseError:
            return None
        v_root = (b.translation - a.translation) / (EGO_DT_NS * 1e-9)
        return b.rotation.T @ v_root

    def _radar_mount(self, frame: str, stamp_ns: int, into: str | None = None
                     ) -> tuple[Any, str, str | None]:
        """(the transform radar frame -> ``into`` (default: the LiDAR's frame) at the stamp
        or None, 'same frame' / 'tf' / '', why there is none). A stamp past the transforms
        read so far (a mount on /tf published slower than the radar, or logged after it)
        takes the newest; frames the tree does not link have none."""
        from scanfusion_cli.poses import ExtrapolationError, Transform

        target = (into or self.plan.fixed_frame or "").lstrip("/")
        src = frame.lstrip("/")
        if not target or src == target or not src:
            return Transform.identity(), "same frame", None
        try:
            try:
                return self.tf.lookup(target, src, stamp_ns), "tf", None
            except ExtrapolationError:
                newest = self.tf.newest_ns(target, src)
                return self.tf.lookup(target, src, newest or stamp_ns), "tf", None
        except PoseError as err:
            return None, "", str(err)

    # ------------------------------------------------------------------------- extract
    def extract(self, m: Message, transform: Any = None) -> FrameOut:
        """A LiDAR message's four virtual scans (:func:`~.work.lidar_frame`)."""
        cfg = self.plan.config
        return lidar_frame(m.msg, log_ns=m.log_time_ns, topic=m.topic, packets=self.packets,
                           lidar_model=self.plan.options.lidar_model,
                           params=self.extract_params, out=self.out, transform=transform,
                           target_frame=cfg.sync.target_frame)

    # ---------------------------------------------------------------------------- step
    def step(self, ev: Event) -> None:
        """One event's state change: its slot written, the pairer told, the pairs decided
        now fused and written."""
        self._ev += 1
        self._slot = 0
        if isinstance(ev, LidarEvent):
            ok = self._on_lidar(ev)
        elif isinstance(ev, RadarEvent):
            ok = self._on_radar(ev)
        elif isinstance(ev, OtherEvent):
            ok = self._on_other(ev)
        elif isinstance(ev, EndEvent):
            self.end = ev
            return
        else:
            if self.radars:
                self.pair(final=True)
            return
        if ok and self.radars:
            self.pair()

    def _on_lidar(self, ev: LidarEvent) -> bool:
        out = ev.out
        if out is not None and out.bad is not None:
            self.write(ev.pos, LidarBadSlot(out))
            if not self.keep_going:
                self.stop = self._stop_text(out.bad)
            return False
        # (a phantom's slot too: every piece makes the same slots, in the same order)
        self.write(ev.pos, LidarSlot(ev.log_ns, FrameOut(None) if out is None
                                     else replace(out, scans=None)))
        if self.radars:
            if self._own(ev.pos):
                self.pending_own += 1
            self.pairer.add_lidar(Frame(ev.stamp_ns, (ev.pos, out),
                                        ev.log_ns if self.by_log else None))
        return True

    def _on_radar(self, ev: RadarEvent) -> bool:
        self.write(ev.pos, RadarSlot(ev))
        if ev.bad is not None or ev.fixed is None:
            if not self.keep_going and ev.bad is not None:
                self.stop = self._stop_text(ev.bad)
            return False
        self.seq += 1
        self.pairer.add_radar(ev.radar, ev.fixed,
                              ev.log_ns if self.by_log else ev.fixed.stamp_ns, self.seq)
        return True

    def _on_other(self, ev: OtherEvent) -> bool:
        self.write(ev.pos, OtherSlot(ev))
        if ev.bad is not None:
            if not self.keep_going:
                self.stop = self._stop_text(ev.bad)
            return False
        return True

    def _stop_text(self, err: Bad) -> str:
        return f"{self.plan.input}: {err}; --keep-going skips such messages"

    # ---------------------------------------------------------------------------- pair
    def pair(self, final: bool = False) -> None:
        """The frames decided now get their radar scan (several radars: per beam the nearest
        of their scans) and are fused, or written as unpaired."""
        for item, scans, dts, seqs in self.pairer.ready(final):
            pos, frame = item.data
            own = self._own(pos)
            self.pending_own -= own
            served = tuple(sc is not None for sc in scans)
            if not any(served):
                self.write(pos, UnpairedSlot())
                continue
            _, scan, merged = self._merged(scans, seqs, item.stamp_ns)
            dt_ns = max(dt for dt, ok in zip(dts, served, strict=True) if ok)
            out = self.fuse(frame, scan) if own else None
            if out is not None and out.bad is not None:
                if self.keep_going:  # the frame keeps its LiDAR scans, gets no fused ones
                    self.write(pos, FusedBadSlot(out))
                    continue
                if final:
                    self.final_stop = f"{self.plan.input}: {out.bad}"
                else:
                    self.stop = self._stop_text(out.bad)
                return
            self.write(pos, FusedSlot(item.stamp_ns, out, dt_ns, served, merged))

    def _merged(self, scans: tuple[Any, ...], seqs: tuple[int, ...], stamp_ns: int
                ) -> tuple[int, Scan, Scan | None]:
        """(id, scan, merged or None) of a frame's radar scans: one radar's scan as it is (its
        seq the id); several merged, once per combination of scans, under an id of its own."""
        from scanfusion_cli.fusion.radarcloud import merge_radar_scans

        if len(scans) == 1:
            return seqs[0], scans[0], None
        combo = tuple(seqs)
        hit = self.merges.get(combo)
        if hit is None:
            present = [sc for sc in scans if sc is not None]
            merged = merge_radar_scans(present, stamp_ns)
            self.merge_ids += 1
            hit = self.merges[combo] = (self.merge_ids, merged)
            if len(self.merges) > 256:
                del self.merges[next(iter(self.merges))]
        return hit[0], hit[1], hit[1]

    # ---------------------------------------------------------------------------- fuse
    def fuse(self, frame: FrameOut, radar: Scan) -> FusedOut:
        """A frame's fused scans with its radar partner (:func:`~.work.fuse_frame`)."""
        assert frame.scans is not None
        return fuse_frame(frame.scans, frame.stamp_ns, radar,
                          algorithms=self.plan.options.algorithms,
                          params=self.plan.config.fusion, out=self.out,
                          radar_pose=frame.radar_pose, target_frame=self.target)

    # --------------------------------------------------------------------------- write
    def write(self, owner: Pos, slot: Slot) -> None:
        """Hand a slot to the sink, under its key in the serial order."""
        key = (self._pos, self._ev, self._slot)
        self._slot += 1
        self.sink(owner, key, slot)

    # -------------------------------------------------------------------------- finish
    def partial(self, bag: Bag) -> str | None:
        """Why the run ended early (before the final pairing), as the serial run says it."""
        if self.stop is not None:
            return self.stop
        if self.end is not None and self.end.read_error is not None:
            return self.end.read_error
        if bag.stats.damage:
            return f"{self.plan.input}: {bag.stats.damage}"
        return None

    def damage(self, bag: Bag, tally: Tally) -> Damage:
        """The run's damage record (after the final step)."""
        partial = self.partial(bag) or self.final_stop
        notes = list(bag.stats.notes)
        if partial is None and bag.info.damage:
            notes.insert(0, bag.info.damage)
        signum = self.end.signum if self.end is not None and self.stop is None else None
        return Damage(partial=partial, interrupted=signum is not None, signal=signum,
                      skipped=tally.skipped + bag.stats.skipped,
                      skipped_chunks=bag.stats.skipped_chunks,
                      skipped_first=tally.skipped_first or bag.stats.skipped_first,
                      notes=tuple(notes))


def observe_tf(tf: TfBuffer, m: Message) -> None:
    """A /tf, /tf_static or /odom message into ``tf`` (any other message: nothing)."""
    if m.msgtype in PASSTHROUGH_TYPES:
        try:
            tf.add(m.msgtype, m.topic, m.msg)
        except PoseError:  # not ours to judge: the message passes through as it is
            pass


def mount_in_tf(tf: TfBuffer, lidar_frame: str | None, radar_frame: str | None
                ) -> tuple[float, float, float] | None:
    """(x, y, yaw) of the radar's frame in the LiDAR's by the tf tree; None when the frames
    are one, unknown, or the tree does not link them."""
    if not lidar_frame or not radar_frame or lidar_frame.lstrip("/") == radar_frame.lstrip("/"):
        return None
    try:
        mount = tf.relative(radar_frame, lidar_frame)
    except PoseError:  # a broken tree: the check is a hint, the run is fine
        return None
    return None if mount is None else (float(mount.x), float(mount.y), float(mount.yaw))


def _own_data(msg: Any) -> Any:
    """A LiDAR message with data of its own: a waiting cloud outlives the reader's buffer."""
    import copy

    import numpy as np

    own = copy.copy(msg)
    if hasattr(own, "packets"):  # VelodyneScan
        own.packets = [copy.copy(p) for p in own.packets]
        for p in own.packets:
            p.data = np.array(p.data)
    elif hasattr(own, "data"):
        own.data = np.array(own.data)
    return own


# ----------------------------------------------------------------------------- the loop
def latched(m: Message) -> bool:
    """/tf_static before the window: kept (a latched topic's messages hold for the whole bag)."""
    return bool(m.topic.endswith("tf_static") and m.msgtype == TF_MESSAGE)


def drive(loop: FrameLoop, messages: Iterable[Message], window_ns: tuple[int | None, int | None],
          stop: StopRequest | None, reader_error: type[Exception],
          done: Callable[[int], bool] | None = None) -> tuple[str | None, int | None, bool]:
    """Read, step and write the messages of the window: (the read error that ended it, the
    signal that stopped it, whether ``done(log_ns)`` ended it first: a piece whose own frames
    are all written)."""
    start_ns, end_ns = window_ns
    read_s = 0.0
    t0 = time.perf_counter()
    it: Iterator[Message] = iter(messages)
    try:
        for m in it:
            read_s += time.perf_counter() - t0
            if end_ns is not None and m.log_time_ns >= end_ns:
                break
            if done is not None and done(m.log_time_ns):
                return None, None, True
            if start_ns is not None and m.log_time_ns < start_ns and not latched(m):
                loop.observe(m)  # the poses before the window still place its first clouds
                t0 = time.perf_counter()
                continue
            loop.place(m.log_time_ns)
            for ev in loop.admit(m):
                loop.step(ev)
            if loop.stop is not None:
                break
            if stop is not None and stop.signum is not None:
                return None, stop.signum, False
            t0 = time.perf_counter()
    except reader_error as err:
        return str(err), None, False
    finally:
        loop._add_time("read", read_s)
        close = getattr(it, "close", None)
        if close is not None:
            close()
    return None, None, False


def finish_stream(loop: FrameLoop, read_error: str | None, signum: int | None) -> None:
    """After the stream: the clouds still waiting (target_frame), then the end."""
    for ev in loop.admit_rest():  # target_frame: the clouds still waiting, with what was read
        if loop.stop is not None:
            break
        loop.step(ev)
    if loop.stop is None:
        loop.step(EndEvent(read_error, signum))


def final_pairing(loop: FrameLoop) -> None:
    """The frames still waiting are paired with what has been read."""
    if loop._pos != END_POS:
        loop._pos, loop._ev = END_POS, -1
    loop.step(FinalEvent())
