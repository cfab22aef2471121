"""The Fig. 19-style experiment on real VLP-16 data (experiments/real_smoke.py): a fog sphere
injected in front of a wall of the recordings in ../shared/realdata, planar_points swept.

The finding checked on the saved table (issue 16): the heuristic and the model remove at
least 90 % of the injected aerosol returns in A_C and keep at least 95 % of the true wall
beams (the truth cut's beams that end on the wall behind the fog), at every planar_points.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import real_smoke  # noqa: E402

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def table(tmp_path_factory: pytest.TempPathFactory, realdata: Path) -> tuple[Path, Any]:
    out = tmp_path_factory.mktemp("real_smoke")
    path = real_smoke.make_table(out, realdata)
    real_smoke.make_plots(out)
    return out, pd.read_csv(path)


def test_heuristic_and_model_remove_the_fog_and_keep_the_wall(table: tuple[Path, Any]) -> None:
    _, t = table
    assert t["recording"].nunique() >= 2  # not one recording's two partial scans
    assert set(t["planar_points"]) == set(real_smoke.PLANAR_POINTS)
    for strategy in ("heuristic", "model"):
        s = real_smoke.shares(t, strategy)
        assert (s["aer_beams"] > 100).all() and (s["wall_beams"] > 100).all()
        assert (s["removed"] >= 0.90).all(), s["removed"]
        assert (s["wall_kept_share"] >= 0.95).all(), s["wall_kept_share"]


def test_the_lidar_keeps_every_aerosol_return_and_a_c_holds_only_fog(table: tuple[Path, Any]
                                                                     ) -> None:
    """The baseline: the LiDAR 2D cut keeps every aerosol beam, and A_C holds no structure
    (every cut point in it is an aerosol return); behind the fog the cut has lost the wall."""
    _, t = table
    cut = t[(t["source"] == "lidar") & (t["kind"] == "cut")]
    assert (cut["aer_kept"] == cut["aer_beams"]).all()
    assert (cut["aerosol_count"] == cut["aer_beams"]).all()
    assert (cut["wall_shadow_kept"] == 0).all() and (cut["wall_shadow"] > 0).all()


def test_the_figure_is_drawn_from_the_saved_table(table: tuple[Path, Any]) -> None:
    out, _ = table
    png = out / f"{real_smoke.FIGURE}.png"
    assert png.stat().st_size > 10_000 and png.with_suffix(".svg").is_file()
    png.unlink()
    real_smoke.main(["--out", str(out), "--plots-only"])
    assert png.is_file()
