"""The smoke-scenario simulator: scenario files in, bags with LiDAR, radar and poses out.

- :mod:`.scenario`: YAML scenario files (:func:`find_scenario`, :func:`load_scenario`);
- :mod:`.geometry`: vectorised ray casting against walls, boxes, floor and ceiling, and the
  chords of rays through smoke volumes;
- :mod:`.smoke`: Beer-Lambert smoke physics (Type I early returns, Type II lost returns);
- :mod:`.lidar`: the VLP-16 model; :mod:`.radar`: the MPR-like radar model;
- :mod:`.simulate`: :func:`simulate` runs a scenario and writes the bag;
- :mod:`.over` (:func:`~.over.simulate_over`) puts the same smoke over a real recording, with
  the volumes of a smoke file (:mod:`.smokefile`).
"""

from scanfusion_cli.sim.scenario import (
    AreaC,
    Scenario,
    ScenarioError,
    Window,
    find_scenario,
    load_scenario,
    scenario_from_dict,
    shipped_scenarios,
)
from scanfusion_cli.sim.simulate import SimResult, SimulationError, simulate

__all__ = [
    "AreaC", "Scenario", "ScenarioError", "SimResult", "SimulationError", "Window",
    "find_scenario", "load_scenario", "scenario_from_dict", "shipped_scenarios", "simulate",
]
