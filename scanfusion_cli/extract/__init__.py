"""Virtual 2D scans out of a LiDAR cloud, and RANSAC line segmentation of 2D points.

- :func:`extract_scans` (cloud, :class:`~scanfusion_cli.config.ExtractParams`) ->
  :class:`VirtualScans` ``(cut, slam, obstacles, obstacles_without_walls)``,
- :func:`fit_lines` (N x 2 points) -> :class:`LineSet`,
- :func:`azimuth_bins` and :func:`infer_rings`, the binning and ring rules of the scans.
"""

from scanfusion_cli.extract.ransac import LineSet, fit_lines, tls_line
from scanfusion_cli.extract.scans import (
    LIDAR_RANGE_MAX,
    CutBandWarning,
    EmptyScanWarning,
    ScanWarning,
    VirtualScans,
    azimuth_bins,
    extract_scans,
    infer_rings,
)

__all__ = [
    "LIDAR_RANGE_MAX",
    "CutBandWarning",
    "EmptyScanWarning",
    "LineSet",
    "ScanWarning",
    "VirtualScans",
    "azimuth_bins",
    "extract_scans",
    "fit_lines",
    "infer_rings",
    "tls_line",
]
