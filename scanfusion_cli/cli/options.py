"""The click options and option checks that several commands share, and what they mean: the
truth of --area-c / --scenario, the engine of --jobs / --scheduler, the outputs checked before
any work. Only the command modules of :mod:`scanfusion_cli.cli` import it."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click

from scanfusion_cli import contract
from scanfusion_cli.cli.console import note
from scanfusion_cli.contract import OUTPUT_FORMATS
from scanfusion_cli.errors import EXIT_HANGUP, EXIT_INTERRUPTED, EXIT_PARTIAL, EXIT_SOME_FAILED

#: Most worker processes `-j` may ask for (a machine with more cores still runs, capped).
MAX_JOBS = 1024

params_option = click.option(
    "--params", "params_file", type=click.Path(readable=False), default=None,
    help="YAML parameter file (plain, rosparam dump, or ROS 2 `node: ros__parameters:`), or a "
         "scanfusion result (.mcap, rosbag2, .db3): the parameters it was made with.")
set_option = click.option(
    "--set", "sets", multiple=True, metavar="NAME=VALUE",
    help="Override one parameter (repeatable), e.g. --set planar_points=100.")
lidar_topic_option = click.option(
    "--lidar-topic", default=None,
    help="LiDAR topic (PointCloud2 or VelodyneScan). Default: the only one in the bag.")
radar_topic_option = click.option(
    "--radar-topic", "radar_topic", multiple=True, callback=lambda _c, _p, v: radar_topics(v),
    help="Radar topic: LaserScan (the MPR) or PointCloud2 (mmWave); repeat it for several "
         "radars. Default: the only LaserScan one, or /mpr_scan.")


def radar_topics(given: tuple[str, ...]) -> str | tuple[str, ...] | None:
    """--radar-topic's values as the library takes them: None, one topic, or several."""
    return None if not given else given[0] if len(given) == 1 else tuple(given)
force_option = click.option("--force", is_flag=True, help="Replace an existing output.")
format_option = click.option(
    "--format", "fmt", type=click.Choice(OUTPUT_FORMATS), default=None,
    help="Output format [default: from OUT's suffix: .mcap, .bag, .db3 (a bare rosbag2 "
         "sqlite3 file), none (a rosbag2 folder)].")
keep_going_option = click.option(
    "--keep-going", is_flag=True,
    help="Skip undecodable messages and damaged chunks (counted in the summary; exit code 3) "
         "instead of stopping at the first.")
def _check_lidar_model(ctx: click.Context, param: click.Parameter, value: str | None
                       ) -> str | None:
    """--lidar-model is checked at once, also for inputs without packets (one line)."""
    if value is not None:
        from scanfusion_cli.io.velodyne import model_byte

        model_byte(value)  # PacketError naming the models it decodes
    return value


lidar_model_option = click.option(
    "--lidar-model", default=None, metavar="MODEL", callback=_check_lidar_model,
    help="Decode raw packets as this model (VLP-16 or VLP-16-HiRes) even if their model byte "
         "says otherwise.")



RUN_HELP = f"""
\b
Output: written to a temporary file beside OUT (.sf-XXXXXXXX.tmp-HOSTID-PID) and renamed when
complete, so OUT is either absent or a complete, valid file, and no temporary is left
behind. An existing OUT is refused without --force (and only replaced by a complete file);
OUT may never be the input (however spelled: a symlink, a hard link, a file in the input
folder), nor anything but a regular file (or a rosbag2 folder): --force replaces no FIFO,
device, socket, symlink or directory. A second run onto the same OUT while one is writing it
refuses. -o - (stdout) is refused. A write error (disk full, file too large) is reported in
one line naming OUT and leaves no file at all.
\b
Damaged input (a bag cut short, a chunk that fails its CRC or cannot be decompressed, a
message that cannot be decoded): the run ends at the damage; OUT is a valid file holding
every frame before it and the exit code is {EXIT_PARTIAL} ("scanfusion: partial result: ..." says
where it stopped). A ROS 1 bag without index and an MCAP without summary are read record by
record, as `rosbag reindex` / `mcap recover` would. --keep-going skips undecodable messages
and damaged chunks instead, counts them in the summary, goes on, and also exits {EXIT_PARTIAL}.
A damaged index or summary alone loses nothing (the line says so) but still exits {EXIT_PARTIAL}.
\b
Ctrl-C / SIGTERM / SIGHUP: the run stops after the message in hand; OUT is completed with
every frame read so far, each with all its scans (a valid file), exit code {EXIT_INTERRUPTED}
({EXIT_HANGUP} for SIGHUP, a closed terminal or ssh session; under nohup SIGHUP is ignored).
A second signal while that happens abandons the output: no OUT and no temporary are left
(exit code {EXIT_INTERRUPTED} too).
\b
--jobs N: N processes compute the run (default: the cores this process may use): the bag is
cut by log time into pieces of about 150 frames, N - 1 workers open it and compute pieces, this
process computes pieces too and writes them in order. The output is byte for byte the one of
--jobs 1, and the damage and signal rules above hold alike (damage makes the run serial).
Below 100 LiDAR frames per process (where starting a worker would cost more than it saves),
for packet files (.pcap) and damaged bags the run stays in one process, so the default is
never slower than --jobs 1.
\b
--start / --end: seconds from the bag's first message (its log time), as `ros2 bag play
--start-offset`; a message at exactly --start is in, one at exactly --end is out. /tf_static
before --start is kept (it holds for the whole bag).
\b
Streams: the summary goes to stdout; progress (a bar on a terminal, else a line every few
seconds), warnings, "wrote ..." and the last line of a partial run go to stderr.
"""


start_option = click.option(
    "--start", "start_s", type=float, default=None, metavar="SECONDS",
    help="Begin at this time after the bag's first message (inclusive), as `ros2 bag play "
         "--start-offset`.")
end_option = click.option(
    "--end", "end_s", type=float, default=None, metavar="SECONDS",
    help="Stop at this time after the bag's first message (exclusive).")


def run_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The options `fuse` and `extract` share."""
    opts = [
        click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
                     help="Output file: .mcap (default contract), .bag (ROS 1) or a rosbag2 "
                          "folder."),
        params_option, set_option, lidar_topic_option,
        click.option("--jobs", "-j", type=int, default=None, metavar="N",
                     help="Processes for the frames [default: the cores this process may "
                          "use; one below 100 frames per process]; the output is the same for "
                          "any N."),
        start_option, end_option,
        click.option("--passthrough", "passthrough", multiple=True, metavar="TOPIC",
                     help="Copy this topic to the output (repeatable; any topic, the LiDAR "
                          "cloud and the raw radar included, for a viewer to show them under "
                          "the scans; it keeps its QoS profile) [default: /tf, /tf_static and "
                          "odometry, by type]."),
        click.option("--no-passthrough", is_flag=True, help="Copy no other topic."),
        format_option, force_option, keep_going_option, lidar_model_option,
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


area_option = click.option(
    "--area-c", "area_c", default=None, metavar="X,Y,R",
    help="The area A_C as a disc in the sensor frame (metres), e.g. 3,0,1.2.")
scenario_option = click.option(
    "--scenario", default=None, metavar="NAME|FILE",
    help="Take A_C, the time windows and the true walls from a simulator scenario "
         "(A_C in the odometry frame: the bag's poses place the scans).")


def check_outputs(outputs: Sequence[Path | None], force: bool, inputs: Sequence[Path], *,
                   figure: Path | None = None) -> None:
    """Before any work: each output can be written (not an input, not existing without
    --force, ...), no two are the same file, and a figure's suffix is a format matplotlib
    writes (one line each)."""
    from scanfusion_cli.io.outputs import WriterError, check_output

    given = [o for o in outputs if o is not None]
    for o in given:
        check_output(o, force, inputs=inputs)
    names = [os.path.abspath(o) for o in given]
    if len(set(names)) < len(names):
        raise WriterError(f"{given[0]}: the table and the figure cannot be the same file")
    if figure is not None:
        from scanfusion_cli.evaluate.plots import figure_format

        figure_format(figure)


def table_option(what: str) -> Callable[[Any], Any]:
    """-o: write ``what`` to a .csv or .parquet file."""
    return click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
                        help=f"Write {what} (.csv or .parquet).")


def plot_option(what: str) -> Callable[[Any], Any]:
    """--plot FILE: draw ``what`` into a figure."""
    return click.option("--plot", "plot_path", type=click.Path(path_type=Path), default=None,
                        metavar="FILE",
                        help=f"Draw {what} into FILE (.png, .svg, .pdf ... any format "
                             f"matplotlib writes).")


def truth(area_c: str | None, scenario: str | None,
           data: Path | Sequence[Path] | None = None
           ) -> tuple[Any, tuple[Any, ...], Any, int | None]:
    """(area, windows, wall segments, t0_ns) from --area-c / --scenario; a scenario other than
    the one ``data`` (a bag, or each of several) was simulated from (its ``scanfusion_sim``
    record) is refused."""
    from scanfusion_cli.evaluate.metrics import parse_area

    if area_c and scenario:
        raise click.UsageError("give --area-c or --scenario, not both")
    if scenario:
        t = scenario_truth(scenario, data)
        return t.area, t.windows, t.segments, t.t0_ns
    return (parse_area(area_c) if area_c else None), (), None, None


def scenario_truth(scenario: str, data: Path | Sequence[Path] | None = None) -> Any:
    """The ScenarioTruth of --scenario; a scenario other than the one ``data`` (a bag, or each
    of several) was simulated from (its ``scanfusion_sim`` record) is refused."""
    from scanfusion_cli.sim.metadata import check_scenario
    from scanfusion_cli.sim.scenario import load_scenario, locate_scenario
    from scanfusion_cli.sim.truth import scenario_truth as truth_of

    where = locate_scenario(scenario)
    notes = [where.note]
    if data is not None:
        sc = load_scenario(where.file)
        notes += [check_scenario(d, sc) for d in ([data] if isinstance(data, Path) else data)]
    for text in filter(None, notes):
        note(text)
    return truth_of(scenario)


MANY_HELP = f"""
\b
IN: bag files, rosbag2 folders (with metadata.yaml), or folders holding them (their bag files
and rosbag2 folders, one level deep).
\b
Engines: --jobs N local worker processes [default: the cores this process may use], or
--scheduler tcp://HOST:8786, a running dask.distributed cluster (`dask scheduler`, then
`dask worker tcp://HOST:8786` on each machine; see docs/scale.md). The workers read the bags
themselves: they must see them at the same paths (shared storage). A task sends paths and
parameters and gets back a few rows of numbers, never a cloud. An unreachable scheduler is
one error line within 10 s.
\b
Progress: a bar on a terminal, otherwise a line every few seconds as tasks complete.
Resumable: each finished task's result is kept in OUT/runs/, keyed by the input's identity
(path, size, modification time), the full effective parameters and the scanfusion version;
a rerun reuses exactly the results whose key matches and computes the rest.
\b
Ctrl-C / SIGTERM: the workers are stopped (a cluster's tasks cancelled), exit {EXIT_INTERRUPTED};
OUT/runs/ keeps every finished result and no temporary; the same command then does the rest.
If the command itself is killed (SIGKILL), its local workers exit too.
\b
Exit codes: 0 every task ok; {EXIT_PARTIAL} some inputs are damaged (their rows say partial, with
what was used); {EXIT_SOME_FAILED} some tasks failed (their rows say failed, with the reason; the
others are complete; a rerun retries only those); 1 nothing was run (bad option, input or
output; one line says what).
"""

def _check_jobs(ctx: click.Context, param: click.Parameter, value: int | None) -> int | None:
    """-j is checked at once: one line with the allowed range."""
    if value is not None:
        from scanfusion_cli.config import check_option

        check_option("--jobs", value, 1, MAX_JOBS, integer=True)
    return value


task_jobs_option = click.option(
    "--jobs", "-j", type=int, default=None, callback=_check_jobs,
    help=f"Local worker processes, 1 ... {MAX_JOBS} [default: the cores this process may use].")
scheduler_option = click.option(
    "--scheduler", default=None, metavar="ADDRESS",
    help="Run the tasks on a dask.distributed cluster, e.g. tcp://host:8786.")
task_algorithm_option = click.option(
    "--algorithm", type=click.Choice(contract.CHOICES, case_sensitive=False), default=None,
    help="Strategies to run [default: all, or Fusion_Algorithm].")
bags_argument = click.argument("inputs", metavar="IN...", nargs=-1, required=True,
                                 type=click.Path(path_type=Path, readable=False))


def algorithms(algorithm: str | None) -> tuple[str, ...] | None:
    """The strategies of --algorithm (None: the configuration's Fusion_Algorithm)."""
    return None if algorithm is None else contract.expand(algorithm)


def executor(jobs: int | None, scheduler: str | None) -> Any:
    """The engine of --jobs (local processes) or --scheduler (a dask cluster)."""
    from scanfusion_cli.campaign.executors import DaskExecutor, LocalExecutor

    if scheduler:
        if jobs is not None:
            raise click.UsageError("give --jobs or --scheduler, not both (a cluster's workers "
                                   "set its parallelism)")
        return DaskExecutor(scheduler, key=lambda t: t.key, notify=note)
    return LocalExecutor(jobs)


# ------------------------------------------------------------------- figure options
# --dpi, --size and --style of every command that draws (metrics --plot, compare --plot,
# map -o FIGURE, sweep); what they do is scanfusion_cli.evaluate.figstyle.
def figure_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Add --dpi, --size, --style to a command; its body runs with them applied."""

    @functools.wraps(fn)
    def run(*args: Any, fig_dpi: int | None, fig_size: str | None, fig_style: Path | None,
            **kwargs: Any) -> Any:
        from scanfusion_cli.evaluate.figstyle import FigureOptions, applied, check, parse_size

        opts = check(FigureOptions(fig_dpi, parse_size(fig_size) if fig_size else None,
                                   fig_style))
        with applied(opts):
            return fn(*args, **kwargs)

    run = click.option("--style", "fig_style", type=click.Path(path_type=Path), default=None,
                       metavar="FILE.mplstyle",
                       help="A matplotlib style file applied to the figures (fonts, sizes, "
                            "colours of what the package does not set).")(run)
    run = click.option("--size", "fig_size", default=None, metavar="WxH",
                       help="Figure size, inches (7x4) or cm (18x10cm); the file is exactly "
                            "that size.")(run)
    run = click.option("--dpi", "fig_dpi", type=int, default=None,
                       help="Resolution of raster figures (.png ...) [default: 130].")(run)
    return run
