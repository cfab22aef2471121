"""The parallel run (``jobs`` > 1): the bag cut into pieces by log time, each piece run by the
serial loop in a process that opens the bag itself, the pieces' slots written in the serial
order by the main process.

No cloud crosses a process boundary: a worker reads its piece's messages from the file (by the
readers' time ranges: the chunks outside are not read), decodes, extracts and fuses there, and
hands back only what is written (kilobytes a frame) and the counts, as slots under their keys
(:data:`~.loop.Key`). The main process merges the pieces' slots by key and writes them with
the serial run's :class:`~.loop.Output`: the file is byte for byte the serial run's.

A piece [a, b) reads from ``a - margin`` on (:data:`MARGIN_S` after ``sync_tolerance``): the
frames still waiting for a radar at ``a``, the radar scans they and the piece's first frames
pair with, the clouds waiting for their transform. Those messages are another piece's: a
phantom frame is paired but never extracted, and their slots are dropped. It reads on past
``b`` until its own frames are decided, then stops. Its tf buffer starts with every
/tf_static before the margin and :data:`TF_HISTORY_S` of /tf and /odom; a lookup that could have
needed an older sample (before the history, or a frame the history has not seen) makes the
piece run again with the tf history from the bag's start (:class:`HistoryTf`).

What the pieces cannot tell, the serial run does: a piece that meets damage, a message that
cannot be decoded or processed (with or without keep_going), a slot that cannot be sent,
makes the whole run start again in this process (:class:`Fallback`); packet inputs without a
time index (pcap), bags known to be damaged and bags too short to pay for a worker run serially
from the start. Exactness rests on the sensors' stamps keeping the order of the log within
the margin (as every driver's do).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from scanfusion_cli.contract import PASSTHROUGH_TYPES, TF_MESSAGE
from scanfusion_cli.pipeline.loop import (
    FrameLoop,
    FusedSlot,
    Key,
    LidarBadSlot,
    LidarSlot,
    OtherSlot,
    Output,
    Pos,
    RadarSlot,
    Slot,
    drive,
    final_pairing,
    finish_stream,
    mount_in_tf,
    observe_tf,
)
from scanfusion_cli.pipeline.pairing import DECIDE_LAG_S
from scanfusion_cli.poses import PoseError, TfBuffer

if TYPE_CHECKING:
    from scanfusion_cli.io import Bag, Message
    from scanfusion_cli.pipeline.loop import RunPlan
    from scanfusion_cli.pipeline.result import RunResult

#: s of log time a piece reads before its start, beyond sync_tolerance: the frames waiting for
#: their radar partner at most DECIDE_LAG_S, the clouds waiting for their transform as long,
#: and 0.5 s for the sensors' stamps jittering against the log.
MARGIN_S = DECIDE_LAG_S + 0.5
#: s of /tf and /odom a piece reads before its margin (the tf buffer's bracketing samples; a
#: lookup that needs older ones makes the piece read them all: HistoryTf).
TF_HISTORY_S = 1.0
#: LiDAR frames a piece holds at most: what the main process holds per piece in flight.
PIECE_FRAMES = 150
#: LiDAR frames a piece holds at least (its margins cost the reading of about 20 frames).
MIN_PIECE_FRAMES = 30
#: Pieces handed out (computing, queued, or done and not written) per process, beyond the
#: first one not written: what the main process holds stays flat in the bag's length.
WINDOW_PER_PROCESS = 3
#: A parallel run only for bags of at least this many LiDAR frames per process: starting a
#: worker (a fresh interpreter importing numpy and the package) costs about the CPU of this
#: many frames (docs/design_numbers.md, bench/design_numbers.py).
MIN_FRAMES_PER_WORKER = 100


class Fallback(Exception):
    """A piece met what only the serial run can say (damage, a bad message): run serially."""


class Piece(NamedTuple):
    """A time segment of the bag: the messages logged in [start_ns, end_ns) are its own (None:
    from the bag's start, to its end)."""

    number: int
    start_ns: int | None
    end_ns: int | None

    def owns(self, pos: Pos) -> bool:
        t = pos[0]
        return (self.start_ns is None or t >= self.start_ns) and \
            (self.end_ns is None or t < self.end_ns)


@dataclass
class PieceResult:
    """What a piece hands back: its own slots under their keys, in order, and its counts."""

    index: int
    records: list[tuple[Key, Slot]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    untransformed: int = 0
    untransformed_first: str | None = None
    #: why the serial run must say it instead (damage, a bad message), None: clean
    fallback: str | None = None
    #: the last piece: the radar's mount in the tf tree, per (LiDAR frame, radar frame) seen
    mounts: dict[tuple[str, str], tuple[float, float, float] | None] = field(
        default_factory=dict)
    cpu_s: float = 0.0
    history: bool = False  # it read the tf history from the bag's start
    suspect: bool = False  # a lookup may have needed more history than it read


# ---------------------------------------------------------------------------- the plan
def plan_pieces(plan: RunPlan, bag: Bag, processes: int | None = None) -> list[Piece] | None:
    """The pieces of a parallel run, or None: run serially (one job, a daemon process, a
    reader without time ranges, a damaged bag, too few frames to pay for the workers)."""
    import multiprocessing

    jobs = plan.options.jobs if processes is None else processes
    if jobs < 2 or multiprocessing.current_process().daemon:
        return None
    if getattr(bag, "supports_ranges", None) is False or bag.info.damage:
        return None
    frames = plan.total
    procs = min(jobs, frames // MIN_FRAMES_PER_WORKER)
    if procs < 2:
        return None
    first, last = plan.lidar.first_ns, plan.lidar.last_ns
    if first is None or last is None:
        spans = bag.topic_spans()
        if plan.lidar.name not in spans:
            return None
        first, last = spans[plan.lidar.name]
    lo, hi = plan.window_ns
    first = first if lo is None else max(first, lo)
    last = last if hi is None else min(last, hi)
    if last <= first:
        return None
    sizes = piece_sizes(frames, procs)
    if len(sizes) < 2:
        return None
    done, cuts = 0, []
    for k in sizes[:-1]:  # frames at an even rate over the LiDAR's span
        done += k
        cuts.append(first + (last - first) * done // frames)
    starts: list[int | None] = [None, *cuts]
    ends: list[int | None] = [*cuts, None]
    return [Piece(i, s, e) for i, (s, e) in enumerate(zip(starts, ends, strict=True))]


def piece_sizes(frames: int, processes: int) -> list[int]:
    """Frames per piece, guided: each piece 1 / (2 x processes) of the frames still to cut,
    within [MIN_PIECE_FRAMES, PIECE_FRAMES] (a last piece under the minimum joins the one
    before): large pieces first (few margins), small ones last (no process waits long for the
    last piece)."""
    sizes: list[int] = []
    left = frames
    while left > 0:
        k = min(left, PIECE_FRAMES, max(MIN_PIECE_FRAMES, math.ceil(left / (2 * processes))))
        sizes.append(k)
        left -= k
    if len(sizes) > 1 and sizes[-1] < MIN_PIECE_FRAMES:
        short = sizes.pop()
        sizes[-1] += short
    return sizes


# ---------------------------------------------------------------------------- a piece
class HistoryTf(TfBuffer):
    """A piece's tf buffer: notes when a lookup could have needed a sample older than the
    history it read (``truncated``): a frame it does not link, a stamp before an edge's first
    sample. The piece then runs again with the history from the bag's start."""

    def __init__(self, truncated: bool, **kw: Any) -> None:
        super().__init__(**kw)
        self.truncated = truncated
        self.suspect = False

    def _path(self, target: str, source: str) -> Any:
        try:
            return super()._path(target, source)
        except PoseError:
            if self.truncated:
                self.suspect = True
            raise

    def lookup_many(self, target: str, source: str, stamps_ns: Any) -> Any:
        res = super().lookup_many(target, source, stamps_ns)
        if self.truncated and not bool(np.all(res.ok)):
            earliest = int(np.min(np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))))
            up, down = super()._path(target, source)
            if any(not e.static and earliest < e.span()[0] - self.tolerance_ns
                   for e in (*up, *down)):
                self.suspect = True
        return res


def _tf_topics(plan: RunPlan, bag: Bag) -> tuple[list[str], list[str]]:
    """(the /tf_static topics, the other /tf and /odom topics) the run reads."""
    sensors = {t.name for t in (plan.lidar, *plan.radar_list)}
    static, dynamic = [], []
    for name in plan.topics:
        t = bag.info.topic(name)
        if name in sensors or t is None or t.msgtype not in PASSTHROUGH_TYPES:
            continue
        if name.endswith("tf_static") and t.msgtype == TF_MESSAGE:
            static.append(name)
        else:
            dynamic.append(name)
    return static, dynamic


class TfHistory:
    """Every /tf, /tf_static and /odom message before a time, in a tf buffer, as the serial run
    holds it there; kept per process and read on incrementally, as its pieces come in time
    order (a process that needed it once uses it for its later pieces too)."""

    def __init__(self) -> None:
        self.key: Any = None
        self.buffer: TfBuffer | None = None
        self.upto: int | None = None

    def at(self, plan: RunPlan, bag: Bag, t_ns: int) -> TfBuffer:
        """A copy of the buffer of every tf message the run reads logged before ``t_ns``."""
        import copy

        key = (str(plan.input), tuple(plan.topics))
        if self.key != key or self.buffer is None or (self.upto or 0) > t_ns:
            self.key, self.buffer, self.upto = key, TfBuffer(max_age_ns=10**10), None
        static, dynamic = _tf_topics(plan, bag)
        if static or dynamic:
            for m in read_range(bag, static + dynamic, plan.options.keep_going, self.upto,
                                t_ns):
                observe_tf(self.buffer, m)
        self.upto = t_ns
        return copy.deepcopy(self.buffer)


#: This process's tf history (:class:`TfHistory`), used once a piece needed it.
_HISTORY = TfHistory()
_HISTORY_USED: set[Any] = set()


def run_piece(plan: RunPlan, bag: Bag, piece: Piece, stop: Any = None) -> PieceResult:
    """One piece (in a worker, or in the main process): see the module docstring."""
    cpu = time.process_time()
    key = (str(plan.input), tuple(plan.topics))
    full = piece.start_ns is None or key in _HISTORY_USED
    res = _run_piece(plan, bag, piece, stop, history=full)
    if res.fallback is None and not full and res.suspect:
        _HISTORY_USED.add(key)
        res = _run_piece(plan, bag, piece, stop, history=True)
    res.cpu_s = time.process_time() - cpu
    return res


def _margin_start(plan: RunPlan, start_ns: int) -> int:
    """Where a piece starting at ``start_ns`` starts reading every topic."""
    return start_ns - int((MARGIN_S + plan.config.sync.sync_tolerance) * 1e9)


def _run_piece(plan: RunPlan, bag: Bag, piece: Piece, stop: Any, history: bool
               ) -> PieceResult:
    from scanfusion_cli.io import ReaderError

    res = PieceResult(piece.number, history=history)
    records = res.records
    own = piece.owns
    bad: list[str] = []

    def sink(owner: Pos, key: Key, slot: Slot) -> None:
        if own(owner):
            records.append((key, _light(slot)))
            why = _bad_slot(slot)
            if why is not None:
                bad.append(why)

    start = piece.start_ns
    kg = plan.options.keep_going
    stats0 = (bag.stats.skipped, bag.stats.damage, len(bag.stats.notes))
    tf: TfBuffer = HistoryTf(truncated=not history, max_age_ns=10**10)
    if start is None:
        messages = bag.messages(plan.topics, skip_bad=kg)
    else:
        m0 = _margin_start(plan, start)
        t_read = time.perf_counter()
        try:
            if history:
                tf = _HISTORY.at(plan, bag, m0)
            else:
                _recent_tf(plan, bag, tf, m0)
        except ReaderError as err:
            res.fallback = str(err)
            return res
        tf_read = time.perf_counter() - t_read
        messages = read_range(bag, plan.topics, kg, m0, None)
    loop = FrameLoop(plan, sink, owns=own, tf=tf)
    if start is not None:
        loop._add_time("read", tf_read)
    end = piece.end_ns

    def done(log_ns: int) -> bool:
        return (end is not None and log_ns >= end and loop.pending_own == 0
                and loop.waiting_own == 0)

    read_error, signum, finished = drive(loop, messages, plan.window_ns, stop, ReaderError,
                                         done)
    if signum is not None:
        res.fallback = "interrupted"
        return res
    if not finished:
        finish_stream(loop, read_error, None)
        final_pairing(loop)
    res.seconds = loop.seconds
    res.untransformed, res.untransformed_first = loop.untransformed, loop.untransformed_first
    st = bag.stats
    why = (read_error or loop.stop or loop.final_stop or (bad[0] if bad else None)
           or ("damage" if (st.skipped, st.damage, len(st.notes)) != stats0 else None))
    res.fallback = why
    res.suspect = isinstance(tf, HistoryTf) and tf.suspect
    if end is None or not finished:
        res.mounts = _mounts(loop, records)
    return res


def _recent_tf(plan: RunPlan, bag: Bag, tf: TfBuffer, m0: int) -> None:
    """Into ``tf``: every /tf_static before ``m0`` and the /tf and /odom of the TF_HISTORY_S
    before it."""
    static, dynamic = _tf_topics(plan, bag)
    kg = plan.options.keep_going
    for topics, since in ((static, None), (dynamic, m0 - int(TF_HISTORY_S * 1e9))):
        if topics:
            for m in read_range(bag, topics, kg, since, m0):
                observe_tf(tf, m)


def read_range(bag: Bag, topics: list[str], skip_bad: bool, start_ns: int | None,
               end_ns: int | None) -> Iterator[Message]:
    """The messages logged in [start_ns, end_ns) (None: open), in the bag's reading order: by
    the reader's time range where it has one, else the whole read filtered."""
    if getattr(bag, "supports_ranges", None) is not None:
        yield from bag.messages(topics, skip_bad=skip_bad, start_ns=start_ns, end_ns=end_ns)
        return
    gen = bag.messages(topics, skip_bad=skip_bad)
    try:
        for m in gen:
            if end_ns is not None and m.log_time_ns >= end_ns:
                return
            if start_ns is None or m.log_time_ns >= start_ns:
                yield m
    finally:
        close = getattr(gen, "close", None)
        if close is not None:
            close()


def _mounts(loop: FrameLoop, records: list[tuple[Key, Slot]]
            ) -> dict[tuple[str, str], tuple[float, float, float] | None]:
    """The radar mount in the piece's final tf buffer, for the frames the run may name."""
    lidar = {s.out.frame_id for _, s in records
             if isinstance(s, LidarSlot | LidarBadSlot) and s.out.frame_id}
    radar = {s.ev.frame_id or (s.ev.fixed.frame_id if s.ev.fixed is not None else "")
             for _, s in records if isinstance(s, RadarSlot)}
    return {(lf, rf): mount_in_tf(loop.tf, lf, rf) for lf in lidar for rf in radar
            if lf and rf}


def _bad_slot(slot: Slot) -> str | None:
    """Why a slot of a piece needs the serial run (a message that gave a Bad)."""
    if isinstance(slot, LidarBadSlot):
        return str(slot.out.bad)
    if isinstance(slot, RadarSlot | OtherSlot) and slot.ev.bad is not None:
        return str(slot.ev.bad)
    out = getattr(slot, "out", None)
    if isinstance(slot, FusedSlot) or out is None:
        return None
    bad = getattr(out, "bad", None)
    return None if bad is None else str(bad)


def _light(slot: Slot) -> Slot:
    """A slot as it travels: the scans' ``extra`` (caches, lines) left behind."""
    if isinstance(slot, RadarSlot) and slot.ev.fixed is not None:
        return RadarSlot(slot.ev._replace(fixed=replace(slot.ev.fixed, extra={})))
    if isinstance(slot, FusedSlot) and slot.merged is not None:
        return slot._replace(merged=replace(slot.merged, extra={}))
    return slot


# --------------------------------------------------------------------------- the merge
class Merger:
    """Writes the pieces' slots in key order, as soon as no piece still running can have a
    slot before them (piece i's slots all lie at or after its start)."""

    def __init__(self, output: Output, pieces: list[Piece]) -> None:
        self.output, self.pieces = output, pieces
        self.got: dict[int, PieceResult] = {}
        self.next = 0  # the first piece not merged yet
        self.buffer: list[tuple[Key, Slot]] = []
        self.results: list[PieceResult] = []

    def add(self, res: PieceResult) -> None:
        self.got[res.index] = res

    def write_ready(self) -> None:
        import heapq

        while self.next in self.got:
            res = self.got.pop(self.next)
            self.results.append(res)
            self.buffer = list(heapq.merge(self.buffer, res.records, key=lambda r: r[0]))
            res.records = []
            self.next += 1
            limit = self.pieces[self.next].start_ns if self.next < len(self.pieces) else None
            k = len(self.buffer) if limit is None else _first_at(self.buffer, limit)
            for _, slot in self.buffer[:k]:
                self.output.write(slot)
            del self.buffer[:k]

    def flush(self) -> None:
        """Write what the merged pieces still hold (an interrupt: the next piece never comes;
        their frames' fused scans are here)."""
        for _, slot in self.buffer:
            self.output.write(slot)
        self.buffer.clear()

    @property
    def complete(self) -> bool:
        return self.next == len(self.pieces)


def _first_at(records: list[tuple[Key, Slot]], t_ns: int) -> int:
    """The index of the first record whose message was logged at or after ``t_ns``."""
    lo, hi = 0, len(records)
    while lo < hi:
        mid = (lo + hi) // 2
        if records[mid][0][0][0] < t_ns:
            lo = mid + 1
        else:
            hi = mid
    return lo


# ------------------------------------------------------------------------ the whole run
def run_parallel(plan: RunPlan, bag: Bag, pieces: list[Piece], progress: Any,
                 handle_signals: bool, t_start: float) -> RunResult:
    """The run in pieces: workers compute them (the main process one too, when it would
    otherwise wait), the main process merges and writes. Raises Fallback (nothing written)."""
    from scanfusion_cli.contract import RADARS_METADATA
    from scanfusion_cli.pipeline.result import Damage
    from scanfusion_cli.pipeline.runner import check_end, open_output, radars_record
    from scanfusion_cli.pipeline.workers import PiecePool
    from scanfusion_cli.signals import StopRequest

    processes = min(plan.options.jobs, len(pieces))
    main_s: dict[str, float] = {}

    def add(stage: str, t0: float) -> None:
        main_s[stage] = main_s.get(stage, 0.0) + time.perf_counter() - t0

    with open_output(plan, bag) as writer, StopRequest(handle_signals) as stop, \
            PiecePool(plan, processes - 1) as pool:
        output = Output(plan, writer, progress)
        merger = Merger(output, pieces)
        todo = list(reversed(pieces))
        signum = None
        window = WINDOW_PER_PROCESS * processes  # pieces out beyond the first not merged
        # the first piece is this process's own: the merge starts with it, and the workers
        # take the next ones meanwhile
        mine = todo.pop() if pool.workers else None
        while not merger.complete:
            while todo and pool.idle and todo[-1].number < merger.next + window:
                pool.send(todo.pop())
            if stop.signum is not None:
                signum = stop.signum
                break
            t0 = time.perf_counter()
            ahead = bool(todo) and todo[-1].number < merger.next + window
            if mine is not None or (ahead and not pool.ready()):  # computed here
                piece = mine if mine is not None else todo.pop()
                mine = None
                res = run_piece(plan, bag, piece, stop)
                add("pieces", t0)
                results = [res]
            else:
                results = pool.wait()
                add("wait", t0)
                while pool.lost:  # a worker died or failed: computed here
                    t1 = time.perf_counter()
                    results.append(run_piece(plan, bag, pool.lost.pop(), stop))
                    add("pieces", t1)
                    if results[-1].fallback == "interrupted":
                        break
                if not results and not pool.busy and todo:  # no worker left: all here
                    t1 = time.perf_counter()
                    results.append(run_piece(plan, bag, todo.pop(), stop))
                    add("pieces", t1)
            if results and results[-1].fallback == "interrupted":
                signum = stop.signum
                break
            for res in results:
                if res.fallback is not None:
                    raise Fallback(res.fallback)
                merger.add(res)
            t0 = time.perf_counter()
            writes0 = output.seconds
            merger.write_ready()
            main_s["merge"] = main_s.get("merge", 0.0) + (time.perf_counter() - t0
                                                          - (output.seconds - writes0))
        merger.flush()
        stages: dict[str, float] = {}
        untransformed, first = 0, None
        cpu = 0.0
        for res in merger.results:
            for k, v in res.seconds.items():
                stages[k] = stages.get(k, 0.0) + v
            untransformed += res.untransformed
            first = first or res.untransformed_first
            cpu += res.cpu_s
        check_end(plan, bag, output, None, untransformed, first)
        if plan.radar_list:
            writer.metadata(RADARS_METADATA, radars_record(output.radar_stats()))
    main_s["write"] = output.seconds
    t = output.tally
    mounts = merger.results[-1].mounts if merger.results else {}
    mount = output.mount(mounts.get((t.lidar_frame or "", t.radar_frame or "")))
    damage = Damage(interrupted=signum is not None, signal=signum,
                    notes=tuple(bag.stats.notes))
    return output.result(damage=damage, mount=mount,
                         untransformed=(untransformed, first), stage_seconds=stages,
                         main_seconds=main_s, t_start=t_start, jobs=processes)

