"""The fusion as it was before issue 22's speed-up (git ca07fba), kept as the reference the
compiled paths must reproduce byte for byte (tests/fusion/test_reference.py).

A frozen copy of the numpy code of heuristic.py, model.py, gridbased.py, common.py and radar.py
of that commit, without any cache (every call recomputes everything). What that commit did in
its ``grid_fuse`` kernel (the LiDAR cells, the radar cells they join, the LiDAR's free space and
the cast) is restated here in numpy, the cast by brute force over every (cell, beam) meeting;
only the per-beam rule kernels ``heuristic`` and ``model`` and the cell-cone kernel ``cones``,
unchanged since, are shared with the product.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from scanfusion_cli.config import FusionParams
from scanfusion_cli.contract import Source
from scanfusion_cli.fusion import _kernels
from scanfusion_cli.types import F32, F64, Scan, full_circle

I64 = npt.NDArray[np.int64]
TWO_PI = 2.0 * math.pi
_ANGLE_EPS = 1e-9
LIDAR_BIT, RADAR_BIT, BAND_BIT, FREE_BIT = 1, 2, 4, 8
BAND_SIGMAS = 3.0


# --- common.py -------------------------------------------------------------------------------

def wrap_angle(a: npt.ArrayLike) -> F64:
    w = np.mod(np.asarray(a, dtype=np.float64) + math.pi, TWO_PI) - math.pi
    return np.where(w >= math.pi, w - TWO_PI, w)


def nearest_bearing(src: npt.ArrayLike, dst: npt.ArrayLike) -> tuple[I64, F64]:
    s = wrap_angle(src).ravel()
    d = wrap_angle(dst).ravel()
    m = s.size
    order = np.argsort(s, kind="stable")
    ss = s[order]
    j = np.searchsorted(ss, d)
    lo = (j - 1) % m
    hi = j % m
    dlo = np.abs(wrap_angle(d - ss[lo]))
    dhi = np.abs(wrap_angle(d - ss[hi]))
    take_hi = dhi < dlo
    idx = order[np.where(take_hi, hi, lo)].astype(np.int64)
    return idx, np.where(take_hi, dhi, dlo)


def clean_ranges(ranges: npt.ArrayLike) -> F64:
    r = np.array(ranges, dtype=np.float64, copy=True).ravel()
    r[np.isnan(r)] = np.inf
    return r


def resample_to(scan: Scan, angles: npt.ArrayLike, increment: float) -> F64:
    a = np.asarray(angles, dtype=np.float64).ravel()
    n = a.size
    if len(scan) == 0 or n == 0:
        return np.full(n, np.inf)
    src_inc = float(scan.angle_increment)
    idx, dist = nearest_bearing(scan.angles, a)
    reach = 0.5 * (max(src_inc, 0.0) + abs(float(increment))) + _ANGLE_EPS
    out = clean_ranges(scan.ranges)[idx]
    out[~(dist <= reach)] = np.inf
    return out


def fusion_range(radar_ranges: npt.ArrayLike, alpha: float) -> float:
    r = clean_ranges(radar_ranges)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return 0.0
    mean = float(np.mean(r))
    return mean + float(alpha) * (float(np.max(r)) - mean)


def lidar_arrays(lidar: Scan) -> tuple[F64, F32]:
    return (np.ascontiguousarray(lidar.ranges, dtype=np.float64).reshape(-1),
            np.ascontiguousarray(lidar.intensities, dtype=np.float32).reshape(-1))


def radar_on_lidar_grid(lidar: Scan, radar_fixed: Scan) -> F64:
    return resample_to(radar_fixed, lidar.angles, float(lidar.angle_increment))


def fused_scan(lidar: Scan, radar_fixed: Scan, ranges: npt.ArrayLike, codes: npt.ArrayLike,
               r_f: float) -> Scan:
    r = np.asarray(ranges, dtype=np.float32).ravel().copy()
    r[np.isnan(r)] = np.inf
    return Scan(
        stamp_ns=lidar.stamp_ns, frame_id=lidar.frame_id, angle_min=lidar.angle_min,
        angle_increment=lidar.angle_increment, ranges=r,
        intensities=np.asarray(codes, dtype=np.float32).ravel().copy(),
        range_min=float(min(lidar.range_min, radar_fixed.range_min)),
        range_max=float(max(lidar.range_max, radar_fixed.range_max)),
        scan_time=lidar.scan_time, time_increment=lidar.time_increment,
        extra={"R_F": float(r_f)})


# --- radar.py ---------------------------------------------------------------------------------

def fix_radar(radar: Scan, params: FusionParams, frame_id: str | None = None) -> Scan:
    nf = int(params.radar_beams)
    amin, inc = full_circle(nf)
    fixed = amin + inc * np.arange(nf, dtype=np.float64)
    m = len(radar)
    ranges = np.full(nf, np.inf, dtype=np.float32)
    intens = np.zeros(nf, dtype=np.float32)
    if m > 0:
        meas_inc = max(float(radar.angle_increment), 0.0)
        bearings = radar.angles + math.radians(params.radar_offset_deg)
        idx, dist = nearest_bearing(bearings, fixed)
        covered = dist <= 0.5 * (meas_inc + inc) + _ANGLE_EPS
        src = clean_ranges(radar.ranges)
        src[src > params.radar_range_max] = np.inf
        src = src.astype(np.float32)
        ranges = np.where(covered, src[idx], np.float32(np.inf)).astype(np.float32)
        src_i = np.asarray(radar.intensities, dtype=np.float32).ravel()
        if src_i.shape == (m,):
            ok = covered & np.isfinite(ranges)
            intens = np.where(ok, src_i[idx], np.float32(0.0)).astype(np.float32)
    m_max = float(radar.range_max)
    reach = float(params.radar_range_max)
    return Scan(
        stamp_ns=radar.stamp_ns, frame_id=radar.frame_id if frame_id is None else frame_id,
        angle_min=amin, angle_increment=inc, ranges=ranges, intensities=intens,
        range_min=radar.range_min,
        range_max=m_max if math.isfinite(m_max) and m_max <= reach else reach,
        scan_time=radar.scan_time, time_increment=0.0)


# --- heuristic.py, model.py -------------------------------------------------------------------

def fuse_heuristic(lidar: Scan, radar_fixed: Scan, params: FusionParams) -> Scan:
    rr = radar_on_lidar_grid(lidar, radar_fixed)
    r_f = fusion_range(radar_fixed.ranges, params.alpha)
    s_l2 = params.sigma_lidar**2
    s_r2 = params.sigma_radar**2
    w = s_r2 / (s_r2 + s_l2)
    _, ranges, codes = _kernels.heuristic(*lidar_arrays(lidar), rr, r_f, float(params.dF), w)
    return fused_scan(lidar, radar_fixed, ranges, codes, r_f)


def fuse_model(lidar: Scan, radar_fixed: Scan, params: FusionParams) -> Scan:
    rr = radar_on_lidar_grid(lidar, radar_fixed)
    r_f = fusion_range(radar_fixed.ranges, params.alpha)
    p = params.p_effective
    rl, inten = lidar_arrays(lidar)
    _, ranges, codes = _kernels.model(
        rl, inten, np.ascontiguousarray(rr, dtype=np.float64), float(r_f), p, float(params.b),
        float(params.c), float(params.d), float(params.a), math.log(9.0) / p, 0.9, 0.1)
    return fused_scan(lidar, radar_fixed, ranges, codes, r_f)


# --- gridbased.py -----------------------------------------------------------------------------

class Grid:
    def __init__(self, res: float, half: float) -> None:
        self.res = float(res)
        self.half = float(half)
        self.side = max(1, math.ceil(2.0 * self.half / self.res - 1e-9))
        self.padded = self.side + 2

    def point_keys(self, r: npt.ArrayLike, cos_t: npt.ArrayLike, sin_t: npt.ArrayLike) -> I64:
        off = np.float32(self.half / self.res + 1.0)
        inv = np.float32(1.0 / self.res)
        with np.errstate(invalid="ignore", over="ignore"):
            u = np.asarray(r, dtype=np.float32) * (np.asarray(cos_t, dtype=np.float32) * inv)
            u += off
            v = np.asarray(r, dtype=np.float32) * (np.asarray(sin_t, dtype=np.float32) * inv)
            v += off
            hi = self.side + 1
            ok = (u >= 1.0) & (u < hi) & (v >= 1.0) & (v < hi)
        out = np.full(u.shape, -1, dtype=np.int64)
        out[ok] = u[ok].astype(np.int64) * self.padded + v[ok].astype(np.int64)
        return out

    def keys(self, r: F64, cos_t: F64, sin_t: F64) -> I64:
        k = self.point_keys(r, cos_t, sin_t)
        return np.unique(k[k >= 0])


def member(sorted_keys: I64, k: I64) -> npt.NDArray[np.bool_]:
    if sorted_keys.size == 0:
        return np.zeros(k.shape, dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_keys, k), sorted_keys.size - 1)
    return np.asarray(sorted_keys[pos] == k)


def radar_arcs(radar_fixed: Scan, res: float, reach: float) -> tuple[F64, F64]:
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


def radar_layer(radar_fixed: Scan, lidar: Scan, grid: Grid, band: float
                ) -> tuple[F64, I64, I64, npt.NDArray[np.uint8], tuple[I64, F64]]:
    rr = radar_on_lidar_grid(lidar, radar_fixed)
    theta = lidar.angles
    fr = np.isfinite(rr)
    corner = grid.half * math.sqrt(2.0)
    arc_r, arc_a = radar_arcs(radar_fixed, grid.res, corner + grid.res)
    rad_r = np.concatenate((arc_r, rr[fr]))
    rad_c = np.concatenate((np.cos(arc_a), np.cos(theta[fr])))
    rad_s = np.concatenate((np.sin(arc_a), np.sin(theta[fr])))
    k_radar = grid.keys(rad_r, rad_c, rad_s)
    half_steps = np.arange(0.5 * grid.res, band + 1e-9, 0.5 * grid.res)
    offsets = np.concatenate((-half_steps, half_steps))
    k_band = np.zeros(0, dtype=np.int64)
    if offsets.size and rad_r.size:
        rb = (rad_r[None, :] + offsets[:, None]).ravel()
        keep = rb > 0
        k_band = grid.keys(rb[keep], np.tile(rad_c, offsets.size)[keep],
                           np.tile(rad_s, offsets.size)[keep])
    r_bits = (RADAR_BIT | (member(k_band, k_radar) * BAND_BIT)).astype(np.uint8)
    pk = grid.point_keys(rad_r, rad_c, rad_s)
    inside = pk >= 0
    order = np.argsort(pk[inside], kind="stable")
    points = (pk[inside][order], np.asarray(rad_r, dtype=np.float64)[inside][order])
    return rr, k_radar, k_band, r_bits, points


def weights(a: float) -> tuple[F64, npt.NDArray[np.int8]]:
    wl, wr = 100.0 - a, a
    value = np.zeros(16, dtype=np.float64)
    codes = np.zeros(16, dtype=np.int8)
    for bits in range(16):
        has_l = bool(bits & LIDAR_BIT)
        lid = has_l and wl > 0
        rad = (bool(bits & RADAR_BIT) or (bool(bits & BAND_BIT) and has_l)) and wr > 0
        if bits & FREE_BIT and not has_l:
            rad = False
        value[bits] = wl * lid + wr * rad
        codes[bits] = (Source.FUSED if lid and rad else Source.LIDAR if lid
                       else Source.RADAR if rad else Source.NONE)
    return value, codes


def directions(n: int, amin: float, inc: float) -> tuple[F32, F32]:
    theta = amin + inc * np.arange(n, dtype=np.float64)
    return np.cos(theta).astype(np.float32), np.sin(theta).astype(np.float32)


def grid_cast(rl: F64, cos_t: F32, sin_t: F32, grid: Grid, amin: float, inc: float,
              k_radar: I64, r_bits: npt.NDArray[np.uint8], k_band: I64, band: float,
              value: F64, code: npt.NDArray[np.int8]) -> tuple[F32, F32, I64]:
    """The old ``grid_fuse`` kernel, in numpy: (ranges, codes, winning cell key per beam)."""
    n = rl.size
    kl = grid.point_keys(rl, cos_t, sin_t)
    kl[~np.isfinite(rl)] = -1
    l_cells = np.unique(kl[kl >= 0])
    in_radar = member(k_radar, l_cells)
    bits = r_bits.copy()
    if k_radar.size:
        hit = l_cells[in_radar]
        bits[np.searchsorted(k_radar, hit)] |= LIDAR_BIT
    new = l_cells[~in_radar]
    new_bits = (LIDAR_BIT | (member(k_band, new) * BAND_BIT)).astype(np.uint8)
    cells = np.concatenate((k_radar, new))
    bits = np.concatenate((bits, new_bits))
    lo, cnt, dist = _kernels.cones(np.ascontiguousarray(cells), grid.res, grid.half,
                                   grid.padded, amin, inc, n)
    fin = np.isfinite(rl)
    r_free = np.where(fin, rl - band, -np.inf)
    j_of = np.repeat(np.arange(cells.size), cnt)
    first = np.repeat(lo, cnt) % n if n else np.zeros(0, np.int64)
    t = np.arange(j_of.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    beam = (first + t) % n if n else t
    radar_only = (bits & (LIDAR_BIT | RADAR_BIT)) == RADAR_BIT
    seen = np.zeros(cells.size, dtype=bool)
    np.logical_or.at(seen, j_of, r_free[beam] >= dist[j_of])
    bits[radar_only & seen] |= FREE_BIT
    v = value[bits]
    keep = v[j_of] > 0
    j_of, beam = j_of[keep], beam[keep]
    best_d = np.full(n, np.inf)
    best_c = np.zeros(n, dtype=np.int8)
    best_k = np.full(n, -1, dtype=np.int64)
    if j_of.size:
        order = np.lexsort((j_of, dist[j_of], -v[j_of], beam))
        b_sorted = beam[order]
        firsts = order[np.r_[True, b_sorted[1:] != b_sorted[:-1]]]
        bb, jj = beam[firsts], j_of[firsts]
        best_d[bb] = dist[jj]
        best_c[bb] = code[bits[jj]]
        best_k[bb] = cells[jj]
    return best_d.astype(np.float32), best_c.astype(np.float32), best_k


def cell_means(keys: I64, values: F64) -> tuple[I64, F64]:
    ok = keys >= 0
    k, v = keys[ok], values[ok]
    if not k.size:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    order = np.argsort(k, kind="stable")
    k, v = k[order], v[order]
    uniq, start = np.unique(k, return_index=True)
    sums = np.add.reduceat(v, start)
    counts = np.diff(np.append(start, k.size))
    return uniq, sums / counts


def lookup(keys: I64, means: F64, want: I64) -> F64:
    out = np.full(want.shape, np.nan)
    if keys.size:
        pos = np.minimum(np.searchsorted(keys, want), keys.size - 1)
        hit = keys[pos] == want
        out[hit] = means[pos[hit]]
    return out


def measured_ranges(grid: Grid, rl: F64, rr: F64, cos_t: F32, sin_t: F32, ranges: F32,
                    codes: F32, winner: I64, radar_points: tuple[I64, F64]) -> F32:
    out = np.array(ranges, dtype=np.float32)
    got = winner >= 0
    if not got.any():
        return out
    lid = (codes == Source.LIDAR) | (codes == Source.FUSED)
    rad = (codes == Source.RADAR) | (codes == Source.FUSED)
    kl = grid.point_keys(rl, cos_t, sin_t)
    kr = grid.point_keys(rr, cos_t, sin_t)
    l_keys, l_means = cell_means(kl, rl)
    r_keys, r_sorted = radar_points
    r_keys, r_means = cell_means(r_keys, r_sorted)
    cand = np.full(len(out), np.nan)
    own_l = got & lid & (kl == winner)
    cand[own_l] = rl[own_l]
    own_r = got & rad & ~own_l & (kr == winner)
    cand[own_r] = rr[own_r]
    rest = got & np.isnan(cand)
    cl = lookup(l_keys, l_means, winner[rest])
    cr = lookup(r_keys, r_means, winner[rest])
    cand[rest] = np.where(lid[rest] & ~np.isnan(cl), cl, np.where(rad[rest], cr, np.nan))
    use = ~np.isnan(cand)
    out[use] = cand[use].astype(np.float32)
    return out


def fuse_gridbased(lidar: Scan, radar_fixed: Scan, params: FusionParams) -> Scan:
    r_f = fusion_range(radar_fixed.ranges, params.alpha)
    grid = Grid(float(params.res), float(params.grid_radius))
    band = BAND_SIGMAS * float(params.sigma_radar)
    rr, k_radar, k_band, r_bits, radar_points = radar_layer(radar_fixed, lidar, grid, band)
    amin, inc, n = float(lidar.angle_min), float(lidar.angle_increment), len(lidar)
    cos_t, sin_t = directions(n, amin, inc)
    value, code = weights(float(params.gridbasedFusion_weight))
    rl = lidar_arrays(lidar)[0]
    ranges, codes, winner = grid_cast(rl, cos_t, sin_t, grid, amin, inc, k_radar, r_bits,
                                      k_band, band, value, code)
    if params.gridbased_range == "measurement":
        ranges = measured_ranges(grid, rl, rr, cos_t, sin_t, ranges, codes, winner,
                                 radar_points)
    return fused_scan(lidar, radar_fixed, ranges, codes, r_f)


STRATEGIES = {"heuristic": fuse_heuristic, "model": fuse_model,
              "gridbased": fuse_gridbased}
