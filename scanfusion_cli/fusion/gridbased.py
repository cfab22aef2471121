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
   sensor outward in steps of res/2, up to the farthest finite endpoint (+ res) or the grid's
   corner, whichever is nearer; the beam's own LiDAR endpoint and the radar endpoint at its
   bearing are added as samples (the beam always meets its own cells). Of all cells the beam
   meets, the maximum value wins; the beam's range is the distance from the sensor to the
   centre of the FIRST cell along the beam that attains that maximum (so the output is
   quantised to the grid, +-res/sqrt(2)). First, because a beam physically stops at the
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

Cost: O(n * L / res) samples for n beams of length L, built as one (beams, samples) index array,
chunked over beams to bound memory. Samples whose distance from the sensor is farther than a
cell diagonal from the range of every rasterised point are skipped: they can only fall into
empty cells, so the result is the same (empty annuli, e.g. the free space in front of the
nearest return, cost nothing). The grids are dense uint8 arrays while they have at most
2^24 cells (400 x 400 at the defaults); beyond that (a fine res over a large radius) the occupied
cells are kept as a sorted key array and looked up with searchsorted.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from scanfusion_cli.config import FusionParams
from scanfusion_cli.fusion.common import (
    F64,
    I64,
    clean_ranges,
    fused_scan,
    fusion_range,
    lidar_inputs,
    radar_on_lidar_grid,
)
from scanfusion_cli.types import Scan, Source

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
I8 = npt.NDArray[np.int8]

LIDAR_BIT = 1
RADAR_BIT = 2
BAND_BIT = 4  # within dF in range of a radar return (the radar's range uncertainty)
FREE_BIT = 8  # a LiDAR beam passed through (more than the band before its own return)
BAND_SIGMAS = 3.0  # the radar's range uncertainty band: +- 3 sigma_radar
DENSE_MAX_CELLS = 1 << 24  # 16 Mi cells = 16 MB of uint8: above that, a sparse key set
_CHUNK_SAMPLES = 1 << 20  # samples per chunk of beams (bounds the temporaries to ~100 MB)


class _Grid:
    """The two occupancy grids, stored as one array of bits (1 LiDAR, 2 radar) per cell.

    Cells are indexed with a one-cell border: padded index (ix + 1, iy + 1), key
    (ix + 1) * (side + 2) + (iy + 1). The border cells are never occupied, so a ray sample
    outside the grid can be clamped onto the border instead of being masked out.
    """

    def __init__(self, res: float, half: float) -> None:
        self.res = float(res)
        self.half = float(half)
        self.side = max(1, math.ceil(2.0 * self.half / self.res - 1e-9))
        self.padded = self.side + 2
        self.dense = self.padded * self.padded <= DENSE_MAX_CELLS
        self._cells: U8 = np.zeros(self.padded**2 if self.dense else 0, dtype=np.uint8)
        self._parts: list[tuple[I64, int]] = []
        self._keys: I64 = np.zeros(0, dtype=np.int64)
        self._bits: U8 = np.zeros(0, dtype=np.uint8)

    def _coords(self, r: npt.ArrayLike, cos_t: F64, sin_t: F64) -> tuple[F32, F32]:
        """Padded cell coordinates (float32; floor = index) of points at range r (m) along
        bearings with the given cos/sin. One formula for rasterising and for casting, so a
        beam's own endpoint always falls into the cell it was rasterised into. float32 is
        exact enough (a 4096-cell side resolves 1/2000 of a cell) and halves the traffic."""
        off = np.float32(self.half / self.res + 1.0)
        inv = np.float32(1.0 / self.res)
        u = np.asarray(r, dtype=np.float32) * (np.asarray(cos_t, dtype=np.float32) * inv)
        u += off
        v = np.asarray(r, dtype=np.float32) * (np.asarray(sin_t, dtype=np.float32) * inv)
        v += off
        return u, v

    def add(self, r: F64, cos_t: F64, sin_t: F64, bit: int) -> None:
        """Mark the cells of the points at ranges r (m) along bearings with the given cos/sin
        (all (m,)); points outside the grid are dropped."""
        u, v = self._coords(r, cos_t, sin_t)
        hi = self.side + 1
        ok = (u >= 1.0) & (u < hi) & (v >= 1.0) & (v < hi)
        k = u[ok].astype(np.int64) * self.padded + v[ok].astype(np.int64)
        if self.dense:
            self._cells[k] |= np.uint8(bit)  # duplicates all write the same value
        else:
            self._parts.append((np.unique(k), bit))

    def freeze(self) -> None:
        """Build the sparse lookup table (a no-op for a dense grid)."""
        if self.dense or not self._parts:
            return
        keys = np.unique(np.concatenate([k for k, _ in self._parts]))
        bits = np.zeros(keys.size, dtype=np.uint8)
        for k, bit in self._parts:
            bits[np.searchsorted(keys, k)] |= np.uint8(bit)
        self._keys, self._bits = keys, bits

    def ray_keys(self, t: F32, cos_t: F64, sin_t: F64) -> npt.NDArray[np.signedinteger]:
        """Keys of the cells of the samples at distances t (beams, samples) along bearings
        whose cos/sin are (beams, 1); samples outside the grid land on the border."""
        hi = float(self.side + 1)
        u, v = self._coords(t, cos_t, sin_t)
        np.clip(u, 0.0, hi, out=u)
        np.clip(v, 0.0, hi, out=v)
        # truncation = floor, as u, v >= 0; int32 keys suffice for a dense grid (< 2^24 cells)
        k: npt.NDArray[np.signedinteger]
        if self.dense:
            k = u.astype(np.int32)
            k *= np.int32(self.padded)
            k += v.astype(np.int32)
        else:
            k = u.astype(np.int64)
            k *= np.int64(self.padded)
            k += v.astype(np.int64)
        return k

    def lookup(self, k: npt.NDArray[np.signedinteger]) -> U8:
        """Bits of the cells with keys k (any shape)."""
        if self.dense:
            return self._cells[k]
        if self._keys.size == 0:
            return np.zeros(k.shape, dtype=np.uint8)
        pos = np.minimum(np.searchsorted(self._keys, k), self._keys.size - 1)
        return np.where(self._keys[pos] == k, self._bits[pos], np.uint8(0)).astype(np.uint8)

    def centre_distance(self, k: npt.NDArray[np.signedinteger]) -> F64:
        """Distance (m) from the sensor to the centre of the cells with keys k."""
        px, py = np.divmod(k.astype(np.int64), self.padded)
        cx = (px - 0.5) * self.res - self.half
        cy = (py - 0.5) * self.res - self.half
        return np.asarray(np.hypot(cx, cy), dtype=np.float64)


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
    return np.broadcast_to(r[:, None], ang.shape).ravel(), ang.ravel()


def _weights(a: float) -> tuple[F64, I8]:
    """Value and source code of a cell for each bit pattern 0..15 (LiDAR 1, radar 2, band 4,
    free 8).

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
    return value, codes


def ray_samples(t_max: float, res: float, point_ranges: F64) -> F32:
    """Distances (m) of the regular samples of every virtual beam: steps of res/2 from res/4
    up to t_max, keeping only those within res sqrt(2) of the range of some rasterised point.

    Dropping the others changes nothing: a sample and a point in the same cell are at most a
    cell diagonal (res sqrt(2)) apart, so their ranges differ by at most that; a sample farther
    than that in range from every point lies in an empty cell. It spares the empty annuli (the
    free space between the sensor and the nearest return, between smoke and walls).
    """
    step = 0.5 * res
    steps = max(1, math.ceil(t_max / step))
    t = (np.arange(steps, dtype=np.float64) + 0.5) * step
    pr = np.unique(point_ranges[np.isfinite(point_ranges)])
    if pr.size == 0:
        return np.zeros(0, dtype=np.float32)
    j = np.clip(np.searchsorted(pr, t), 1, pr.size)
    near = np.minimum(np.abs(t - pr[j - 1]), np.abs(t - pr[np.minimum(j, pr.size - 1)]))
    return t[near <= res * math.sqrt(2.0) + 1e-6].astype(np.float32)


def cast(
    cos_t: F64,
    sin_t: F64,
    r_lidar: F64,
    r_radar: F64,
    grid: _Grid,
    t_reg: F32,
    value: F64,
    code: I8,
) -> tuple[F64, I8]:
    """Cast the virtual beams: (ranges (n,) float64 m, codes (n,) int8).

    cos_t, sin_t: (n,) cos and sin of the beams' bearings; r_lidar, r_radar: (n,) the endpoints
    on each beam (m, +inf none), added as samples; t_reg: (k,) the regular sample distances (m)
    of every beam (:func:`ray_samples`); value, code: (4,) per bit pattern.
    The first sample of maximum value is found by one argmax over the score
    rank(value) * big - t (ranks make equal values tie; -t prefers the nearer sample).
    """
    n = cos_t.size
    steps = t_reg.size
    t_lim = grid.half * math.sqrt(2.0) + grid.res  # beyond: outside the grid
    t_first = float(t_reg[0]) if steps else 0.0
    big = 4.0 * t_lim + 1.0  # > any sample distance
    rank = (np.unique(value, return_inverse=True)[1] * big).astype(np.float32)
    out_r = np.full(n, np.inf, dtype=np.float64)
    out_c = np.zeros(n, dtype=np.int8)
    chunk = max(1, _CHUNK_SAMPLES // (steps + 2))
    for s in range(0, n, chunk):  # chunks of beams, not beams: one iteration up to ~8000 beams
        e = min(n, s + chunk)
        t = np.empty((e - s, steps + 2), dtype=np.float32)
        t[:, :steps] = t_reg
        t[:, steps] = r_lidar[s:e]
        t[:, steps + 1] = r_radar[s:e]
        own = t[:, steps:]
        own[~(own <= t_lim)] = t_first  # none, or outside the grid: a harmless duplicate
        keys = grid.ray_keys(t, cos_t[s:e, None], sin_t[s:e, None])
        bits = grid.lookup(keys)
        score = rank[bits]
        score -= t
        j = np.argmax(score, axis=1)
        rows = np.arange(e - s)
        kb = keys[rows, j]
        bj = bits[rows, j]
        hit = value[bj] > 0
        out_r[s:e] = np.where(hit, grid.centre_distance(kb), np.inf)
        out_c[s:e] = np.where(hit, code[bj], Source.NONE)
    out_r[out_c == Source.NONE] = np.inf
    return out_r, out_c


def fuse_gridbased(lidar: Scan, radar_fixed: Scan, params: FusionParams) -> Scan:
    """Grid-based ("virtual sensor") fusion of one LiDAR scan with /mpr_scan_fixed.

    lidar: n beams; radar_fixed: the output of :func:`~scanfusion_cli.fusion.radar.fix_radar`.
    Uses gridbasedFusion_weight (a, %), res (m), grid_radius (m) and alpha (for R_F only).
    Returns the fused scan on the LiDAR's grid: ranges float32 metres (quantised to the cells),
    intensities the source codes, ``extra["R_F"]`` the fusion range in metres.
    """
    rl, _ = lidar_inputs(lidar)
    theta = lidar.angles
    rr = radar_on_lidar_grid(lidar, radar_fixed)
    r_f = fusion_range(radar_fixed.ranges, params.alpha)
    res, half = float(params.res), float(params.grid_radius)
    corner = half * math.sqrt(2.0)
    grid = _Grid(res, half)

    cos_t, sin_t = np.cos(theta), np.sin(theta)  # shared by rasterising and casting
    fl = np.isfinite(rl)
    fr = np.isfinite(rr)
    grid.add(rl[fl], cos_t[fl], sin_t[fl], LIDAR_BIT)
    arc_r, arc_a = _radar_arcs(radar_fixed, res, corner + res)
    grid.add(arc_r, np.cos(arc_a), np.sin(arc_a), RADAR_BIT)
    grid.add(rr[fr], cos_t[fr], sin_t[fr], RADAR_BIT)  # the arcs at the LiDAR's bearings
    # the radar's range uncertainty: cells within the band in range of a radar return
    band = BAND_SIGMAS * float(params.sigma_radar)
    rad_r = np.concatenate((arc_r, rr[fr]))
    rad_c = np.concatenate((np.cos(arc_a), cos_t[fr]))
    rad_s = np.concatenate((np.sin(arc_a), sin_t[fr]))
    half_steps = np.arange(0.5 * res, band + 1e-9, 0.5 * res)
    offsets = np.concatenate((-half_steps, half_steps))
    if offsets.size and rad_r.size:
        rb = (rad_r[None, :] + offsets[:, None]).ravel()
        keep = rb > 0
        grid.add(rb[keep], np.tile(rad_c, offsets.size)[keep],
                 np.tile(rad_s, offsets.size)[keep], BAND_BIT)
    # LiDAR free space: the cells each LiDAR beam crossed, up to the band before its return;
    # only where radar cells can be (free bits matter nowhere else)
    r_free = rl[fl] - band
    ok = r_free > 0
    if np.any(ok) and rad_r.size:
        rf, cf, sf = r_free[ok], cos_t[fl][ok], sin_t[fl][ok]
        t = ray_samples(min(float(rf.max()), corner), res, rad_r)
        if t.size:
            use = t[None, :] <= rf[:, None]
            beam, j = np.nonzero(use)
            grid.add(t[j].astype(np.float64), cf[beam], sf[beam], FREE_BIT)
    grid.freeze()

    finite = np.concatenate((rl[fl], rr[fr], arc_r))
    far = float(np.max(finite)) + res if finite.size else 0.0
    value, code = _weights(float(params.gridbasedFusion_weight))
    if finite.size == 0 or len(lidar) == 0:
        ranges = np.full(len(lidar), np.inf)
        codes = np.zeros(len(lidar), dtype=np.int8)
    else:
        t_reg = ray_samples(min(far, corner), res, finite)
        ranges, codes = cast(cos_t, sin_t, rl, rr, grid, t_reg, value, code)
    return fused_scan(lidar, radar_fixed, ranges, codes, r_f)
