"""The pieces of a parallel run (pipeline/segments.py): how a bag is cut, what a piece owns,
how the merge orders the pieces' slots, and what a piece reads beyond its own messages."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from scanfusion_cli.io import open_bag
from scanfusion_cli.pipeline import segments
from scanfusion_cli.pipeline.loop import END_POS, LidarSlot, UnpairedSlot
from scanfusion_cli.pipeline.options import RunOptions
from scanfusion_cli.pipeline.runner import plan_run
from scanfusion_cli.pipeline.work import FrameOut
from tests.helpers.bagfactory import STAMP0, write_bag
from tests.pipeline.test_workers import MS, run_with_poses


def _plan(bag_path: Path, tmp: Path, **kw: Any) -> tuple[Any, Any]:
    bag = open_bag(bag_path)
    opts = RunOptions(algorithms=("heuristic",), **kw)
    return plan_run(bag_path, tmp / "o.mcap", opts, bag), bag


@pytest.fixture(scope="module")
def bag250(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("seg")
    return write_bag(d / "in.mcap", "mcap", run_with_poses(250, radar_every=2))


def test_piece_sizes() -> None:
    """Guided: 1/(2 x processes) of what is left, within [30, 150] frames, a short last piece
    joined to the one before."""
    assert segments.piece_sizes(250, 2) == [63, 47, 35, 30, 30, 45]
    assert segments.piece_sizes(600, 2) == [150, 113, 85, 63, 48, 36, 30, 30, 45]
    assert segments.piece_sizes(6000, 16)[:3] == [150, 150, 150]
    for frames, procs in ((200, 2), (601, 3), (6000, 16), (31, 2)):
        sizes = segments.piece_sizes(frames, procs)
        assert sum(sizes) == frames and max(sizes) <= 150
        assert min(sizes) >= 30 or len(sizes) == 1


def test_the_cut(tmp_path: Path, bag250: Path) -> None:
    """250 frames, 2 processes: 100 frames per process at least, so 2 processes; the pieces of
    piece_sizes, cut at an even rate over the LiDAR's span; the first owns everything before
    its end, the last everything after its start, and a message logged exactly at a cut
    belongs to the later piece."""
    plan, bag = _plan(bag250, tmp_path, jobs=2)
    with bag:
        pieces = segments.plan_pieces(plan, bag)
    assert pieces is not None and len(pieces) == 6
    first, last = STAMP0, STAMP0 + 249 * 100 * MS
    cum = [63, 110, 145, 175, 205]
    cuts = [first + (last - first) * c // 250 for c in cum]
    assert [p.start_ns for p in pieces] == [None, *cuts]
    assert [p.end_ns for p in pieces] == [*cuts, None]
    c = cuts[0]
    assert not pieces[0].owns((c, 0)) and pieces[1].owns((c, 0))
    assert pieces[0].owns((c - 1, 5)) and not pieces[1].owns((c - 1, 0))
    assert pieces[0].owns((-(2**62), 0)) and pieces[5].owns(END_POS)
    # every place belongs to exactly one piece
    for t in (first - 10**9, *cuts, c + 1, last, last + 10**9):
        assert sum(p.owns((t, 0)) for p in pieces) == 1


def test_when_the_run_stays_serial(tmp_path: Path, bag250: Path) -> None:
    plan, bag = _plan(bag250, tmp_path, jobs=1)
    with bag:
        assert segments.plan_pieces(plan, bag) is None  # one job
        assert segments.plan_pieces(plan, bag, processes=3) is not None
        # 250 frames: 3 processes would have 83 each, under MIN_FRAMES_PER_WORKER: 2 run
        pieces = segments.plan_pieces(plan, bag, processes=3)
        assert pieces is not None and len(pieces) == len(segments.piece_sizes(250, 2))
    short = write_bag(tmp_path / "short.mcap", "mcap", run_with_poses(150))
    plan, bag = _plan(short, tmp_path, jobs=2)
    with bag:
        assert segments.plan_pieces(plan, bag) is None  # 75 frames per process


def test_a_window_is_cut_within_itself(tmp_path: Path, bag250: Path) -> None:
    """--start 2 --end 24 (220 frames): the pieces cut the LiDAR's span inside the window."""
    plan, bag = _plan(bag250, tmp_path, jobs=2, start_s=2.0, end_s=24.0)
    with bag:
        t0 = bag.info.start_ns
        pieces = segments.plan_pieces(plan, bag)
    assert pieces is not None
    lo, hi = t0 + 2 * 10**9, t0 + 24 * 10**9
    cuts = [p.start_ns for p in pieces[1:]]
    assert all(lo < c < hi for c in cuts) and cuts == sorted(cuts)


def _slot(stamp: int) -> LidarSlot:
    return LidarSlot(stamp, FrameOut(None, stamp_ns=stamp))


class _Out:
    def __init__(self) -> None:
        self.written: list[Any] = []

    def write(self, slot: Any) -> None:
        self.written.append(slot)


def test_the_merge_writes_in_key_order_once_no_piece_can_come_before() -> None:
    """Piece 0's slots reach past piece 1's start (its last frames decided there): the merge
    interleaves them with piece 1's by key, and holds back what piece 2 could still precede."""
    pieces = [segments.Piece(0, None, 100), segments.Piece(1, 100, 200),
              segments.Piece(2, 200, None)]
    out = _Out()
    m = segments.Merger(out, pieces)  # type: ignore[arg-type]
    r0 = segments.PieceResult(0, records=[(((10, 0), 0, 0), _slot(10)),
                                          (((100, 0), 0, 1), UnpairedSlot()),
                                          (((150, 2), 1, 0), _slot(11))])
    r1 = segments.PieceResult(1, records=[(((100, 0), 0, 0), _slot(100)),
                                          (((150, 2), 0, 0), _slot(150)),
                                          (((210, 0), 0, 0), _slot(160))])
    m.add(r1)
    m.write_ready()
    assert out.written == []  # piece 0 first
    m.add(r0)
    m.write_ready()
    assert out.written == [_slot(10), _slot(100), UnpairedSlot(), _slot(150), _slot(11)]
    assert [k for k, _ in m.buffer] == [((210, 0), 0, 0)]  # piece 2 may come before it
    m.add(segments.PieceResult(2, records=[(((200, 0), 0, 0), _slot(200))]))
    m.write_ready()
    assert out.written[-2:] == [_slot(200), _slot(160)] and m.complete and not m.buffer


def test_a_piece_reads_its_margins_and_keeps_its_own(tmp_path: Path, bag250: Path) -> None:
    """A middle piece: its own frames only (each once), every one paired (it read on past its
    end until they were decided), its first frames paired with a radar scan read in its
    margin before its start; the pieces' frames together are the bag's."""
    plan, bag = _plan(bag250, tmp_path, jobs=2)
    with bag:
        pieces = segments.plan_pieces(plan, bag)
        assert pieces is not None
        results = [segments.run_piece(plan, bag, p) for p in pieces]
    stamps = []
    for p, r in zip(pieces, results, strict=True):
        assert r.fallback is None
        own = [s.out.stamp_ns for _, s in r.records if isinstance(s, LidarSlot)]
        assert all(p.owns((t, 0)) for t in own)
        fused = [s for _, s in r.records if type(s).__name__ == "FusedSlot"]
        assert len(fused) == len(own)  # every own frame paired, none of another piece's
        stamps += own
    assert stamps == [STAMP0 + i * 100 * MS for i in range(250)]
