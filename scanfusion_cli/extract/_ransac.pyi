import numpy as np
import numpy.typing as npt

def fit(pts: npt.NDArray[np.float64], need: int, h: int, thr: float, min_left: float,
        rng: np.random.Generator, max_gap: float, occlusion: bool, chord: float,
        clear_factor: float, open_bearings: npt.NDArray[np.float64]
        ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.float64], npt.NDArray[np.float64],
                   npt.NDArray[np.int64]]: ...
def near(points: npt.NDArray[np.float64], lines: npt.NDArray[np.float64],
         segments: npt.NDArray[np.float64], distance: float,
         margin: float) -> npt.NDArray[np.bool_]: ...
def tls(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, float, float]: ...
