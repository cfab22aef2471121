import numpy as np
import numpy.typing as npt

from scanfusion_cli.types import F32, F64

def heuristic(lidar: F64, inten: F32, radar: F64, r_f: float, d_f: float,
              w: float) -> tuple[npt.NDArray[np.int8], F32, F32]: ...
def model(lidar: F64, inten: F32, radar: F64, r_f: float, p: float, b: float, c: float,
          d: float, a: float, band: float, lidar_min_f: float,
          radar_max_f: float) -> tuple[F64, F32, F32]: ...
def cast(lo: npt.NDArray[np.int64], count: npt.NDArray[np.int64], dist: F64,
         bits: npt.NDArray[np.uint8], r_free: F64, value: F64, code: npt.NDArray[np.int8],
         n: int, lidar_bit: int, radar_bit: int, free_bit: int) -> tuple[F32, F32]: ...
def cones(cells: npt.NDArray[np.int64], res: float, half: float, padded: int, amin: float,
          inc: float, n: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], F64]: ...
def fusion_range(ranges: F64, alpha: float) -> float: ...
def grid_layer(rad_r: F64, rad_c: F64, rad_s: F64, offsets: F64, res: float, half: float,
               padded: int, side: int, amin: float, inc: float, rr: F64, cos_t: F32,
               sin_t: F32, radar_bit: int, band_bit: int
               ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8], npt.NDArray[np.int64],
                          npt.NDArray[np.int64], F64, F64, npt.NDArray[np.int64],
                          npt.NDArray[np.int64]]: ...
def grid_fuse(rl: F64, cos_t: F32, sin_t: F32, res: float, half: float, padded: int,
              side: int, amin: float, inc: float, k_radar: npt.NDArray[np.int64],
              r_bits: npt.NDArray[np.uint8], r_lo: npt.NDArray[np.int64],
              r_cnt: npt.NDArray[np.int64], r_dist: F64, r_mean: F64,
              k_band: npt.NDArray[np.int64], rr: F64, kr: npt.NDArray[np.int64], band: float,
              value: F64, code: npt.NDArray[np.int8], lidar_bit: int, radar_bit: int,
              band_bit: int, free_bit: int, measured: bool) -> tuple[F32, F32]: ...
def nearest_bearing(src: F64, dst: F64, two_pi: float
                    ) -> tuple[npt.NDArray[np.int64], F64]: ...
