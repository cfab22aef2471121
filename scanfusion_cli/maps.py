"""Occupancy maps from a scan topic and the bag's poses (document Fig. 14), and a figure of
merit against the true walls of a simulated scene.

The map is built with known poses (the bag's /tf or /odom), not by SLAM: it shows what a scan
topic would put into a map, free of any SLAM front end's own errors. Each beam marks the cells
it passes as free and its end cell as hit; a cell is occupied when it was hit at least
``min_hits`` times and hit in at least half of the passes that reached it.

Figure of merit (``spike_share``): the share of occupied cells farther than ``tol`` from any true
wall or box edge. Spikes and outliers (radar multipath, smoke) raise it; a clean map is near 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from scanfusion_cli.errors import ScanfusionError
from scanfusion_cli.io import open_bag, scan_from_msg
from scanfusion_cli.io.results import ResultReader
from scanfusion_cli.poses import PoseTrack, TfCollector, to_frame

F64 = npt.NDArray[np.float64]


#: Largest map built (4000 x 4000: 200 m square at 5 cm), about 1 GB while it is counted.
MAX_MAP_CELLS = 16_000_000


class MapError(ScanfusionError):
    """A map cannot be built (no such topic, no poses)."""


@dataclass(frozen=True, slots=True)
class OccupancyMap:
    """hits, passes: (H, W) int32 counts; cell (i, j) spans origin + (j, i) * res, metres."""

    topic: str
    res: float
    origin: tuple[float, float]
    hits: npt.NDArray[np.int32]
    passes: npt.NDArray[np.int32]
    frames: int
    min_hits: int = 2
    #: None for a whole file; else where it is damaged and what was read (see
    #: :class:`scanfusion_cli.io.results.ResultReader`): the map holds the scans before it
    damage: str | None = None

    @property
    def occupied(self) -> npt.NDArray[np.bool_]:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = self.hits / np.maximum(self.passes, 1)
        return np.asarray((self.hits >= self.min_hits) & (ratio >= 0.5))

    @property
    def free(self) -> npt.NDArray[np.bool_]:
        return np.asarray((self.passes > 0) & ~self.occupied)

    def cell_centres(self, mask: npt.NDArray[np.bool_]) -> F64:
        i, j = np.nonzero(mask)
        return np.column_stack((self.origin[0] + (j + 0.5) * self.res,
                                self.origin[1] + (i + 0.5) * self.res))


def _collect(path: Path, topic: str, max_range: float,
             progress: Callable[[int, int], None] | None = None
             ) -> tuple[list[F64], list[tuple[float, float]], str | None]:
    with open_bag(path) as bag:
        reader = ResultReader(bag)
        t = bag.info.topic(topic)
        if t is None:
            names = ", ".join(x.name for x in bag.info.topics if x.msgtype.endswith("LaserScan"))
            raise MapError(f"{path}: no topic '{topic}'; scan topics: {names or 'none'}")
        if t.msgtype != "sensor_msgs/msg/LaserScan":
            names = ", ".join(x.name for x in bag.info.topics if x.msgtype.endswith("LaserScan"))
            raise MapError(f"{path}: topic '{topic}' is {t.msgtype}, not a LaserScan topic; "
                           f"scan topics: {names or 'none'}")
        tf_topics = [x.name for x in bag.info.topics
                     if x.msgtype in ("tf2_msgs/msg/TFMessage", "nav_msgs/msg/Odometry")]
        if not tf_topics:
            raise MapError(f"{path}: no /tf or /odom: a map needs the poses of the scans")
        tf = TfCollector()
        for m in reader.messages(tf_topics):
            tf.add(m.msgtype, m.topic, m.msg)
        ends: list[F64] = []
        origins: list[tuple[float, float]] = []
        track: PoseTrack | None = None
        for m in reader.messages([topic]):
            scan = scan_from_msg(m.msg)
            if track is None:
                track = tf.sensor_track(scan.frame_id)
                if track is None:
                    raise MapError(f"{path}: no pose links frame '{scan.frame_id}' to odometry")
            r = scan.ranges
            ok = np.isfinite(r) & (r <= max_range)
            a = scan.angles[ok]
            pts = np.column_stack((r[ok] * np.cos(a), r[ok] * np.sin(a))).astype(np.float64)
            x, y, _ = track.at(scan.stamp_ns)
            ends.append(to_frame(track, scan.stamp_ns, pts))
            origins.append((float(x), float(y)))
            if progress is not None:
                progress(len(ends), 2 * t.count)
        damage = reader.damage
    return ends, origins, damage


def build_map(path: str | Path, topic: str, *, res: float = 0.05, max_range: float = 30.0,
              min_hits: int = 2, progress: Callable[[int, int], None] | None = None
              ) -> OccupancyMap:
    """The occupancy counts of ``topic`` over the whole bag (see the module docstring); of a
    damaged bag (cut short), over the scans before the damage (:attr:`OccupancyMap.damage`).
    ``progress(done, total)`` counts steps, two per scan (read, then drawn into the map)."""
    if not (res > 0 and math.isfinite(res)):
        raise MapError(f"map resolution must be a finite number > 0 m, got {res}")
    ends, origins, damage = _collect(Path(path), topic, max_range, progress)
    if not ends:
        if damage is not None:
            raise MapError(f"{path}: no scan of '{topic}' could be read: {damage}")
        raise MapError(f"{path}: topic '{topic}' has no messages")
    allpts = np.concatenate([*ends, np.asarray(origins, dtype=np.float64)])
    lo = np.floor(allpts.min(axis=0) / res) * res - 2 * res
    hi = np.ceil(allpts.max(axis=0) / res) * res + 2 * res
    w, h = (int(v) for v in np.round((hi - lo) / res))
    if w * h > MAX_MAP_CELLS:  # memory: two int64 counts and their per-scan tallies per cell
        coarser = float(f"{res * math.sqrt(w * h / MAX_MAP_CELLS) * 1.01:.2g}")
        raise MapError(f"{path}: a map of {w} x {h} cells of {res:g} m ({(hi - lo)[0]:.0f} x "
                       f"{(hi - lo)[1]:.0f} m) is more than {MAX_MAP_CELLS:,} cells: give --res "
                       f"{coarser:g} or coarser")
    hits = np.zeros(h * w, dtype=np.int64)
    passes = np.zeros(h * w, dtype=np.int64)
    step = res * 0.5
    for drawn, (pts, (ox, oy)) in enumerate(zip(ends, origins, strict=True)):
        if progress is not None and drawn:
            progress(len(ends) + drawn, 2 * len(ends))
        if not len(pts):
            continue
        d = np.hypot(pts[:, 0] - ox, pts[:, 1] - oy)
        n = np.maximum(np.ceil(d / step).astype(np.int64), 1)
        # samples along every beam at once: frac in [0, 1) excluding the endpoint
        total = int(n.sum())
        beam = np.repeat(np.arange(len(pts)), n)
        k = np.arange(total) - np.repeat(np.cumsum(n) - n, n)
        frac = k / n[beam]
        sx = ox + (pts[beam, 0] - ox) * frac
        sy = oy + (pts[beam, 1] - oy) * frac
        cells = _cells(sx, sy, lo, res, w, h)
        # one pass per beam per cell
        uniq = np.unique(beam.astype(np.int64) * (h * w) + cells)
        passes += np.bincount(uniq % (h * w), minlength=h * w)
        end_cells = _cells(pts[:, 0], pts[:, 1], lo, res, w, h)
        eb = np.unique(np.arange(len(pts)) * (h * w) + end_cells) % (h * w)
        hits += np.bincount(eb, minlength=h * w)
        passes += np.bincount(eb, minlength=h * w)
    if progress is not None:
        progress(2 * len(ends), 2 * len(ends))
    return OccupancyMap(topic, res, (float(lo[0]), float(lo[1])),
                        hits.reshape(h, w).astype(np.int32), passes.reshape(h, w).astype(np.int32),
                        len(ends), min_hits, damage)


def _cells(x: F64, y: F64, lo: F64, res: float, w: int, h: int) -> npt.NDArray[np.int64]:
    j = np.clip(((x - lo[0]) / res).astype(np.int64), 0, w - 1)
    i = np.clip(((y - lo[1]) / res).astype(np.int64), 0, h - 1)
    return np.asarray(i * w + j)


def distance_to_segments(pts: F64, segments: F64) -> F64:
    """(m,) distance of each (m, 2) point to the nearest of the (s, 4) segments x0 y0 x1 y1."""
    if not len(segments):
        return np.full(len(pts), np.inf)
    out = np.full(len(pts), np.inf)
    for chunk in range(0, len(pts), 4096):
        p = pts[chunk:chunk + 4096][:, None, :]
        a = segments[None, :, :2]
        b = segments[None, :, 2:]
        ab = b - a
        denom = np.maximum((ab ** 2).sum(-1), 1e-12)
        t = np.clip(((p - a) * ab).sum(-1) / denom, 0.0, 1.0)
        proj = a + t[..., None] * ab
        out[chunk:chunk + 4096] = np.sqrt(((p - proj) ** 2).sum(-1)).min(axis=1)
    return out


def spike_share(m: OccupancyMap, segments: Sequence[Sequence[float]] | F64,
                tol: float = 0.10) -> float:
    """Share of occupied cells farther than ``tol`` (plus half a cell) from every true segment."""
    occ = m.cell_centres(m.occupied)
    if not len(occ):
        return 0.0
    d = distance_to_segments(occ, np.asarray(segments, dtype=np.float64).reshape(-1, 4))
    return float(np.mean(d > tol + 0.5 * m.res))


def plot_map(m: OccupancyMap, path: str | Path, *, title: str | None = None,
             segments: F64 | None = None, ax: object = None, force: bool = False,
             inputs: Iterable[str | Path] = ()) -> Path | None:
    """Draw the map (occupied black, free light grey, unknown mid grey) into ``ax``, or into
    the image file ``path`` in the format its suffix names (written by
    :func:`scanfusion_cli.plots.save_figure`: an existing file only with ``force``, never one
    of ``inputs``)."""
    from scanfusion_cli.plots import pyplot, save_figure

    plt = pyplot()
    rows, cols = (int(v) for v in m.hits.shape[:2])
    img = np.full((rows, cols), 0.6)
    img[m.free] = 0.95
    img[m.occupied] = 0.0
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 7 * rows / max(cols, 1) + 0.5))
    extent = (m.origin[0], m.origin[0] + cols * m.res, m.origin[1], m.origin[1] + rows * m.res)
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower", extent=extent,  # type: ignore[attr-defined]
              interpolation="nearest")
    if segments is not None:
        for x0, y0, x1, y1 in np.asarray(segments).reshape(-1, 4):
            ax.plot([x0, x1], [y0, y1], color="tab:red", lw=0.6, alpha=0.6)  # type: ignore[attr-defined]
    ax.set_title(title or m.topic, fontsize=9)  # type: ignore[attr-defined]
    ax.set_xlabel("x [m]")  # type: ignore[attr-defined]
    ax.set_ylabel("y [m]")  # type: ignore[attr-defined]
    ax.set_aspect("equal")  # type: ignore[attr-defined]
    if own:
        return save_figure(fig, path, force=force, inputs=inputs)
    return None
