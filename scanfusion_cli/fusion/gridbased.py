"""Grid-based fusion, the document's "virtual sensor" (section 3.3).

1. **Rasterise.** Two square grids of cell size ``res`` (m), centred on the sensor, with
   half-side ``grid_radius`` (m): cell (ix, iy) covers
   [ix res - grid_radius, (ix + 1) res - grid_radius) in x, likewise in y. A cell of M_LiDAR is 1
   where at least one finite LiDAR endpoint falls into it, of M_radar where a radar endpoint
   does; endpoints outside the grid are dropped (so grid_radius also bounds the fused range).
   **The wide radar beam.** The MPR's 200 bearings are 1.8 deg apart: at 10 m its endpoints
   are 0.31 m apart, and a LiDAR virtual beam (0.5 deg apart) would pass between them. Each
   radar beam is therefore drawn as an arc of cells across its angular width, from
   bearing - inc/2 to bearing + inc/2 at its range, sampled at most res/2 apart along the arc
   and, in addition, at the bearing of every LiDAR virtual beam inside that width, so that every
   virtual beam is guaranteed to cross the radar cell of its own bearing (a pure res/2 sampling
   of both the arc and the ray can miss a cell by a corner).
2. **Weigh.** M = (100 - a) M_LiDAR + a M_radar, a = gridbasedFusion_weight in [0, 100]: a LiDAR
   cell is worth 100 - a, a radar cell a, a cell of both 100.
   Two refinements make the grids measurements rather than bare endpoints (without them, a > 50
   turns every wall into radar also in clear air: the radar cell is rarely the LiDAR's own.
   Measured in the fog_room scenario's clear room, /fused_scan_2D: 45 % of the beams radar at
   res 0.1 m, still 13 % at 0.25 m; with both refinements 5 %):

   - **The radar's range uncertainty.** A LiDAR cell within 3 sigma_radar in range of a radar
     return (along the radar beam's arc) is a cell of both sensors (value 100, fused). The band
     alone attracts no beam, so a radar-only result keeps the radar's own range.
   - **LiDAR free space.** The MPR's wide beam reports the nearest reflector of its cone, which
     near edges and on oblique walls lies in front of what the LiDAR sees on its narrow beam.
     A radar cell that a LiDAR beam passed through (more than the band before its own return)
     is no obstacle: the LiDAR measured free space there, and smoke only ever shortens a LiDAR
     beam, it cannot lengthen it. Such cells count for nothing. Behind smoke (Type I) no LiDAR
     beam passes, so the radar's wall there stands; the document's properties below hold.
3. **Cast.** Every virtual beam of the LiDAR grid (n beams, its own bearings) is cast from the
   sensor through the grids exactly: a ray meets a square cell exactly when its bearing lies in
   the cone the cell's corners subtend (:func:`cone_pairs`), so every (cell, beam) meeting is
   enumerated from the occupied cells, none sampled and none missed by a corner. Of all cells
   the beam meets, the maximum value wins; the beam's range is the distance from the sensor to
   the centre of the NEAREST cell along the beam that attains that maximum (so the output is
   quantised to the grid, +-res/sqrt(2)). Nearest, because a beam physically stops at the
   nearest reflector: several cells can share the maximum (the LiDAR wall seen by neighbouring
   beams, a radar arc behind another one), and a later one would let the beam pass through the
   nearer obstacle. With a = 50 a LiDAR and a radar cell tie, and the nearer one wins.
4. **Source.** From the grids that contributed to the winning cell: only LiDAR -> 1, only
   radar -> 2, both -> 3; a grid whose weight is 0 (a = 0 or 100) contributes nothing. A beam
   whose maximum is 0 (it met no cell of positive value) has no return: code 0, +inf.

Consequences the document states, and tests show: with a > 50 a radar cell (a) outweighs a
LiDAR smoke cell (100 - a) in front of it, so Type I smoke is replaced by the radar, but only on
beams where the radar has a return; smoke in front of an open area (no radar return within
range) has no radar cell behind it and stays. With a < 50 the LiDAR always wins over the radar
alone. Type II (LiDAR no return, radar return) gives the radar for every a > 0.

R_F is not used by this strategy (the LiDAR beyond the radar's reach wins because nothing
outweighs it there); it is still computed and reported in ``extra["R_F"]``.

Cost: proportional to the occupied cells and the beams each subtends (a cell at distance d
spans about res / (d inc) beams), not to the beams' length or the grid's area: the grids are
sets of occupied cell keys. The radar's layers (returns, arcs, band) are built once per radar
scan and LiDAR grid and cached in the radar scan's ``extra`` (a frame's three scans share them).
"""

from __future__ import annotations

import functools
import math
from typing import Any, cast

import numpy as np
import numpy.typing as npt

from scanfusion_cli.config import FusionParams
from scanfusion_cli.contract import Source
from scanfusion_cli.fusion import _kernels
from scanfusion_cli.fusion.common import (
    I64,
    clean_ranges,
    fused_scan,
    fusion_range,
    lidar_arrays,
    radar_on_lidar_grid,
    scan_key,
)
from scanfusion_cli.types import F32, F64, Scan

I8 = npt.NDArray[np.int8]

LIDAR_BIT = 1
RADAR_BIT = 2
BAND_BIT = 4  # within dF in range of a radar return (the radar's range uncertainty)
FREE_BIT = 8  # a LiDAR beam passed through (more than the band before its own return)
BAND_SIGMAS = 3.0  # the radar's range uncertainty band: +- 3 sigma_radar


class _Grid:
    """The geometry of the square grids: cell size ``res``, half-side ``half``, centred on the
    sensor. Cells are named by keys: padded index (ix + 1, iy + 1) -> (ix + 1) * padded +
    (iy + 1). The grids themselves are sets of keys (sorted unique int64 arrays), one per layer
    (LiDAR endpoints, radar returns, the radar's band): only occupied cells cost anything, so
    any res and radius work without a dense array. A point's cell is found in float32
    (``u = r (cos / res) + half / res + 1``, likewise v; inside when 1 <= u, v < side + 1):
    float32 is exact enough (a 4096-cell side resolves 1/2000 of a cell) and is what the
    kernels (_kernels.pyx) compute.
    """

    def __init__(self, res: float, half: float) -> None:
        self.res = float(res)
        self.half = float(half)
        self.side = max(1, math.ceil(2.0 * self.half / self.res - 1e-9))
        self.padded = self.side + 2


@functools.lru_cache(maxsize=16)
def _grid(res: float, half: float) -> _Grid:
    """The grid of cell size res and half-side half (m), built once per pair (read only)."""
    return _Grid(res, half)


_Layer = tuple[F64, I64, npt.NDArray[np.uint8], I64, I64, F64, F64, I64, I64]


def _radar_layer(radar_fixed: Scan, lidar: Scan, grid: _Grid, band: float, key: tuple[object, ...]
                 ) -> _Layer:
    """The radar's layer of the grid: (S*_Radar on the LiDAR's beams (n,) m, then
    :func:`~scanfusion_cli.fusion._kernels.grid_layer`'s radar cell keys, their bits
    (RADAR_BIT, and BAND_BIT for those in the band), their :func:`cones` (first beam, count,
    distance m), the mean range of the radar's points in each, the band's cell keys and the
    cell of S*_Radar on each LiDAR beam), computed once per radar scan and LiDAR grid (a
    frame's three scans share it, and a slow radar's scan serves several frames): cached in
    ``radar_fixed.extra``, keyed by the grid, the band, the LiDAR grid and the radar scan
    itself (``key``: its :func:`scan_key`)."""
    tag = ("gridbased", grid.res, grid.half, band, len(lidar), float(lidar.angle_min),
           float(lidar.angle_increment), key)
    hit: Any = radar_fixed.extra.get("_gridbased_layer")
    if hit is not None and hit[0] == tag:
        return cast(_Layer, hit[1])
    rr = radar_on_lidar_grid(lidar, radar_fixed, key)
    theta = lidar.angles
    fr = np.isfinite(rr)
    corner = grid.half * math.sqrt(2.0)
    arc_r, arc_a = _radar_arcs(radar_fixed, grid.res, corner + grid.res)
    # the arcs, and the radar's return at every LiDAR bearing whose nearest radar beam it is
    rad_r = np.concatenate((arc_r, rr[fr]))
    rad_c = np.concatenate((np.cos(arc_a), np.cos(theta[fr])))
    rad_s = np.concatenate((np.sin(arc_a), np.sin(theta[fr])))
    # the radar's range uncertainty: cells within the band in range of a radar return
    half_steps = np.arange(0.5 * grid.res, band + 1e-9, 0.5 * grid.res)
    offsets = np.concatenate((-half_steps, half_steps))
    cos_t, sin_t = _directions(len(lidar), float(lidar.angle_min), float(lidar.angle_increment))
    layer = (rr, *_kernels.grid_layer(
        rad_r, rad_c, rad_s, offsets, grid.res, grid.half, grid.padded, grid.side,
        float(lidar.angle_min), float(lidar.angle_increment), rr, cos_t, sin_t, RADAR_BIT,
        BAND_BIT))
    radar_fixed.extra["_gridbased_layer"] = (tag, layer)
    return layer


def _radar_arcs(radar_fixed: Scan, res: float, reach: float) -> tuple[F64, F64]:
    """Points (range (m), bearing (rad)) sampling every finite radar beam (up to ``reach``) as
    an arc across its angular width, at most res/2 apart along the arc."""
    rr = clean_ranges(radar_fixed.ranges)
    ok = np.isfinite(rr) & (rr <= reach)
    if not np.any(ok) or len(radar_fixed) == 0:
        return np.zeros(0), np.zeros(0)
    r = rr[ok]
    bearing = radar_fixed.angles[ok]
    width = abs(float(radar_fixed.angle_increment)) if len(radar_fixed) > 1 else 0.0
    k = max(2, math.ceil(float(np.max(r)) * width / (0.5 * res)) + 1)
    offs = np.linspace(-0.5 * width, 0.5 * width, k)
    ang = bearing[:, None] + offs[None, :]
    return np.ascontiguousarray(np.broadcast_to(r[:, None], ang.shape)).ravel(), ang.ravel()


@functools.lru_cache(maxsize=64)
def _weights(a: float) -> tuple[F64, I8]:
    """Value and source code of a cell for each bit pattern 0..15 (LiDAR 1, radar 2, band 4,
    free 8). Read only (cached).

    A band cell counts as radar only together with a LiDAR endpoint: alone it attracts no beam.
    A radar cell that a LiDAR beam passed through (free) counts for nothing.
    """
    wl, wr = 100.0 - a, a
    value = np.zeros(16, dtype=np.float64)
    codes = np.zeros(16, dtype=np.int8)
    for bits in range(16):
        has_l = bool(bits & LIDAR_BIT)
        lid = has_l and wl > 0
        rad = (bool(bits & RADAR_BIT) or (bool(bits & BAND_BIT) and has_l)) and wr > 0
        if bits & FREE_BIT and not has_l:
            rad = False  # the LiDAR saw through it: no obstacle there
        value[bits] = wl * lid + wr * rad
        codes[bits] = (Source.FUSED if lid and rad else Source.LIDAR if lid
                       else Source.RADAR if rad else Source.NONE)
    for arr in (value, codes):
        arr.flags.writeable = False
    return value, codes


def cones(cells: I64, grid: _Grid, amin: float, inc: float, n: int) -> tuple[I64, I64, F64]:
    """The beams each of the cells ``cells`` (keys) meets, of the n virtual beams (bearing
    amin + i inc): (first beam (k,), which may be negative or >= n, taken modulo n; number of
    beams (k,), 0..n; distance of each cell's centre (k,) m).

    A ray from the sensor meets a square cell that does not contain the sensor exactly when its
    bearing lies within the cone the cell's corners subtend, so the meetings are enumerated from
    the occupied cells, not sampled along the rays: no cell is missed by a corner, and the cost
    grows with the occupied cells, not with the beams' length. The cell holding the sensor
    meets every beam.
    """
    return _kernels.cones(np.ascontiguousarray(cells, dtype=np.int64), grid.res, grid.half,
                          grid.padded, float(amin), float(inc), int(n))


def fuse_gridbased(lidar: Scan, radar_fixed: Scan, params: FusionParams) -> Scan:
    """Grid-based ("virtual sensor") fusion of one LiDAR scan with /mpr_scan_fixed.

    lidar: n beams; radar_fixed: the output of :func:`~scanfusion_cli.fusion.radar.fix_radar`.
    Uses gridbasedFusion_weight (a, %), res (m), grid_radius (m), sigma_radar (the band) and
    alpha (for R_F only). Returns the fused scan on the LiDAR's grid: ranges float32 metres,
    intensities the source codes, ``extra["R_F"]`` the fusion range in metres.

    The ranges are the winning cells' distances (quantised to the cells), or with
    ``gridbased_range: measurement`` each beam's range from the measurement that made its
    winning cell occupied (the grid still decides which beams have a return and which sensor
    wins: the source codes are the same). In order: the beam's own LiDAR return when it lies
    in the cell and the LiDAR contributes (code LiDAR or fused); the radar's range at the
    beam's bearing (S*_R) when that lies in the cell and the radar contributes (radar or
    fused); else the mean range of the cell's measurements of the contributing sensor (other
    beams' LiDAR endpoints, the radar beams whose arcs cross the cell; LiDAR first); else the
    cell's distance. The whole cast runs in one kernel call (_kernels.grid_fuse).
    """
    r_f = fusion_range(radar_fixed.ranges, params.alpha)
    grid = _grid(float(params.res), float(params.grid_radius))
    band = BAND_SIGMAS * float(params.sigma_radar)
    rr, k_radar, r_bits, r_lo, r_cnt, r_dist, r_mean, k_band, kr = _radar_layer(
        radar_fixed, lidar, grid, band, scan_key(radar_fixed))
    amin, inc, n = float(lidar.angle_min), float(lidar.angle_increment), len(lidar)
    cos_t, sin_t = _directions(n, amin, inc)
    value, code = _weights(float(params.gridbasedFusion_weight))
    ranges, codes = _kernels.grid_fuse(
        lidar_arrays(lidar)[0], cos_t, sin_t, grid.res, grid.half, grid.padded, grid.side,
        amin, inc, k_radar, r_bits, r_lo, r_cnt, r_dist, r_mean, k_band, rr, kr, band, value,
        code, LIDAR_BIT, RADAR_BIT, BAND_BIT, FREE_BIT,
        params.gridbased_range == "measurement")
    return fused_scan(lidar, radar_fixed, ranges, codes, r_f)


@functools.lru_cache(maxsize=16)
def _directions(n: int, amin: float, inc: float) -> tuple[F32, F32]:
    """(cos, sin) (n,) float32 of the bearings amin + i inc (read only, cached)."""
    theta = amin + inc * np.arange(n, dtype=np.float64)
    c, s = np.cos(theta).astype(np.float32), np.sin(theta).astype(np.float32)
    c.flags.writeable = False
    s.flags.writeable = False
    return c, s
