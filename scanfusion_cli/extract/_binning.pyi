from typing import Any

import numpy as np
import numpy.typing as npt
from typing_extensions import disjoint_base

ATAN_ERR: float

def azimuth_bins(x: npt.NDArray[np.float32], y: npt.NDArray[np.float32],
                 n: int) -> npt.NDArray[np.int32]: ...
def fast_atan2(y: npt.NDArray[np.float32],
               x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
@disjoint_base
class PassBuffers:
    def __init__(self, capacity: int) -> None: ...
    @property
    def capacity(self) -> int: ...

def scan_pass(xyz: npt.NDArray[np.float32], ring: npt.NDArray[np.uint16] | None, n: int,
              min_range: float, cut_max: float, obst_max: float, room_lo: float,
              room_hi: float, obj_lo: float, obj_hi: float, a_lo: float = ...,
              a_hi: float = ..., inc: float = ...,
              buffers: PassBuffers | None = ...) -> dict[str, Any]: ...
def pick_ring(bins: npt.NDArray[np.int32], r: npt.NDArray[np.float32],
              index: npt.NDArray[np.int64], ring: npt.NDArray[np.int32],
              cut_ok: npt.NDArray[np.uint8], which: int,
              n: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]: ...
def pick_band(bins: npt.NDArray[np.int32], r: npt.NDArray[np.float32],
              index: npt.NDArray[np.int64], t: npt.NDArray[np.float64],
              cut_ok: npt.NDArray[np.uint8], t_max: float,
              n: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]: ...
def ring_picks(bins: npt.NDArray[np.int32], r: npt.NDArray[np.float32],
               index: npt.NDArray[np.int64], ring: npt.NDArray[np.int32],
               cut_ok: npt.NDArray[np.uint8], t: npt.NDArray[np.float64],
               cands: npt.NDArray[np.int32], counts: npt.NDArray[np.int64], n: int,
               picks: bool) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64] | None,
                                     npt.NDArray[np.float32] | None]: ...
def plane_peaks(z: npt.NDArray[np.float32] | npt.NDArray[np.float64], origin_z: float,
                max_height: float, half: float, min_share: float, ratio: float, margin: float,
                offsets: npt.NDArray[np.int64], buffers: PassBuffers | None = ...
                ) -> tuple[int, npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def plane_members(z: npt.NDArray[np.float32] | npt.NDArray[np.float64], centre: float,
                  half: float, origin_z: float, max_height: float) -> npt.NDArray[np.int64]: ...
def plane_candidate(z: npt.NDArray[np.float32] | npt.NDArray[np.float64],
                    r: npt.NDArray[np.float32] | npt.NDArray[np.float64], with_r: bool,
                    h: float, half: float, sel_half: float, origin_z: float, max_height: float,
                    q_lo: float, q_hi: float, rel_slack: float,
                    buffers: PassBuffers | None = ...) -> tuple[int, float, float, int, float]: ...
def beam_points(pick: npt.NDArray[np.int64], xyz: npt.NDArray[np.float32], angle_min: float,
                inc: float) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64],
                                     npt.NDArray[np.float64]]: ...
def ring_picks_linked(head: npt.NDArray[np.int32], nxt: npt.NDArray[np.int32],
                      bins: npt.NDArray[np.int32], r: npt.NDArray[np.float32],
                      index: npt.NDArray[np.int64], t: npt.NDArray[np.float64],
                      cands: npt.NDArray[np.int32], counts: npt.NDArray[np.int64], n: int
                      ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64],
                                 npt.NDArray[np.float32]]: ...
