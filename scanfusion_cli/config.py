"""Parameters: one table of every parameter, frozen dataclasses per stage, YAML load and validation.

The ROS names of the original toolkit are kept (``planar_points``, ``maxIterations``,
``Rotation_calibration``, ...) so that a ``rosparam dump`` file, or a ROS 2 parameter file
(``node: {ros__parameters: {...}}``), loads as is. Every parameter has a default, a unit, a
valid range and a reason for its default (``scanfusion params`` prints them).

Stages never see the whole configuration: :class:`Config` splits into :class:`ExtractParams`,
:class:`FusionParams` and :class:`SyncParams`, and each stage takes only its own.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from scanfusion_cli.errors import ScanfusionError


class ConfigError(ScanfusionError):
    """A parameter file or a ``--set`` override is invalid."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """What one parameter is: its type, default, unit, valid range and meaning."""

    name: str
    group: str  # "extract", "fusion" or "sync"
    kind: type  # int, float or str
    default: Any
    unit: str
    help: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    lo_open: bool = False  # lo itself is not allowed

    def describe_range(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is str:
            return "a frame name"
        lo = "-inf" if self.lo is None else _fmt(self.lo)
        hi = "inf" if self.hi is None else _fmt(self.hi)
        return f"{'(' if self.lo_open else '['}{lo}, {hi}]"


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


ALGORITHMS = ("heuristic", "model", "gridbased")

# fmt: off
PARAMS: tuple[ParamSpec, ...] = (
    # --- velodyne_to_laserscan -------------------------------------------------------------
    ParamSpec("scan_size_param", "extract", int, 720, "beams",
              "Beams per virtual 2D scan over [-pi, pi). 720 = 0.5 deg bins: coarser than the "
              "VLP-16's azimuth step at every rate it turns (0.1 deg at 5 Hz ... 0.4 deg at "
              "20 Hz), "
              "so no bin of a ring is empty for lack of firings (an empty bin would be filled with "
              "radar by the fusion). Finer scans suit only slower LiDARs.", 16, 100_000),
    ParamSpec("cut_ring", "extract", int, -1, "ring",
              "Ring of the 2D cut scan. -1 picks the ring whose points lie nearest the horizontal "
              "plane (ring 7 or 8 of a VLP-16, elevation -1 or +1 deg).", -1, 1023),
    ParamSpec("room_height_min", "extract", float, -0.2, "m",
              "Lowest z (LiDAR frame) of points of the SLAM scan. -0.2 m keeps the floor out for a "
              "VLP-16 mounted 0.3 m or more above it, as on every ground robot of the document.",
              -10.0, 10.0),
    ParamSpec("room_height_max", "extract", float, 1.8, "m",
              "Highest z (LiDAR frame) of points of the SLAM scan: below the ceiling of ordinary "
              "rooms (2.5 m, i.e. z = 2.0 for a sensor 0.5 m above the floor).", -10.0, 20.0),
    ParamSpec("object_height_min", "extract", float, -0.2, "m",
              "Lowest z (LiDAR frame) of points of the obstacle scan (floor excluded, as above).",
              -10.0, 10.0),
    ParamSpec("object_height_max", "extract", float, 1.0, "m",
              "Highest z (LiDAR frame) of points of the obstacle scan: the height a ground robot "
              "with its sensors can collide with.", -10.0, 20.0),
    ParamSpec("max_point_range", "extract", float, 15.0, "m",
              "Points further than this are left out of the obstacle scans (the radar's reach: "
              "beyond it nothing can be cross-checked).", 0.0, 1000.0, lo_open=True),
    ParamSpec("min_point_range", "extract", float, 0.4, "m",
              "Points nearer than this are dropped from every scan (the VLP-16's minimum range; "
              "closer returns are the robot itself). Must be > 0: a range of 0 reads as no "
              "return.", 0.0, 100.0, lo_open=True),
    ParamSpec("planar_points", "extract", int, 10, "points",
              "RANSAC: minimum inliers of a line. Counts scan beams (one point per beam), so it "
              "scales with scan_size_param: 10 of 720 beams is a 5 deg arc, a 2 m wall seen "
              "square-on from 24 m or a far corridor wall at grazing incidence; nearer than "
              "2.6 m a line must also span 4 x distanceThreshold across the line of sight (more "
              "beams: smoke near the sensor makes no lines). The document recommends 300 and 100 "
              "for its own (finer) scans.", 2, 100_000),
    ParamSpec("maxIterations", "extract", int, 200, "hypotheses",
              "RANSAC: hypotheses drawn per line. 200 finds a line holding 10 % of the points with "
              "probability 1-(1-0.01)^200 = 87 %, 20 % of them with 99.99 %.", 1, 1_000_000),
    ParamSpec("distanceThreshold", "extract", float, 0.05, "m",
              "RANSAC: greatest distance of an inlier from its line; about 1.5x the VLP-16's "
              "3 cm range noise. Measured on simulated 3 cm noise: 5 cm keeps 94 % of wall "
              "beams and 0 % of smoke 1-1.5 m away; 7.5 cm keeps 99 % but 12 % of the smoke.",
              0.0, 10.0, lo_open=True),
    ParamSpec("nr_points_factor", "extract", float, 0.0, "fraction",
              "RANSAC: stop looking for lines once fewer than this fraction of the scan's points "
              "is left. 0: until no line of planar_points is left (a corridor's scan is all "
              "walls: 0.1 leaves up to 10 % of its wall beams off lines).", 0.0, 1.0),
    ParamSpec("ransac_seed", "extract", int, 0, "",
              "Seed of the RANSAC sampler: the same input gives the same lines.", 0, 2**32 - 1),
    # --- scan_fusion -----------------------------------------------------------------------
    ParamSpec("Rotation_calibration", "fusion", float, 0.0, "deg",
              "Yaw of the radar relative to the LiDAR frame; the radar scan is rotated by it "
              "(positive = counter-clockwise).", -360.0, 360.0),
    ParamSpec("MPR_Version", "fusion", str, "LUH", "",
              "Bearing convention of the MPR unit. LUH: bearing 0 along the LiDAR's x axis "
              "(offset 0 deg). ORU: bearing 0 points backwards (offset 180 deg). Other units: "
              "use Rotation_calibration.", choices=("LUH", "ORU")),
    ParamSpec("radar_beams", "fusion", int, 200, "beams",
              "Beams of /mpr_scan_fixed over [-pi, pi): the MPR measures 200 bearings a turn.",
              8, 100_000),
    ParamSpec("alpha", "fusion", float, 0.5, "",
              "Fusion range R_F = mean + alpha (max - mean) of the radar's finite ranges (the "
              "document's beta). 0.5: halfway between the radar's mean and its farthest return.",
              0.0, 1.0),
    ParamSpec("dF", "fusion", float, 0.3, "m",
              "Heuristic fusion band: LiDAR and radar closer than dF are combined. 0.3 m covers "
              "the MPR's range error and the spread of its wide beam on walls seen obliquely.",
              0.0, 100.0, lo_open=True),
    ParamSpec("sigma_lidar", "fusion", float, 0.03, "m",
              "Range standard deviation of the LiDAR (VLP-16: 3 cm); weights the fused range.",
              0.0, 10.0, lo_open=True),
    ParamSpec("sigma_radar", "fusion", float, 0.05, "m",
              "Range standard deviation of the radar (MPR: about 5 cm); weights the fused range.",
              0.0, 10.0, lo_open=True),
    ParamSpec("p", "fusion", float, 0.0, "1/m",
              "Model: gain of sig_TypeI; it defines the fusion band like dF (sig_TypeI crosses "
              "0.9 at dS = ln(9)/p). 0 means p = ln(9)/dF, the heuristic's band (7.3 at "
              "dF = 0.3 m), so the model follows dF.", 0.0, 1e6),
    ParamSpec("b", "fusion", float, 200.0, "1/m",
              "Model: gain of sig_TypeII (> 100: nearly a step, as the document asks).",
              0.0, 1e6, lo_open=True),
    ParamSpec("c", "fusion", float, 50.0, "m",
              "Model: offset of sig_TypeII. A LiDAR range more than c beyond the radar is taken "
              "as absorbed (Type II); no-returns enter dS as +inf and always are.", 0.0, 1e6),
    ParamSpec("d", "fusion", float, 20.0, "1/m",
              "Model: gain of sig_RF, rising to 1 where the LiDAR range exceeds R_F.",
              0.0, 1e6, lo_open=True),
    ParamSpec("a", "fusion", float, 20.0, "1/m",
              "Model: gain of sig_FS (free sight: the LiDAR point lies on a RANSAC line).",
              0.0, 1e6, lo_open=True),
    ParamSpec("gridbasedFusion_weight", "fusion", float, 70.0, "%",
              "Grid-based: weight a of the radar grid, (100 - a) of the LiDAR grid. > 50 lets the "
              "radar outweigh smoke (Type I).", 0.0, 100.0),
    ParamSpec("res", "fusion", float, 0.1, "m",
              "Grid-based: cell size of the grids; near the radar's range resolution.",
              0.005, 10.0),
    ParamSpec("grid_radius", "fusion", float, 30.0, "m",
              "Grid-based: half the side of the square grids, centred on the sensor. Virtual beams "
              "that meet no occupied cell inside it have no return.", 0.5, 500.0),
    # --- pipeline --------------------------------------------------------------------------
    ParamSpec("Fusion_Algorithm", "sync", str, "all", "",
              "Strategies to run: all, heuristic, model or gridbased (the ROS names Heuristic, "
              "Model and GridBased are accepted).", choices=("all", *ALGORITHMS)),
    ParamSpec("sync_tolerance", "sync", float, 0.6, "s",
              "Greatest time between a LiDAR frame and the radar scan it is fused with. 0.6 s "
              "pairs every frame with a radar turning at 1 Hz or faster (nearest scan at most "
              "0.5 s away); frames with no scan that close are counted as unpaired.",
              0.0, 3600.0, lo_open=True),
    ParamSpec("sync_clock", "sync", str, "header", "",
              "The times frames are paired by: header (the messages' header stamps, the "
              "sensors' own times) or log (the times the bag logged them). log is for sensors "
              "that stamp with different clocks (a radar stamping with its own uptime, two "
              "unsynchronised computers): `fuse` says when the header stamps disagree that way. "
              "The output keeps the header stamps either way.", choices=("header", "log")),
    ParamSpec("target_frame", "sync", str, "", "tf frame",
              "pointcloud_to_laserscan's target_frame: the cloud is moved into this frame at its "
              "stamp (by /tf_static and /tf) before the scans are made, so a tilted or offset "
              "LiDAR gives level scans in the robot's frame; the heights (room_height_*, "
              "object_height_*) are then z in this frame and the ranges are from its origin. "
              "'' (default): the cloud's own frame."),
)
# fmt: on

SPECS: dict[str, ParamSpec] = {s.name: s for s in PARAMS}
_ALGO_ALIASES = {"heuristic": "heuristic", "model": "model", "gridbased": "gridbased",
                 "grid_based": "gridbased", "grid": "gridbased", "all": "all"}
_MPR_ALIASES = {"luh": "LUH", "oru": "ORU"}
_CLOCK_ALIASES = {"header": "header", "stamp": "header", "log": "log"}
_ALIASES = {"Fusion_Algorithm": _ALGO_ALIASES, "MPR_Version": _MPR_ALIASES,
            "sync_clock": _CLOCK_ALIASES}
MPR_OFFSET_DEG = {"LUH": 0.0, "ORU": 180.0}


def _defaults(group: str) -> dict[str, Any]:
    return {s.name: s.default for s in PARAMS if s.group == group}


@dataclass(frozen=True, slots=True)
class ExtractParams:
    """Parameters of velodyne_to_laserscan (see ``scanfusion params`` for units and ranges)."""

    scan_size_param: int = SPECS["scan_size_param"].default
    cut_ring: int = SPECS["cut_ring"].default
    room_height_min: float = SPECS["room_height_min"].default
    room_height_max: float = SPECS["room_height_max"].default
    object_height_min: float = SPECS["object_height_min"].default
    object_height_max: float = SPECS["object_height_max"].default
    max_point_range: float = SPECS["max_point_range"].default
    min_point_range: float = SPECS["min_point_range"].default
    planar_points: int = SPECS["planar_points"].default
    maxIterations: int = SPECS["maxIterations"].default
    distanceThreshold: float = SPECS["distanceThreshold"].default
    nr_points_factor: float = SPECS["nr_points_factor"].default
    ransac_seed: int = SPECS["ransac_seed"].default


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Parameters of scan_fusion (see ``scanfusion params`` for units and ranges)."""

    Rotation_calibration: float = SPECS["Rotation_calibration"].default
    MPR_Version: str = SPECS["MPR_Version"].default
    radar_beams: int = SPECS["radar_beams"].default
    alpha: float = SPECS["alpha"].default
    dF: float = SPECS["dF"].default
    sigma_lidar: float = SPECS["sigma_lidar"].default
    sigma_radar: float = SPECS["sigma_radar"].default
    p: float = SPECS["p"].default
    b: float = SPECS["b"].default
    c: float = SPECS["c"].default
    d: float = SPECS["d"].default
    a: float = SPECS["a"].default
    gridbasedFusion_weight: float = SPECS["gridbasedFusion_weight"].default
    res: float = SPECS["res"].default
    grid_radius: float = SPECS["grid_radius"].default

    @property
    def p_effective(self) -> float:
        """The model's sig_TypeI gain: ``p``, or ln(9)/dF when p is 0."""
        return self.p if self.p > 0 else math.log(9.0) / self.dF

    @property
    def radar_offset_deg(self) -> float:
        """Total yaw applied to the radar: the MPR_Version offset plus Rotation_calibration."""
        return MPR_OFFSET_DEG[self.MPR_Version] + self.Rotation_calibration


@dataclass(frozen=True, slots=True)
class SyncParams:
    """Parameters of the pipeline: which strategies run, and how frames are paired."""

    Fusion_Algorithm: str = SPECS["Fusion_Algorithm"].default
    sync_tolerance: float = SPECS["sync_tolerance"].default
    sync_clock: str = SPECS["sync_clock"].default
    target_frame: str = SPECS["target_frame"].default

    @property
    def algorithms(self) -> tuple[str, ...]:
        return ALGORITHMS if self.Fusion_Algorithm == "all" else (self.Fusion_Algorithm,)


@dataclass(frozen=True, slots=True)
class Config:
    """The whole effective configuration; saved with every result."""

    extract: ExtractParams = ExtractParams()
    fusion: FusionParams = FusionParams()
    sync: SyncParams = SyncParams()

    def as_dict(self) -> dict[str, Any]:
        """Flat {ROS name: value}, the form of a parameter file."""
        out: dict[str, Any] = {}
        for part in (self.extract, self.fusion, self.sync):
            out.update(asdict(part))
        return out

    def updated(self, values: Mapping[str, Any]) -> Config:
        """A copy with ``values`` (already validated names and values) applied."""
        groups: dict[str, dict[str, Any]] = {"extract": {}, "fusion": {}, "sync": {}}
        for k, v in values.items():
            groups[SPECS[k].group][k] = v
        return Config(
            extract=replace(self.extract, **groups["extract"]),
            fusion=replace(self.fusion, **groups["fusion"]),
            sync=replace(self.sync, **groups["sync"]),
        )


def closest_name(name: str) -> str | None:
    """The valid parameter name nearest to ``name`` (case-insensitive), or None."""
    lower = {s.lower(): s for s in SPECS}
    if name.lower() in lower:
        return lower[name.lower()]
    hit = difflib.get_close_matches(name.lower(), list(lower), n=1, cutoff=0.5)
    return lower[hit[0]] if hit else None


def _unknown(name: str, where: str) -> ConfigError:
    guess = closest_name(name)
    hint = f"; did you mean '{guess}'?" if guess else "; `scanfusion params` lists them"
    return ConfigError(f"{where}unknown parameter '{name}'{hint}")


def coerce(name: str, value: Any, where: str = "") -> Any:
    """Validate one value against its spec; returns it in the spec's type or raises ConfigError."""
    if name not in SPECS:
        raise _unknown(name, where)
    spec = SPECS[name]
    if spec.kind is str and not spec.choices:  # a tf frame name ('' = none)
        if value is None:  # `target_frame:` left empty in a YAML file
            return ""
        if not isinstance(value, str) or any(c.isspace() or not c.isprintable()
                                             for c in value.strip()):
            raise ConfigError(f"{where}{name} must be a tf frame name (no spaces), got "
                              f"{value!r}")
        return value.strip().lstrip("/")
    if spec.kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}{name} must be {spec.describe_range()}, got {value!r}")
        aliases = _ALIASES[name]
        norm = aliases.get(value.strip().lower())
        if norm is None or norm not in spec.choices:
            raise ConfigError(f"{where}{name} must be {spec.describe_range()}, got {value!r}")
        return norm
    if isinstance(value, bool):
        raise ConfigError(
            f"{where}{name} must be a number in {spec.describe_range()}, got {value!r}")
    if isinstance(value, str):
        try:
            value = float(value) if spec.kind is float else _parse_int(value)
        except ValueError:
            raise ConfigError(
                f"{where}{name} must be {'an integer' if spec.kind is int else 'a number'} in "
                f"{spec.describe_range()} {spec.unit}".rstrip() + f", got {value!r}"
            ) from None
    if spec.kind is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(f"{where}{name} must be an integer, got {value!r}")
            value = int(value)
        if not isinstance(value, int):
            raise ConfigError(f"{where}{name} must be an integer, got {value!r}")
    else:
        if not isinstance(value, int | float):
            raise ConfigError(f"{where}{name} must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}{name} must be finite, got {value!r}")
    lo_bad = spec.lo is not None and (value <= spec.lo if spec.lo_open else value < spec.lo)
    hi_bad = spec.hi is not None and value > spec.hi
    if lo_bad or hi_bad:
        unit = f" {spec.unit}" if spec.unit else ""
        raise ConfigError(
            f"{where}{name} = {value!r} is out of range: valid {spec.describe_range()}{unit}"
        )
    return value


def _parse_int(text: str) -> int:
    f = float(text)
    if not f.is_integer():
        raise ValueError(text)
    return int(f)


def _flatten_ros(data: Mapping[str, Any]) -> dict[str, Any]:
    """Accept a plain {name: value} file, or a ROS 2 file ``node: {ros__parameters: {...}}``
    (the parameters of every node are merged), or a ``rosparam dump`` with namespaces."""
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):
            inner = value.get("ros__parameters", value)
            if not isinstance(inner, Mapping):
                raise ConfigError(f"'{key}': expected a mapping of parameters")
            flat.update(_flatten_ros(inner))
        else:
            flat[str(key)] = value
    return flat


def check_consistency(cfg: Config) -> None:
    """Relations between parameters that no single range can express."""
    e = cfg.extract
    if e.room_height_min >= e.room_height_max:
        raise ConfigError(
            f"room_height_min ({e.room_height_min}) must be below room_height_max "
            f"({e.room_height_max})"
        )
    if e.object_height_min >= e.object_height_max:
        raise ConfigError(
            f"object_height_min ({e.object_height_min}) must be below object_height_max "
            f"({e.object_height_max})"
        )
    if e.min_point_range >= e.max_point_range:
        raise ConfigError(
            f"min_point_range ({e.min_point_range}) must be below max_point_range "
            f"({e.max_point_range})"
        )


def load_config(
    params_file: str | Path | None = None,
    overrides: Iterable[str] | Mapping[str, Any] = (),
    base: Config | None = None,
) -> Config:
    """Defaults, then the YAML file, then ``name=value`` overrides; validated.

    Raises ConfigError naming the file, the parameter and the valid range.
    """
    import yaml

    values: dict[str, Any] = {}
    if params_file is not None:
        path = Path(params_file)
        where = f"{path}: "
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"cannot read parameter file {path}: {err.strerror}") from err
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            line = f" at line {mark.line + 1}" if mark is not None else ""
            raise ConfigError(f"{where}not valid YAML{line}") from err
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}expected a mapping of parameter names to values")
        for k, v in _flatten_ros(data).items():
            values[k] = coerce(k, v, where)
    items: Iterable[tuple[str, Any]]
    if isinstance(overrides, Mapping):
        items = overrides.items()
    else:
        pairs = []
        for text in overrides:
            if "=" not in text:
                raise ConfigError(f"--set expects name=value, got '{text}'")
            k, v = text.split("=", 1)
            pairs.append((k.strip(), v.strip()))
        items = pairs
    for k, v in items:
        values[k] = coerce(k, v, "--set ")
    cfg = (base or Config()).updated(values)
    check_consistency(cfg)
    return cfg


def dump_yaml(cfg: Config, ros2_node: str | None = None) -> str:
    """The configuration as a YAML parameter file that :func:`load_config` reads back."""
    import yaml

    data: dict[str, Any] = cfg.as_dict()
    if ros2_node:
        data = {ros2_node: {"ros__parameters": data}}
    return yaml.safe_dump(data, sort_keys=False)


def param_table() -> list[dict[str, str]]:
    """Rows for ``scanfusion params``: name, default, unit, range, meaning."""
    return [
        {
            "name": s.name,
            "group": s.group,
            "default": str(s.default),
            "unit": s.unit,
            "range": s.describe_range(),
            "help": s.help,
        }
        for s in PARAMS
    ]


def numeric_params() -> list[str]:
    """Names of the parameters `sweep` can vary."""
    return [s.name for s in PARAMS if s.kind in (int, float)]


def field_names(cls: type) -> list[str]:
    return [f.name for f in fields(cls)]


# ------------------------------------------------------------------------ ROS names (topics)
#: The four virtual LiDAR scans, by the key :func:`scanfusion_cli.extract.extract_scans` uses.
LIDAR_SCAN_TOPICS: dict[str, str] = {
    "cut": "/laser_scan_with_ransac_2D_cut",
    "slam": "/laser_scan_with_ransac",
    "obstacles": "/laser_scan_obstacles",
    "obstacles_without_walls": "/laser_scan_obstacles_without_walls",
}
RADAR_FIXED_TOPIC = "/mpr_scan_fixed"
#: Fused scan kind -> the LiDAR scan it fuses with the radar.
FUSED_KINDS: dict[str, str] = {"2D": "cut", "obstacles": "obstacles", "slam": "slam"}
METADATA_NAME = "scanfusion"


def fused_topic(strategy: str, kind: str, namespace: str | None) -> str:
    """``/<namespace>/fused_scan_<kind>``; namespace "" gives the document's plain names."""
    base = f"fused_scan_{kind}"
    ns = strategy if namespace is None else namespace.strip("/")
    return f"/{ns}/{base}" if ns else f"/{base}"
