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


def close(fig: Any) -> None:
    _plt().close(fig)


#: Line style per strategy: heuristic and model often coincide, so each has its own marker
#: (model's hollow and larger), dash pattern and colour, and every line stays visible.
STRATEGY_STYLE: dict[str, dict[str, Any]] = {
    "heuristic": {"color": "tab:blue", "marker": "o", "linestyle": "-", "markersize": 5},
    "model": {"color": "tab:orange", "marker": "s", "linestyle": "--", "markersize": 8,
              "markerfacecolor": "none", "markeredgewidth": 1.4},
    "gridbased": {"color": "tab:green", "marker": "^", "linestyle": ":", "markersize": 6},
}
_OTHER_STYLES = [{"marker": m, "linestyle": ls, "markersize": 6}
                 for m, ls in (("D", "-."), ("v", (0, (5, 1))), ("P", (0, (1, 1))))]


def strategy_style(strategy: str, i: int = 0) -> dict[str, Any]:
    return dict(STRATEGY_STYLE.get(strategy, _OTHER_STYLES[i % len(_OTHER_STYLES)]))


def sweep_figure(table: Any) -> Any:
    """The sweep table (as saved in sweep.csv) as a grid of panels: one row per bag, one
    column per fused scan kind. y: the aerosol count in A_C (when an area was given) or the
    mean A_Radar; x: the first swept parameter. One line per strategy (its own colour, marker
    and dash pattern) and, when more parameters were swept, per combination of the others
    (told apart by the line's lightness and listed in the legend). With an area, the LiDAR
    scan each kind fuses is a black dash-dot baseline. The legend lies outside the panels,
    so it never covers data."""
    plt = _plt()
    from matplotlib.lines import Line2D

    from scanfusion_cli.config import FUSED_KINDS, SPECS

    params = [c for c in table.columns if c in SPECS]
    x = params[0]
    rest = params[1:]
    ok = table[table["status"] != "failed"]
    has_area = bool(table["has_area"].astype(bool).any())
    metric = "aerosol_count" if has_area else "mean_a_radar"
    ylabel = "aerosol points in A_C (sum over the run)" if has_area else "mean A_Radar"
    fused = ok[ok["source"] == "fused"]
    kinds = [k for k in FUSED_KINDS if k in set(fused["kind"])] or ["2D"]
    bags = list(dict.fromkeys(table["bag"]))
    strategies = sorted(set(fused["strategy"].dropna()))
    rest_combos = (list(dict.fromkeys(map(tuple, fused[rest].itertuples(index=False))))
                   if rest else [()])
    fig, axes = plt.subplots(len(bags), len(kinds), squeeze=False,
                             figsize=(4.4 * len(kinds), 3.2 * len(bags)))
    for r, bag in enumerate(bags):
        for c, kind in enumerate(kinds):
            ax = axes[r][c]
            sub = fused[(fused["bag"] == bag) & (fused["kind"] == kind)]
            for si, strat in enumerate(strategies):
                for ci, combo in enumerate(rest_combos):
                    g = sub[sub["strategy"] == strat]
                    for name, value in zip(rest, combo, strict=True):
                        g = g[g[name] == value]
                    if not len(g):
                        continue
                    g = g.sort_values(x)
                    style = strategy_style(str(strat), si)
                    if len(rest_combos) > 1:
                        style["alpha"] = 1.0 - 0.6 * ci / max(len(rest_combos) - 1, 1)
                    ax.plot(g[x], g[metric], **style)
            if has_area:
                base = ok[(ok["bag"] == bag) & (ok["source"] == "lidar")
                          & (ok["kind"] == FUSED_KINDS[kind])]
                for combo in rest_combos:
                    b = base
                    for name, value in zip(rest, combo, strict=True):
                        b = b[b[name] == value]
                    if len(b):
                        b = b.sort_values(x)
                        ax.plot(b[x], b[metric], color="black", linestyle="-.", marker="x",
                                markersize=5, linewidth=1)
            ax.set_title(f"{bag}: fused_scan_{kind}", fontsize=9)
            ax.set_xlabel(x)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(alpha=0.3)
            if not len(sub):
                ax.text(0.5, 0.5, "no result (failed)", ha="center", va="center",
                        transform=ax.transAxes, color="grey")
    handles = [Line2D([], [], **strategy_style(str(s), i)) for i, s in enumerate(strategies)]
    names = [str(s) for s in strategies]
    if has_area:
        handles.append(Line2D([], [], color="black", linestyle="-.", marker="x"))
        names.append("LiDAR scan (no fusion)")
    if len(rest_combos) > 1:
        for ci, combo in enumerate(rest_combos):
            alpha = 1.0 - 0.6 * ci / max(len(rest_combos) - 1, 1)
            handles.append(Line2D([], [], color="grey", alpha=alpha, linewidth=3))
            names.append(", ".join(f"{n}={v:g}" if isinstance(v, float) else f"{n}={v}"
                                   for n, v in zip(rest, combo, strict=True)))
    fig.tight_layout()
    fig.legend(handles, names, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8,
               frameon=False)
    return fig
