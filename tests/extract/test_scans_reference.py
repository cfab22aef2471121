"""The fast paths of extract_scans (issue 22: extraction <= 1 ms a frame) against the plain
ones they replaced, exactly, on asymmetric random and organised frames.

- The floor/ceiling plane search: the kernel's histogram, its spread bounds and its median
  against the numpy implementation it replaced (``_plane_heights_numpy``, kept here verbatim
  as the reference), including spreads on the PLANE_MIN_SPREAD_M boundary (where the exact
  percentiles decide), heights of -0.0, far heights and float32 against float64 input.
- The cut's ring choice from the pass's ring lists against the full scan over the kept points
  (``ring_picks``, kept for inferred rings).
- The pass's SLAM and obstacle picks on an organised cloud (runs of points in one bin, equal
  ranges) against a per-point fold in Python.
- A scan's beams, points and open rays against numpy's gather.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from scanfusion_cli.config import ExtractParams
from scanfusion_cli.extract import _binning, extract_scans
from scanfusion_cli.extract import scans as S
from scanfusion_cli.types import Cloud


def _plane_heights_numpy(z: npt.ArrayLike, origin_z: float = 0.0,
                         r: npt.ArrayLike | None = None) -> dict[str, float]:
    """scans.plane_heights as it was before the kernel (git ca07fba), numpy throughout."""
    z = np.asarray(z, dtype=np.float64).ravel()
    keep = np.isfinite(z) & (np.abs(z - origin_z) <= S.PLANE_MAX_HEIGHT_M)
    rr = None if r is None else np.asarray(r, dtype=np.float64).ravel()[keep]
    z = z[keep]
    out: dict[str, float] = {}
    if z.size < 200:
        return out
    step = S.PLANE_HALF_M * 2 / 3
    lo = float(z.min()) - 0.5
    counts = np.bincount(np.floor((z - lo) / step).astype(np.int64)).astype(np.float64)
    counts = np.concatenate([np.zeros(16), counts, np.zeros(16)])
    slab = np.convolve(counts, np.ones(3), mode="same")
    k = np.arange(slab.size)
    near = np.zeros_like(slab)
    offsets = list(range(5, 16, 3))
    for o in offsets:
        near += np.roll(slab, o) + np.roll(slab, -o)
    near /= 2 * len(offsets)
    peak = ((slab >= S.PLANE_MIN_SHARE * z.size) & (slab >= S.PLANE_PEAK_RATIO * near)
            & (slab >= np.roll(slab, 1)) & (slab >= np.roll(slab, -1)))
    height = lo + (k - 16 + 0.5) * step
    below = np.flatnonzero(peak & (height < origin_z - S.PLANE_BIN_M))
    above = np.flatnonzero(peak & (height > origin_z + S.PLANE_BIN_M))
    if rr is not None:
        def spread(i: int) -> bool:
            on = np.abs(z - height[i]) <= S.PLANE_HALF_M
            if not on.any():
                return False
            lo_r, hi_r = np.percentile(rr[on], [10, 90])
            return bool(hi_r - lo_r >= S.PLANE_MIN_SPREAD_M)

        below = np.array([i for i in below if spread(int(i))], dtype=np.int64)
        above = np.array([i for i in above if spread(int(i))], dtype=np.int64)
    for name, idx in (("floor", below[:1]), ("ceiling", above[-1:])):
        if idx.size:
            c = float(height[idx[0]])
            sel = z[np.abs(z - c) <= S.PLANE_HALF_M * 1.5]
            out[name] = float(np.median(sel)) if sel.size else c
    return out


def _same(a: dict[str, float], b: dict[str, float]) -> None:
    """Equal as bits (a median of -0.0 against +0.0 counts as a difference)."""
    assert a.keys() == b.keys()
    for key in a:
        assert np.float64(a[key]).tobytes() == np.float64(b[key]).tobytes(), (key, a, b)


def _room_heights(rng: np.random.Generator, n: int, floor: float, ceiling: float,
                  spread_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Heights and horizontal distances: walls at every height, a floor and a ceiling whose
    points spread over spread_m of distance, clutter, invalid values."""
    walls = rng.uniform(floor, ceiling, n)
    fl = rng.normal(floor, 0.01, n // 8)
    ce = rng.normal(ceiling, 0.01, n // 10)
    box = rng.normal(floor + 0.6, 0.004, n // 40)  # a box top: a plane of one distance
    z = np.concatenate([walls, fl, ce, box])
    r = np.concatenate([rng.uniform(0.5, 9.0, n), rng.uniform(1.0, 1.0 + spread_m, fl.size),
                        rng.uniform(0.8, 6.0, ce.size), np.full(box.size, 2.25)])
    perm = rng.permutation(z.size)
    z, r = z[perm], r[perm]
    z[rng.random(z.size) < 0.01] = np.nan
    z[:3] = (1e30, -3e38, np.inf)
    return z, r


@pytest.mark.parametrize("seed", range(12))
def test_plane_heights_are_the_numpy_ones(seed: int) -> None:
    rng = np.random.default_rng(seed)
    floor, ceiling = rng.uniform(-1.2, -0.2), rng.uniform(0.8, 3.5)
    spread_m = [0.05, 0.29, 0.31, 3.0][seed % 4]
    z, r = _room_heights(rng, int(rng.integers(150, 30_000)), floor, ceiling, spread_m)
    oz = float(rng.uniform(-0.1, 0.3))
    _same(S.plane_heights(z, oz), _plane_heights_numpy(z, oz))
    _same(S.plane_heights(z, oz, r), _plane_heights_numpy(z, oz, r))
    # float32 heights and radii, as extract_scans hands them over (radius: the exact ones)
    z32, r32 = z.astype(np.float32), r.astype(np.float32)
    got = S._planes(z32, oz, r32, lambda idx: r32[idx].astype(np.float64))
    _same(got, _plane_heights_numpy(z32, oz, r32))


def test_a_plane_spread_on_the_boundary_is_decided_by_the_exact_percentiles() -> None:
    """Floor radii whose 10th-90th percentile spread is PLANE_MIN_SPREAD_M to a few ulps: the
    kernel's bounds cannot decide it and numpy's percentiles of the exact radii do."""
    rng = np.random.default_rng(4)
    walls = rng.uniform(-0.4, 2.5, 20_000)
    floor = np.full(2_001, -0.5)
    found = []
    for delta in (-1e-9, 1e-9):
        fr = np.linspace(2.0, 2.0 + (S.PLANE_MIN_SPREAD_M + delta) / 0.8, floor.size)
        z = np.concatenate([walls, floor])
        r = np.concatenate([rng.uniform(0.5, 9.0, walls.size), fr])
        want = _plane_heights_numpy(z, 0.0, r)
        _same(S.plane_heights(z, 0.0, r), want)
        found.append("floor" in want)
        _, below, _ = _binning.plane_peaks(z, 0.0, S.PLANE_MAX_HEIGHT_M, S.PLANE_HALF_M,
                                           S.PLANE_MIN_SHARE, S.PLANE_PEAK_RATIO,
                                           S.PLANE_BIN_M, S.PLANE_NEAR_BINS)
        n_on, d_lo, d_hi, _, _ = _binning.plane_candidate(
            z, r, True, float(below[0]), S.PLANE_HALF_M, S.PLANE_HALF_M * 1.5, 0.0,
            S.PLANE_MAX_HEIGHT_M, 0.1, 0.9, S.PLANE_RADIUS_SLACK)
        assert n_on == floor.size and d_lo < S.PLANE_MIN_SPREAD_M <= d_hi
    assert found == [False, True]


def test_a_median_of_minus_zero_is_numpys_plus_zero() -> None:
    z = np.concatenate([np.random.default_rng(1).uniform(0.5, 2.5, 5_000), np.full(800, -0.0)])
    got = S.plane_heights(z, 0.2)
    assert got == _plane_heights_numpy(z, 0.2) and math.copysign(1.0, got["floor"]) == 1.0


def _organised(seed: int, nan_share: float, shuffled: bool = False) -> Cloud:
    """One asymmetric VLP-16-like turn (azimuth-major: a column of 16 points per azimuth, runs
    of one bin): walls off centre, a floor 0.6 m below, some columns twice (equal ranges in
    a bin), no-returns. shuffled: the columns in random order (a bin's points in several runs,
    its ties across them)."""
    rng = np.random.default_rng(seed)
    az = np.radians(np.arange(1800) * 0.2 - 180.0 + rng.uniform(0, 0.2))
    el = np.radians(np.arange(-15.0, 16.0, 2.0))
    a, e = np.meshgrid(az, el, indexing="ij")
    rng_m = rng.uniform(1.0, 3.0) + 6.0 * np.abs(np.cos(a - 0.4)) + rng.normal(0, 0.03, a.shape)
    with np.errstate(divide="ignore"):
        to_floor = np.where(e < 0, -0.6 / np.sin(e), np.inf)  # a floor 0.6 m below
    rng_m = np.minimum(rng_m, to_floor + rng.normal(0, 0.01, a.shape))
    xyz = np.stack((rng_m * np.cos(e) * np.cos(a), rng_m * np.cos(e) * np.sin(a),
                    rng_m * np.sin(e)), axis=-1).astype(np.float32)
    xyz[1::5] = xyz[0:-1:5]  # columns repeated: equal ranges in a bin, the later point wins
    if shuffled:
        xyz = xyz[rng.permutation(xyz.shape[0])]
    xyz = xyz.reshape(-1, 3)
    xyz[rng.random(xyz.shape[0]) < nan_share] = np.nan
    ring = np.tile(np.arange(16, dtype=np.uint16), 1800)
    return Cloud(1, "velodyne", xyz, ring=ring, width=1800, height=16)


def _fold_picks(k: dict[str, object], xyz: np.ndarray, n: int, p: ExtractParams
                ) -> tuple[list[int], list[int]]:
    """Per bin, point by point in input order: the furthest SLAM point and the nearest obstacle
    point (later on ties), from the pass's kept points, bins and ranges."""
    slam_i, slam_r = [-1] * n, [-math.inf] * n
    obst_i, obst_r = [-1] * n, [math.inf] * n
    idx = np.asarray(k["index"]).tolist()
    bins = np.asarray(k["bin"]).tolist()
    rr = np.asarray(k["r"]).tolist()
    cut2, obst2 = float(p.range_max) ** 2, S.obstacle_range_max(p) ** 2
    for i, b, r in zip(idx, bins, rr, strict=True):
        x, y, z = (float(v) for v in xyz[i])
        r2 = x * x + y * y
        if r2 <= cut2 and p.room_height_min <= z <= p.room_height_max and r >= slam_r[b]:
            slam_i[b], slam_r[b] = i, r
        if r2 <= obst2 and p.object_height_min <= z <= p.object_height_max and r <= obst_r[b]:
            obst_i[b], obst_r[b] = i, r
    return slam_i, obst_i


def _pass(cloud: Cloud, p: ExtractParams) -> dict[str, object]:
    return _binning.scan_pass(
        cloud.xyz, cloud.ring, 720, float(p.min_point_range), float(p.range_max),
        S.obstacle_range_max(p), float(p.room_height_min), float(p.room_height_max),
        float(p.object_height_min), float(p.object_height_max))


@pytest.mark.parametrize("seed,nan_share,shuffled",
                         [(0, 0.0, False), (1, 0.2, False), (2, 0.6, False), (5, 0.1, True)])
def test_organised_cloud_picks_are_the_point_by_point_fold(seed: int, nan_share: float,
                                                          shuffled: bool) -> None:
    cloud = _organised(seed, nan_share, shuffled)
    p = ExtractParams()
    k = _pass(cloud, p)
    slam_i, obst_i = _fold_picks(k, cloud.xyz, 720, p)
    assert sum(i >= 0 for i in slam_i) > 300  # the scans have points
    np.testing.assert_array_equal(k["slam"][0], slam_i)
    np.testing.assert_array_equal(k["obst"][0], obst_i)


@pytest.mark.parametrize("seed,nan_share", [(3, 0.0), (4, 0.3)])
def test_cut_ring_from_the_ring_lists_is_the_full_scan_one(seed: int, nan_share: float) -> None:
    cloud = _organised(seed, nan_share)
    k = _pass(cloud, ExtractParams())
    kept = S._Kept(k["index"], k["bin"], k["r"], k["t"], k["ring"], k["cut_ok"],
                   k["ring_count"], k["ring_tsum"], (k["ring_head"], k["ring_next"]))
    ring, spread, (pick, rng_m) = S._nearest_horizontal_ring(kept, 720)
    ring0, spread0, (pick0, rng0) = S._nearest_horizontal_ring(
        kept._replace(ring_lists=None), 720)
    assert ring == ring0 == 8 and spread == spread0  # the +1 deg laser
    np.testing.assert_array_equal(pick, pick0)
    np.testing.assert_array_equal(rng_m, rng0)
    # every ring's list holds its cut_ok points, latest first
    head, nxt = k["ring_head"], k["ring_next"]
    for g in range(16):
        got, j = [], int(head[g])
        while j >= 0:
            got.append(j)
            j = int(nxt[j])
        want = np.flatnonzero((k["ring"] == g) & (k["cut_ok"] == 1))[::-1]
        np.testing.assert_array_equal(got, want)


def test_beam_points_are_numpys_gather() -> None:
    rng = np.random.default_rng(9)
    xyz = rng.normal(0, 5, (4000, 5)).astype(np.float32)[:, 1:4]  # a strided view
    pick = rng.integers(-1, 4000, 360).astype(np.int64)
    beams, xy, open_rays = _binning.beam_points(pick, xyz, -math.pi, 2 * math.pi / 360)
    want = np.flatnonzero(pick >= 0)
    np.testing.assert_array_equal(beams, want)
    np.testing.assert_array_equal(xy, xyz[pick[want], :2].astype(np.float64))
    np.testing.assert_array_equal(
        open_rays, -math.pi + (2 * math.pi / 360) * np.flatnonzero(pick < 0))


@pytest.mark.parametrize("seed", range(3))
def test_extract_scans_planes_are_the_numpy_ones(seed: int) -> None:
    """The warning's planes come from the pass's float32 points as the numpy search had them
    from xyz[kept] (heights as float64, distances numpy's hypot)."""
    cloud = _organised(seed + 10, 0.1)
    p = ExtractParams()
    k = _pass(cloud, p)
    pts = cloud.xyz[k["index"]]
    want = _plane_heights_numpy(pts[:, 2], 0.0, np.hypot(pts[:, 0], pts[:, 1]))
    got = S._planes(k["z"], 0.0, k["r"],
                    lambda idx: np.hypot(k["x"][idx], k["y"][idx]).astype(np.float64))
    assert want  # the floor of the room is found
    _same(got, want)
    extract_scans(cloud, p)  # and the whole extraction runs on it


def test_ring_order_statistics_are_the_sorted_values_exactly() -> None:
    """The cut ring's order statistics (median's two middle values, nearest-rank 5th and 95th
    percentiles) are the values of those ranks of the sorted tangents, for every small count and
    with repeated values."""
    rng = np.random.default_rng(8)
    for n in [*range(1, 42), 1799, 1800]:
        t = np.round(rng.normal(0.0, 0.01, n), 3 if n % 3 == 0 else 12)  # ties when rounded
        z = np.zeros(n, dtype=np.int32)
        stats, _, _ = _binning.ring_picks(z, np.ones(n, np.float32), np.arange(n), z,
                                          np.ones(n, np.uint8), t, np.array([0], np.int32),
                                          np.array([n]), 8, False)
        srt = np.sort(t)
        k = n - 1
        want = [srt[k // 2], srt[n // 2], srt[round(0.05 * k)], srt[round(0.95 * k)]]
        np.testing.assert_array_equal(stats[0], want)


def test_order_statistics_of_equal_values() -> None:
    for n in (1, 2, 5, 1800):
        t = np.full(n, 0.25)
        z = np.zeros(n, dtype=np.int32)
        stats, _, _ = _binning.ring_picks(z, np.ones(n, np.float32), np.arange(n), z,
                                          np.ones(n, np.uint8), t, np.array([0], np.int32),
                                          np.array([n]), 8, False)
        np.testing.assert_array_equal(stats[0], [0.25] * 4)


def _scans_bytes(cloud: Cloud, p: ExtractParams) -> list[bytes]:
    v = extract_scans(cloud, p)
    out = []
    for s in v:
        out += [s.ranges.tobytes(), s.intensities.tobytes(),
                np.asarray(s.extra["points"]).tobytes(), np.asarray(s.extra["beams"]).tobytes()]
    return out


@pytest.mark.filterwarnings("ignore::scanfusion_cli.extract.scans.PlaneInBandWarning")
def test_reused_buffers_give_every_cloud_its_own_scans() -> None:
    """The kernels' per-thread buffers (scans._take_buffers) hold nothing over from the cloud
    before: a big cloud, a smaller one, the big one again, and each in threads at once, give the
    scans of a first call; a nested call (from a warning handler) gets buffers of its own."""
    import threading
    import warnings

    p = ExtractParams()
    big, small = _organised(20, 0.1), _organised(21, 0.3)
    small = Cloud(1, "velodyne", small.xyz[:9_000], ring=small.ring[:9_000])
    first_big, first_small = _scans_bytes(big, p), _scans_bytes(small, p)
    assert _scans_bytes(big, p) == first_big and _scans_bytes(small, p) == first_small
    results: dict[int, list[bytes]] = {}

    def work(i: int) -> None:
        for _ in range(3):
            results[i] = _scans_bytes(big if i % 2 else small, p)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(results[i] == (first_big if i % 2 else first_small) for i in range(4))
    # a warning handler that extracts another cloud while the outer call holds the buffers
    nested: list[list[bytes]] = []
    show = warnings.showwarning

    def handler(*args: object, **kw: object) -> None:
        if not nested:  # the nested extraction warns too: once
            nested.append([])
            nested[0] = _scans_bytes(small, p)

    cloud = Cloud(1, "velodyne", big.xyz.copy(), ring=big.ring)
    cloud.xyz[:5, 0] = np.inf  # an InvalidPointsWarning while the buffers are taken
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = handler
        try:
            inner_outer = _scans_bytes(cloud, p)
        finally:
            warnings.showwarning = show
    assert nested and all(n == first_small for n in nested)
    plain = cloud.xyz.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert inner_outer == _scans_bytes(Cloud(1, "velodyne", plain, ring=big.ring), p)
