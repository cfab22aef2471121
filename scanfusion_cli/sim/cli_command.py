"""``scanfusion simulate``: the click command (registered by :mod:`scanfusion_cli.cli`).

Kept here so the simulator's options live beside the simulator; ``cli.py`` adds
:data:`simulate_cmd` to its group. Errors are ScanfusionError subclasses, which the group's
main turns into one line and an exit code.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import click

from scanfusion_cli.io.writer import FORMATS


@click.command("simulate")
@click.argument("scenario", metavar="SCENARIO")
@click.option("-o", "--output", "output", required=True,
              type=click.Path(dir_okay=True, path_type=Path),
              help="Output bag: .mcap, .bag (ROS 1) or a rosbag2 folder.")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
              help="Output format (default: from OUT's suffix).")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of all randomness (0 ... 2^64-1): the same seed gives the same bytes.")
@click.option("--frames", type=int, default=None,
              help="Simulate only this many LiDAR frames (>= 1; a prefix of the full run).")
@click.option("--start", "start_s", type=float, default=0.0,
              show_default=True, metavar="SECONDS",
              help="Begin with the first LiDAR revolution at or after this scenario time "
                   "(a window of the full run).")
@click.option("--force", is_flag=True, help="Replace an existing output.")
def simulate_cmd(scenario: str, output: Path, fmt: str | None, seed: int, frames: int | None,
                 start_s: float, force: bool) -> None:
    """Simulate a smoke scenario into a bag (LiDAR, radar, /tf, /odom, ground truth).

    SCENARIO is a shipped scenario's name (corridor, fog_static, fog_room) or a YAML file: a
    path with a slash or a .yaml suffix (./corridor, my_scene.yaml) is always a file; a bare
    name is the shipped scenario of that name first (a note says when a file of that name
    here was passed over).
    The LiDAR cloud carries a `label` field per point: 0 structure, 1 aerosol.

    \b
    Ctrl-C / SIGTERM / SIGHUP: the run stops before the next LiDAR revolution; OUT is
    completed with every revolution simulated so far (the same messages as a run with --frames
    of that many), exit code 130 (129 for SIGHUP). A second signal abandons the output. No
    temporary is left either way.
    """
    from scanfusion_cli.cli import ABANDONED, INTERRUPT_NOTE, progress_bar
    from scanfusion_cli.errors import EXIT_HANGUP, EXIT_INTERRUPTED
    from scanfusion_cli.sim.simulate import simulate

    click.get_current_context().meta[INTERRUPT_NOTE] = ABANDONED

    with progress_bar(0, "simulating", lines=True) as progress:  # a bar, or lines in a log
        res = simulate(scenario, output, fmt=fmt, seed=seed, frames=frames, force=force,
                       progress=progress, start_s=start_s)
    for note in res.notes:
        click.echo(f"scanfusion: note: {note}", err=True)
    click.echo(res.summary())
    if res.interrupted:
        try:  # (after SIGHUP the terminal may be gone: the line is lost, not the file)
            click.echo(f"scanfusion: interrupted: {res.path} is a valid file holding the "
                       f"{res.frames} frames simulated so far", err=True)
        except OSError:
            pass
        sys.exit(EXIT_HANGUP if res.stop_signal == signal.SIGHUP else EXIT_INTERRUPTED)
