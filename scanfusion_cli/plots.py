"""Figures drawn from saved tables (never from state in memory). matplotlib is imported here
only, so the rest of the package stays light."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: str | Path) -> Path:
    """Save as PNG and, beside it, SVG."""
    path = Path(path)
    fig.savefig(path.with_suffix(".png"), dpi=130, bbox_inches="tight")
    fig.savefig(path.with_suffix(".svg"), bbox_inches="tight")
    _plt().close(fig)
    return path.with_suffix(".png")


def plot_sweep(table: Any, path: str | Path) -> Path:
    """The sweep table as one panel per fused scan kind: aerosol count in A_C (when an area was
    given) or mean A_Radar, against the swept value, one line per strategy; the LiDAR scan
    the kind fuses as a dashed baseline."""
    plt = _plt()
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
