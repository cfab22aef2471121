"""One run from its options to its result: :func:`run` plans it (topics, time window,
passthrough, the output's format), opens the bag and the writer, and drives
:class:`~.loop.FrameLoop` over the messages, in this process (:func:`run_serial`) or as pieces
in worker processes (:mod:`.segments`, ``jobs`` > 1), and handles signals."""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from scanfusion_cli import __version__
from scanfusion_cli.contract import (
    FUSED_KINDS,
    LASER_SCAN,
    LIDAR_SCAN_TOPICS,
    PASSTHROUGH_TYPES,
    RADAR_FIXED_TOPIC,
    RADARS_METADATA,
    RUN_METADATA,
    SIM_METADATA,
    TRUTH_PREFIX,
)
from scanfusion_cli.pipeline.loop import (
    FrameLoop,
    Output,
    RunPlan,
    drive,
    final_pairing,
    finish_stream,
    mount_in_tf,
)
from scanfusion_cli.pipeline.options import PipelineError, RunOptions
from scanfusion_cli.pipeline.result import RunResult
from scanfusion_cli.pipeline.work import OutputStyle
from scanfusion_cli.signals import StopRequest

Progress = Callable[[int, int], None]


def plan_run(inp: Path, out: Path, opts: RunOptions, bag: Any) -> RunPlan:
    """Check the options against the bag: topics, passthrough, window; the output's format
    and style."""
    from scanfusion_cli.io import TopicError
    from scanfusion_cli.io.writer import format_for

    given = opts.radar_topics if opts.fusing else ()
    try:
        lidar = bag.find_topic("lidar", opts.lidar_topic, exclude=given)
    except TopicError:
        if not given or opts.lidar_topic is not None:
            raise
        lidar = bag.find_topic("lidar", None)  # the radars named took the only cloud topic
    if lidar.name in given:
        raise PipelineError(f"{inp}: topic '{lidar.name}' is the LiDAR's ({lidar.msgtype}): "
                            f"a radar topic must be sensor_msgs/msg/LaserScan or a radar's "
                            f"sensor_msgs/msg/PointCloud2, another topic than the LiDAR's")
    radars: list[Any] = []
    if opts.fusing:
        try:
            for name in given or (None,):
                t = bag.find_topic("radar", name)
                if t.name not in (r.name for r in radars):
                    radars.append(t)
        except TopicError as err:
            if not given and "no radar topic" in str(err):
                raise PipelineError(
                    f"{err}: nothing to fuse with; name a PointCloud2 radar with "
                    f"--radar-topic, or `scanfusion extract` makes the LiDAR scans without "
                    f"radar"
                ) from err
            raise
    radar = radars[0] if radars else None
    namespace = opts.namespace
    if namespace is None and len(opts.algorithms) == 1:
        namespace = ""
    written = {*LIDAR_SCAN_TOPICS.values(), RADAR_FIXED_TOPIC,
               *(f for a in opts.algorithms for f in _fused(a, namespace))}
    passthrough = _passthrough(inp, opts, bag, written)
    info = bag.info
    window = opts.window_ns(info.start_ns)
    total = lidar.count
    if opts.start_s is not None or opts.end_s is not None:
        dur = info.duration_ns
        start = window[0] - info.start_ns if window[0] is not None else 0
        if start > dur:
            raise PipelineError(f"{inp}: --start {opts.start_s:g} s is after the bag's end: it "
                                f"is {dur * 1e-9:.3f} s long (from its first message)")
        end = dur + 1 if window[1] is None else min(window[1] - info.start_ns, dur + 1)
        total = round(lidar.count * (end - start) / (dur + 1))
    scan_time = opts.config.extract.scan_time or lidar_period(bag, lidar.name, lidar.count)
    fixed_frame = _first_frame_id(bag, lidar.name) if radar is not None else None
    e = opts.config.extract
    style = OutputStyle(format_for(out, opts.fmt), bool(e.use_inf), float(e.inf_epsilon))
    return RunPlan(inp, out, opts, lidar, radar, passthrough, namespace, window, total,
                   scan_time, fixed_frame, tuple(radars), style)


def _sim_record(inp: Path) -> dict[str, str] | None:
    """The input's ``scanfusion_sim`` record (sim/metadata.py), None without one or when it
    cannot be read (the run's own reading reports the damage). Read here without the
    simulator's import: `fuse` starts faster."""
    from scanfusion_cli.errors import ScanfusionError
    from scanfusion_cli.io.results import read_metadata

    try:
        return read_metadata(inp, SIM_METADATA)
    except (ScanfusionError, OSError):
        return None


def lidar_period(bag: Any, topic: str, count: int) -> float:
    """s: the period of ``topic`` in the bag, its messages' span over their count - 1 (from
    the bag's index; 0 when it has fewer than 2 messages or no span can be read)."""
    from scanfusion_cli.errors import ScanfusionError

    if count < 2:
        return 0.0
    try:
        first, last = bag.topic_spans()[topic]
    except (ScanfusionError, OSError, KeyError):
        return 0.0
    return max(0.0, (last - first) * 1e-9 / (count - 1))


def _first_frame_id(bag: Any, topic: str) -> str | None:
    """frame_id of the first message of ``topic`` (None when it cannot be read: the run itself
    then says why)."""
    from scanfusion_cli.errors import ScanfusionError

    gen = bag.messages([topic])
    try:
        m = next(iter(gen), None)
        if m is None:
            return None
        return str(m.msg.header.frame_id) or None
    except (ScanfusionError, AttributeError):
        return None
    finally:
        close = getattr(gen, "close", None)
        if close is not None:
            close()


def _fused(strategy: str, namespace: str | None) -> list[str]:
    from scanfusion_cli.contract import fused_topic

    return [fused_topic(strategy, k, namespace) for k in FUSED_KINDS]


def _passthrough(inp: Path, opts: RunOptions, bag: Any, written: set[str]
                 ) -> tuple[str, ...]:
    """The topics copied: by type (default: /tf, /tf_static, /odom and the ground-truth
    scans /truth/... of `simulate --over`), none, or the ones named (checked; the LiDAR and
    radar topics too: they are processed and also copied, for a viewer to show the cloud
    under the scans)."""
    from scanfusion_cli.io import ros2_store

    info = bag.info
    if opts.passthrough is None:
        return tuple(t.name for t in info.topics if (
            t.msgtype in PASSTHROUGH_TYPES or (t.name.startswith(TRUTH_PREFIX + "/") and
                                               t.msgtype == LASER_SCAN))
            and t.name not in written)
    known = ros2_store().types
    out = []
    for name in opts.passthrough:
        t = info.topic(name)
        if t is None:
            have = ", ".join(x.name for x in info.topics) or "none"
            raise PipelineError(f"{inp}: --passthrough {name}: no such topic; topics: {have}")
        if name in written:
            raise PipelineError(f"{inp}: --passthrough {name}: scanfusion writes that topic "
                                f"itself")
        if t.msgtype not in known:
            raise PipelineError(f"{inp}: --passthrough {name}: its type {t.msgtype} is no "
                                f"standard ROS 2 message type, which scanfusion cannot write")
        if name not in out:
            out.append(name)
    return tuple(out)


def _metadata(plan: RunPlan) -> dict[str, str]:
    return {
        "version": __version__,
        "input": plan.input.name,
        "lidar_topic": plan.lidar.name,
        "radar_topic": ",".join(r.name for r in plan.radar_list),
        "algorithms": ",".join(plan.options.algorithms),
        "namespace": "" if plan.namespace is None else plan.namespace,
        "config": json.dumps(plan.config.as_dict(), sort_keys=True),
    }


@contextlib.contextmanager
def open_output(plan: RunPlan, bag: Any) -> Iterator[Any]:
    """The run's writer, its metadata and topics declared (atomic: io.outputs)."""
    from scanfusion_cli.io import open_writer

    opts = plan.options
    with open_writer(plan.output, opts.fmt, force=opts.force, inputs=(plan.input,)) as writer:
        # the copied topics keep the input's QoS profiles / ROS 1 headers (io.qos)
        writer.use_profiles({t: p for t, p in bag.profiles().items()
                             if t in plan.passthrough})
        writer.metadata(RUN_METADATA, _metadata(plan))
        sim = _sim_record(plan.input)  # carried through: metrics/map check --scenario by it
        if sim is not None:
            writer.metadata(SIM_METADATA, sim)
        for topic in LIDAR_SCAN_TOPICS.values():
            writer.add_topic(topic, LASER_SCAN)
        if plan.radar:
            writer.add_topic(RADAR_FIXED_TOPIC, LASER_SCAN)
        for topic in plan.fused_topics:
            writer.add_topic(topic, LASER_SCAN)
        yield writer


def run(inp: Path, out: Path, opts: RunOptions, progress: Progress | None = None,
        handle_signals: bool = True) -> RunResult:
    """A whole run (see the package docstring for what it guarantees): in pieces on worker
    processes where :func:`~.segments.plan_pieces` finds that pays, else in this process."""
    from scanfusion_cli.io import open_bag
    from scanfusion_cli.pipeline import segments

    t_start = time.perf_counter()
    with open_bag(inp, lidar_model=opts.lidar_model) as bag:
        plan = plan_run(inp, out, opts, bag)
        pieces = segments.plan_pieces(plan, bag)
        if pieces is not None:
            try:
                return segments.run_parallel(plan, bag, pieces, progress, handle_signals,
                                             t_start)
            except segments.Fallback:  # a piece met damage: the serial run says what it is
                pass
        return run_serial(plan, bag, progress, handle_signals, t_start)


def run_serial(plan: RunPlan, bag: Any, progress: Progress | None, handle_signals: bool,
               t_start: float) -> RunResult:
    """The run in this process: read -> pair -> extract -> fuse -> write, message by message."""
    from scanfusion_cli.io import ReaderError

    with open_output(plan, bag) as writer, StopRequest(handle_signals) as stop:
        output = Output(plan, writer, progress)
        loop = FrameLoop(plan, lambda owner, key, slot: output.write(slot))
        read_error, signum, _ = drive(
            loop, bag.messages(plan.topics, skip_bad=plan.options.keep_going), plan.window_ns,
            stop, ReaderError)
        finish_stream(loop, read_error, signum)
        check_end(plan, bag, output, loop.partial(bag), loop.untransformed,
                  loop.untransformed_first)
        final_pairing(loop)
        if plan.radar_list:  # per radar: what metrics reads back
            writer.metadata(RADARS_METADATA, radars_record(output.radar_stats()))
    return output.result(damage=loop.damage(bag, output.tally),
                         mount=output.mount(mount_in_tf(loop.tf, output.tally.lidar_frame,
                                                        output.tally.radar_frame)),
                         untransformed=(loop.untransformed, loop.untransformed_first),
                         stage_seconds=loop.seconds, main_seconds=None, t_start=t_start,
                         jobs=1)


def check_end(plan: RunPlan, bag: Any, output: Output, partial: str | None,
              untransformed: int, untransformed_first: str | None) -> None:
    """After the stream: refuse a run without a frame (damage before the first, no cloud
    placed in target_frame, no radar scan placed, an empty window)."""
    from scanfusion_cli.io import ReaderError

    t = output.tally
    if partial is not None and not t.frames:
        raise ReaderError(f"{partial} (no LiDAR frame could be read before it)")
    if untransformed and not t.frames:
        raise PipelineError(f"{plan.input}: no cloud could be moved into target_frame "
                            f"'{plan.config.sync.target_frame}': {untransformed_first}")
    rt = t.per_radar
    if rt and not any(r.scans for r in rt) and any(r.unplaced for r in rt):
        first = next(r.unplaced_first for r in rt if r.unplaced)
        raise PipelineError(f"{plan.input}: no radar scan could be moved into the LiDAR's "
                            f"frame: {first}")
    if plan.window_ns != (None, None) and not t.frames and partial is None:
        raise PipelineError(_empty_window(plan, bag))


def radars_record(stats: Any) -> dict[str, str]:
    """The ``scanfusion_radars`` metadata record: per radar topic a JSON object (type, frame,
    mount, scans, served, missed, unplaced), in the order the radars were given."""
    return {r.topic: json.dumps({"msgtype": r.msgtype, "frame_id": r.frame_id or "",
                                 "mount": r.mount, "scans": r.scans, "served": r.served,
                                 "missed": r.missed, "unplaced": r.unplaced}, sort_keys=True)
            for r in stats}


def _empty_window(plan: RunPlan, bag: Any) -> str:
    o = plan.options
    end = "the end" if o.end_s is None else f"{o.end_s:g} s"
    return (f"{plan.input}: no LiDAR frame from {o.start_s or 0.0:g} s to {end} (the bag is "
            f"{bag.info.duration_ns * 1e-9:.3f} s long, from its first message)")
