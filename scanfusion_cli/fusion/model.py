"""Model-based fusion (document section 3.2): a smooth weight f per beam built of sigmoids.

    S[i] = f(i) S_L[i] + (1 - f(i)) S*_R[i],        dS = S_L - S*_R,
    f = ((sig_I * sig_II * (1 - sig_RF) + sig_RF) * (1 - sig_FS)) + sig_FS,

with S_L the LiDAR range, S*_R the fixed radar resampled onto the LiDAR grid by nearest
bearing, and sig(x) = 1 / (1 + exp(-x)):

- sig_I  = 1 / (1 + exp(-p dS))        (Type I: LiDAR shorter than radar -> 0, radar wins)
- sig_II = 1 / (1 + exp(b (dS - c)))   (Type II: LiDAR far beyond the radar -> 0, radar wins)
- sig_RF = 1 / (1 + exp(-d (S_L - R_F)))
- sig_FS = L * 1 / (1 + exp(-a (|dS| - w))),   w = ln(9) / p,   L = 1 on a RANSAC line, else 0

**The two misprints of the document, and the forms used.** The document prints
sig_RF = 1/(1+exp(d (S_L + R_F))), which does not depend on where S_L lies relative to R_F
(it is ~0 for every range); the text says only the LiDAR contributes outside the fusion range,
so sig_RF must rise to 1 where S_L > R_F: the form above (0.5 at S_L = R_F). It prints
sig_FS = 1/(1+exp(-a dS)), a copy of sig_I with no line evidence in it; the text says sig_FS
expresses "free sight" predicted by the RANSAC lines, so it must rise to 1 on line points. It is
gated by the disagreement |dS| as well, so that, exactly like the heuristic's rule 1, the line
evidence overrides the radar only where the two sensors disagree by more than the fusion band;
inside the band a line point is fused like any other. Without that gate (sig_FS = L) every line
point would be LiDAR even where LiDAR and radar agree, while the heuristic fuses it (rule 6),
and the model could not agree with the heuristic on walls, which is most of a scan.

**The band.** p defines the band: sig_I crosses 0.1 / 0.9 at dS = -w / +w with w = ln(9) / p,
so with p = ln(9) / dF (the default) the model's band is the heuristic's. sig_FS uses the same
w (not dF) so that the model depends on its own parameters only. With large gains b, d, a the
codes below coincide with the heuristic's rules 1-6 (sig_RF = step at R_F, sig_FS = step at
|dS| = w on lines, sig_II = step at dS = c).

**How inf enters.**

- LiDAR no return (S_L = inf), radar finite: dS = +inf, so sig_I = 1, sig_II = 0, and sig_RF = 0
  (inf is not "beyond R_F": the heuristic's rule 2 excludes it), sig_FS = 0 (no point, no line):
  f = 0 -> the radar's range (Type II). f is set to exactly 0 there so that no 0 * inf appears.
- radar no return (S*_R = inf), LiDAR finite: dS = -inf, so sig_I = 0, sig_II = 1, and on a
  line sig_FS = 1 (|dS| = inf is outside the band): f = sig_RF (1 - sig_FS) + sig_FS. Beyond
  R_F or on a line f -> 1: the LiDAR's range; inside R_F off a line f -> 0: the radar's reading,
  "free space", i.e. no return (code 0), the heuristic's rule 7. With one range infinite there
  is nothing to blend: f >= 0.5 gives the LiDAR's range, f < 0.5 no return.
- both no return: code 0, range +inf.

The sigmoids are evaluated on finite values only, with their argument clipped to +-500, so
np.exp never overflows and no warning is raised. f is in [0, 1], and the range of a beam with
0 < f < 1 lies between the two finite inputs. Source code per beam: f >= 0.9 LiDAR,
f <= 0.1 radar, else fused.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from scanfusion_cli.config import FusionParams
from scanfusion_cli.fusion.common import (
    F64,
    fused_scan,
    fusion_range,
    lidar_inputs,
    radar_on_lidar_grid,
)
from scanfusion_cli.types import Scan, Source

I8 = npt.NDArray[np.int8]

LIDAR_MIN_F = 0.9  # f >= this: the beam is reported as LiDAR
RADAR_MAX_F = 0.1  # f <= this: the beam is reported as radar
_CLIP = 500.0  # exp(500) = 1.4e217 is finite in float64


def sigmoid(x: npt.ArrayLike) -> F64:
    """1 / (1 + exp(-x)), float64, without overflow (the argument is clipped to +-500)."""
    z = np.clip(np.asarray(x, dtype=np.float64), -_CLIP, _CLIP)
    return np.asarray(1.0 / (1.0 + np.exp(-z)), dtype=np.float64)


def model_weight(
    r_lidar: npt.ArrayLike,
    r_radar: npt.ArrayLike,
    on_line: npt.ArrayLike,
    r_f: float,
    params: FusionParams,
) -> F64:
    """f per beam, (n,) float64 in [0, 1].

    r_lidar, r_radar: (n,) metres, +inf = no return; on_line: (n,) bool; r_f: metres.
    Uses p, b, c, d, a of ``params``. Both-inf beams get f = 0 (their code is 0 regardless).
    """
    sl = np.asarray(r_lidar, dtype=np.float64)
    sr = np.asarray(r_radar, dtype=np.float64)
    line = np.asarray(on_line, dtype=bool)
    fl = np.isfinite(sl)
    fr = np.isfinite(sr)
    both = fl & fr
    sl0 = np.where(both, sl, 0.0)
    ds = np.where(both, sl - np.where(both, sr, 0.0), 0.0)
    p = params.p_effective
    band = math.log(9.0) / p
    sig_i = sigmoid(p * ds)
    sig_ii = sigmoid(-params.b * (ds - params.c))
    sig_rf = sigmoid(params.d * (sl0 - r_f))
    sig_fs = np.where(line, sigmoid(params.a * (np.abs(ds) - band)), 0.0)
    f = (sig_i * sig_ii * (1.0 - sig_rf) + sig_rf) * (1.0 - sig_fs) + sig_fs
    f = np.clip(f, 0.0, 1.0)
    # radar without a return: dS = -inf -> sig_I = 0, sig_II = 1, |dS| outside the band
    rf_l = sigmoid(params.d * (np.where(fl, sl, 0.0) - r_f))
    fs_l = line.astype(np.float64)
    f = np.where(fl & ~fr, rf_l * (1.0 - fs_l) + fs_l, f)
    f = np.where(~fl, 0.0, f)  # LiDAR without a return: radar (or nothing)
    return np.asarray(f, dtype=np.float64)


def combine(r_lidar: npt.ArrayLike, r_radar: npt.ArrayLike, f: npt.ArrayLike) -> tuple[F64, I8]:
    """Ranges (n,) float64 metres and source codes (n,) int8 from the weights f."""
    sl = np.asarray(r_lidar, dtype=np.float64)
    sr = np.asarray(r_radar, dtype=np.float64)
    w = np.asarray(f, dtype=np.float64)
    fl = np.isfinite(sl)
    fr = np.isfinite(sr)
    both = fl & fr
    codes = np.where(
        w >= LIDAR_MIN_F, Source.LIDAR, np.where(w <= RADAR_MAX_F, Source.RADAR, Source.FUSED)
    ).astype(np.int8)
    only_l = fl & ~fr  # the radar saw nothing: the LiDAR's range, or free space
    codes[only_l] = np.where(w[only_l] >= 0.5, Source.LIDAR, Source.NONE)
    codes[~fl & fr] = Source.RADAR
    codes[~fl & ~fr] = Source.NONE
    a = np.where(both, sl, 0.0)
    b = np.where(both, sr, 0.0)
    blend = np.clip(b + w * (a - b), np.minimum(a, b), np.maximum(a, b))
    out = np.where(both, blend, np.where(fr, sr, np.inf))
    out = np.where(only_l & (codes == Source.LIDAR), np.where(fl, sl, 0.0), out)
    out = np.where(codes == Source.NONE, np.inf, out)
    return out, codes


def fuse_model(lidar: Scan, radar_fixed: Scan, params: FusionParams) -> Scan:
    """Model-based fusion of one LiDAR scan with /mpr_scan_fixed.

    lidar: n beams (intensities 1.0 on RANSAC lines); radar_fixed: the output of
    :func:`~scanfusion_cli.fusion.radar.fix_radar`. Uses p, b, c, d, a and alpha.
    Returns the fused scan on the LiDAR's grid: ranges float32 metres, intensities the source
    codes, ``extra["R_F"]`` the fusion range in metres.
    """
    sl, line = lidar_inputs(lidar)
    sr = radar_on_lidar_grid(lidar, radar_fixed)
    r_f = fusion_range(radar_fixed.ranges, params.alpha)
    f = model_weight(sl, sr, line, r_f, params)
    ranges, codes = combine(sl, sr, f)
    return fused_scan(lidar, radar_fixed, ranges, codes, r_f)
