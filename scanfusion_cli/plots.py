"""Figures drawn from saved tables (never from state in memory). matplotlib is imported here
only, so the rest of the package stays light.

Every figure file is written by :mod:`scanfusion_cli.io.outputs` (a temporary, synced, renamed
into place): :func:`save_figure` writes one file in the format its suffix names, :func:`save`
the PNG + SVG pair of the experiment figures and the sweep.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from scanfusion_cli.io.outputs import PathLike, WriterError, open_output


def pyplot() -> Any:
    """matplotlib.pyplot with the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_plt = pyplot  # the name the experiment scripts use


def figure_formats() -> dict[str, str]:
    """The file formats matplotlib writes here: suffix (without the dot) -> description."""
    from matplotlib.backend_bases import FigureCanvasBase

    return dict(FigureCanvasBase.get_supported_filetypes())


def figure_format(path: PathLike) -> str:
    """The format a figure file's suffix names (``png``, ``svg``, ``jpg`` ...); WriterError for
    a suffix matplotlib cannot write (or none)."""
    suffix = Path(path).suffix.lower().lstrip(".")
    formats = figure_formats()
    if suffix not in formats:
        what = f"'.{suffix}'" if suffix else "no suffix"
        raise WriterError(f"{path}: {what} is no image format matplotlib writes; use one of "
                          f"{', '.join('.' + k for k in sorted(formats))}")
    return suffix


def save_figure(fig: Any, path: PathLike, *, force: bool = False,
                inputs: Iterable[PathLike] = (), dpi: int = 130) -> Path:
    """Write ``fig`` to ``path`` in the format of its suffix (see :func:`figure_format`),
    atomically; the figure is closed."""
    try:
        fmt = figure_format(path)
        with open_output(path, force=force, inputs=inputs) as out:
            fig.savefig(out.open("wb"), format=fmt, dpi=dpi, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    return Path(path)


def save(fig: Any, path: str | Path) -> Path:
    """Save as PNG and, beside it, SVG (replacing them); returns the PNG's path."""
    path = Path(path)
    try:
        for suffix, dpi in ((".png", 130), (".svg", "figure")):
            with open_output(path.with_suffix(suffix), force=True) as out:
                fig.savefig(out.open("wb"), format=suffix[1:], dpi=dpi, bbox_inches="tight")
    finally:
        pyplot().close(fig)
    return path.with_suffix(".png")


def plot_sweep(table: Any, path: str | Path) -> Path:
    """The sweep table as one panel per fused scan kind: aerosol count in A_C (when an area was
    given) or mean A_Radar, against the swept value, one line per strategy; the LiDAR scan
    the kind fuses as a dashed baseline."""
    plt = pyplot()
    from scanfusion_cli.config import FUSED_KINDS

    param = str(table["param"].iloc[0])
    has_area = bool(table["has_area"].any())
    metric = "aerosol_count" if has_area else "mean_a_radar"
    label = "aerosol points in A_C (sum over the run)" if has_area else "mean A_Radar"
    fused = table[table["source"] == "fused"]
    kinds = [k for k in FUSED_KINDS if k in set(fused["kind"])]
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(4.6 * max(len(kinds), 1), 3.8),
                             squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=False):
        sub = fused[fused["kind"] == kind]
        for strat, g in sub.groupby("strategy"):
            g = g.sort_values("value")
            ax.plot(g["value"], g[metric], marker="o", label=str(strat))
        if has_area:
            base = table[(table["source"] == "lidar") & (table["kind"] == FUSED_KINDS[kind])]
            if len(base):
                b = base.sort_values("value")
                ax.plot(b["value"], b[metric], "k--", label=f"LiDAR ({FUSED_KINDS[kind]})")
        ax.set_title(f"fused_scan_{kind}")
        ax.set_xlabel(param)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save(fig, path)
