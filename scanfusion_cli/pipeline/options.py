"""The options of one `fuse` or `extract` run: :class:`RunOptions`, one frozen record for both."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

from scanfusion_cli.config import Config
from scanfusion_cli.errors import ScanfusionError


class PipelineError(ScanfusionError):
    """The pipeline cannot run on this input or with these options (e.g. no radar topic for
    `fuse`, a time window outside the bag)."""


def default_jobs() -> int:
    """The cores this process may use (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def window_problem(start_s: float | None, end_s: float | None) -> str | None:
    """What is wrong with the time window --start/--end (seconds from a bag's first message;
    None for an open side), or None: each a finite number >= 0, the end after the start."""
    for name, v in (("--start", start_s), ("--end", end_s)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            return (f"{name} must be a finite number of seconds >= 0 (from the bag's first "
                    f"message), got {v}")
    if start_s is not None and end_s is not None and end_s <= start_s:
        return f"--end {end_s:g} s must be after --start {start_s:g} s"
    return None


def window_ns(bag_start_ns: int, start_s: float | None, end_s: float | None
              ) -> tuple[int | None, int | None]:
    """The log times (ns) of the window [start, end) given in seconds from the bag's first
    message at ``bag_start_ns``; None for an open side. The one rule: a message logged at
    exactly the start is in, one at exactly the end is out (:func:`in_window`)."""
    def at(s: float | None) -> int | None:
        return None if s is None else bag_start_ns + round(s * 1e9)

    return at(start_s), at(end_s)


def in_window(log_ns: int, bag_start_ns: int, start_s: float | None, end_s: float | None
              ) -> bool:
    """Whether a message logged at ``log_ns`` lies in the window of :func:`window_ns`."""
    lo, hi = window_ns(bag_start_ns, start_s, end_s)
    return (lo is None or log_ns >= lo) and (hi is None or log_ns < hi)


@dataclass(frozen=True, slots=True)
class RunOptions:
    """Everything a run needs besides its input and output paths.

    algorithms: the strategies to fuse with; () runs `extract` (the LiDAR half, no radar).
    namespace: prefix of the fused topics (None: ``/<strategy>/``; "": the document's names).
    fmt: output format (None: by the output's suffix). force: replace an existing output.
    keep_going: skip undecodable messages and damaged chunks instead of stopping.
    lidar_model: decode raw packets as this model whatever their model byte says.
    jobs: processes for the frames (1: all in this one; N: N - 1 workers and this process, in
        pieces of the bag: pipeline.segments; the output is the same).
    start_s, end_s: the time window, seconds from the bag's first message (its log time):
        a message logged at exactly ``start_s`` is in, one at exactly ``end_s`` is out.
    radar_topic: a topic, a tuple of them (several radars: per LiDAR frame each one's scan
        nearest in time within sync_tolerance, merged per beam by the nearest return), or None.
    passthrough: the other topics copied to the output; None: those of
        :data:`PASSTHROUGH_TYPES` (/tf, /tf_static, /odom) and the LaserScan topics under
        :data:`TRUTH_PREFIX` (the ground truth of `simulate --over`), () none.
    """

    config: Config = field(default_factory=Config)
    algorithms: tuple[str, ...] = ()
    lidar_topic: str | None = None
    #: one radar topic, several (LaserScan and PointCloud2 mixed), or None: found by type
    radar_topic: str | tuple[str, ...] | None = None
    namespace: str | None = None
    fmt: str | None = None
    force: bool = False
    keep_going: bool = False
    lidar_model: str | None = None
    jobs: int = 1
    start_s: float | None = None
    end_s: float | None = None
    passthrough: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.jobs, int) or isinstance(self.jobs, bool) or self.jobs < 1:
            raise PipelineError(f"--jobs must be at least 1 (worker processes), got {self.jobs}")
        problem = window_problem(self.start_s, self.end_s)
        if problem:
            raise PipelineError(problem)

    @property
    def radar_topics(self) -> tuple[str, ...]:
        """The radar topics given (() : the one LaserScan topic is found by type)."""
        if self.radar_topic is None:
            return ()
        if isinstance(self.radar_topic, str):
            return (self.radar_topic,)
        return tuple(self.radar_topic)

    @property
    def fusing(self) -> bool:
        """`fuse` (True) or `extract` (False)."""
        return bool(self.algorithms)

    def window_ns(self, bag_start_ns: int) -> tuple[int | None, int | None]:
        """The window's log times (ns): [start, end), None for an open side."""
        return window_ns(bag_start_ns, self.start_s, self.end_s)
