import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

def heuristic(lidar: F64, inten: F32, radar: F64, r_f: float, d_f: float,
              w: float) -> tuple[npt.NDArray[np.int8], F32, F32]: ...
def model(lidar: F64, inten: F32, radar: F64, r_f: float, p: float, b: float, c: float,
          d: float, a: float, band: float, lidar_min_f: float,
          radar_max_f: float) -> tuple[F64, F32, F32]: ...
def cast(lo: npt.NDArray[np.int64], count: npt.NDArray[np.int64], dist: F64,
         bits: npt.NDArray[np.uint8], r_free: F64, value: F64, code: npt.NDArray[np.int8],
         n: int, lidar_bit: int, radar_bit: int, free_bit: int) -> tuple[F32, F32]: ...
