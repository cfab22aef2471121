"""The main job: stream a bag's frames through read -> pair -> extract -> fuse -> write.

:func:`fuse` is the library call behind `scanfusion fuse`; :func:`extract` behind
`scanfusion extract` (the LiDAR half only, no radar needed). Both take the fields of
:class:`RunOptions` as keywords, return a :class:`RunResult` and print nothing. Memory is
constant in the bag's length: only the frames waiting for their radar partner (at most
``sync_tolerance`` plus :data:`DECIDE_LAG_S` of LiDAR time) and the jobs in flight are held.

Per message, in log-time order (:mod:`.loop` has the steps, :class:`~.loop.FrameLoop`'s
methods read, extract, pair, fuse and write, and :class:`~.loop.Output` writes and counts):

1. a LiDAR message (PointCloud2, or VelodyneScan packets decoded) -> Cloud -> the four virtual
   scans (written at once, stamped with the cloud's header stamp, the log time when that is 0);
2. a radar LaserScan -> Scan -> /mpr_scan_fixed (written at the radar's stamp), kept for pairing;
3. a LiDAR frame is paired, once no closer radar scan can still arrive, with the radar scan
   nearest in time within ``sync_tolerance``, by header stamps or, with ``sync_clock=log``, by
   the times the bag logged them (sensors stamping with different clocks; the result's
   ``pairing.clock_skew_s`` shows when that is so); each strategy then fuses its three LiDAR
   scans with it; frames with no partner are counted, their LiDAR scans written, no fused scan;
4. the other topics pass through (by default /tf, /tf_static and /odom, so the output alone can
   be mapped and evaluated; ``passthrough`` names others, () none). /tf, /tf_static and /odom
   also fill a tf buffer (:class:`scanfusion_cli.poses.TfBuffer`, the last 10 s, those before
   the time window too) for the radar-mount check and ``target_frame``.

``target_frame`` (pointcloud_to_laserscan's): a cloud is moved into that frame at its stamp
before step 1, its scans carry that frame, and the radar (turned into the cloud's frame by
MPR_Version and Rotation_calibration) is re-expressed in it for the fusion; /mpr_scan_fixed
stays in the cloud's frame. In a bag the /tf of a stamp may come after the cloud: the cloud
waits, in arrival order (:class:`scanfusion_cli.poses.TfWait`), until every transform on the
way has a sample at or after its stamp, at most :data:`DECIDE_LAG_S` of log time; a cloud still
without one is left out and counted (``scans.untransformed``), and a run where none could be
placed fails with the reason.

Time window (``start_s``, ``end_s``): seconds from the bag's first message, by log time, as
``ros2 bag play --start-offset``: a message logged at exactly the start is in, one at exactly
the end is out (so windows [0, 10) and [10, 20) split a bag without overlap). /tf_static
messages before the window are kept (a latched topic holds for the whole bag). A start after
the bag's last message is refused, as is a window without a LiDAR frame.

Jobs (``jobs``): with N > 1 the bag is cut by log time into pieces (:mod:`.segments`), which
N processes compute (N - 1 workers that each open the bag themselves, and this process when it
would otherwise wait): each runs this same loop over its piece and margins and hands back only
what is written, which this process merges in the serial order and writes. The output is byte
for byte the one of ``jobs=1``; a piece that meets damage or a bad message makes the whole run
serial (so damage is reported as above). Bags of fewer than
:data:`~.segments.MIN_FRAMES_PER_WORKER` LiDAR frames per process, packet files without a time
index and damaged bags run in this process.

A damaged bag (a read error in the middle, a message that cannot be decoded or processed)
stops the stream: the output is completed with everything before the damage and the result says
where it stopped (``damage.partial``). With ``keep_going`` undecodable messages and damaged chunks
are skipped and counted instead (``damage.skipped``; the result is partial too, since they are
missing).

Interrupts (``handle_signals``, on by default in the main thread): the first SIGINT (Ctrl-C),
SIGTERM or SIGHUP makes the loop stop after the message in hand; the frames still waiting for
their radar partner are fused with what has been read, and the output is completed: a valid file
holding every frame read so far, each with all its scans (``damage.interrupted``,
``damage.signal``). A second signal, or a KeyboardInterrupt raised some other way, abandons the
output: no file is left, neither under its name nor as a temporary. An error writing the output
(disk full) likewise leaves no file.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from scanfusion_cli.config import Config
from scanfusion_cli.pipeline.options import PipelineError, RunOptions, default_jobs
from scanfusion_cli.pipeline.result import RunResult
from scanfusion_cli.pipeline.runner import Progress, run

__all__ = ["PipelineError", "Progress", "RunOptions", "RunResult", "default_jobs", "extract",
           "fuse"]


def fuse(input_path: str | Path, output_path: str | Path, options: RunOptions | None = None,
         *, algorithms: tuple[str, ...] | None = None, progress: Progress | None = None,
         handle_signals: bool = True, **fields: Any) -> RunResult:
    """Fuse a bag: the four LiDAR scans, /mpr_scan_fixed and three fused scans per strategy.

    ``options`` and ``fields`` (any of :class:`RunOptions`' fields, e.g. ``config=``,
    ``force=True``, ``jobs=2``; they win over ``options``) say how. algorithms: strategies to
    run (default: ``config.sync.Fusion_Algorithm``). jobs: 1 unless given (the command line's
    default is :func:`default_jobs`).
    namespace: the prefix of the fused topics; default ``/<strategy>/``, or the plain names of
    the document when a single strategy runs. progress(frames done, frames expected) is called
    as frames are written. Raises ScanfusionError subclasses for bad input; a damaged bag or an
    interrupt ends the run early with a complete output (see the result's ``damage`` and the
    module docstring; ``handle_signals=False`` leaves the signals alone: a KeyboardInterrupt
    then abandons the output).
    """
    opts = _options(options, fields)
    algs = _resolve_algorithms(opts.config, algorithms if algorithms is not None
                               else (opts.algorithms or None))
    opts = replace(opts, algorithms=algs)
    return run(Path(input_path), Path(output_path), opts, progress, handle_signals)


def extract(input_path: str | Path, output_path: str | Path, options: RunOptions | None = None,
            *, progress: Progress | None = None, handle_signals: bool = True,
            **fields: Any) -> RunResult:
    """The LiDAR half only: the four virtual 2D scans of every cloud (no radar needed).
    Options as for :func:`fuse` (algorithms, radar_topic and namespace do not apply)."""
    opts = replace(_options(options, fields), algorithms=())
    return run(Path(input_path), Path(output_path), opts, progress, handle_signals)


def _options(options: RunOptions | None, fields: dict[str, Any]) -> RunOptions:
    if fields.get("config") is None:
        fields.pop("config", None)
    if options is None:
        return RunOptions(**fields)
    return replace(options, **fields) if fields else options


def _resolve_algorithms(cfg: Config, algorithms: tuple[str, ...] | None) -> tuple[str, ...]:
    from scanfusion_cli.config import ALGORITHMS

    algs = cfg.sync.algorithms if algorithms is None else algorithms
    for a in algs:
        if a not in ALGORITHMS:
            raise PipelineError(f"unknown algorithm '{a}': choose from {', '.join(ALGORITHMS)}")
    if not algs:
        raise PipelineError("no fusion algorithm to run: choose from " + ", ".join(ALGORITHMS))
    return tuple(algs)
