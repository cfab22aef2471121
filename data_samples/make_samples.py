"""Regenerate the committed sample bags of data_samples/ bit for bit (``make samples``).

Each sample is a short window of a shipped scenario's full run (same seed, same messages as the
full run over that window), small enough to commit. The same command line through the CLI:

    scanfusion simulate corridor -o data_samples/corridor.bag --seed 1 --start 2 --frames 8
    scanfusion simulate fog_static -o data_samples/fog_static.mcap --seed 2 --start 30 --frames 10
    scanfusion simulate fog_room -o data_samples/fog_room.mcap --seed 3 --start 21.5 --frames 20

Usage: python data_samples/make_samples.py [--out DIR] [--only NAME ...] [--check]
``--check`` regenerates into a temporary directory and compares the bytes with the committed
files (exit status 1 on any difference).
"""

from __future__ import annotations

import argparse
import filecmp
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from scanfusion_cli.sim.simulate import SimResult, simulate

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Sample:
    file: str
    scenario: str
    seed: int
    frames: int
    start_s: float = 0.0

    def command(self) -> str:
        start = f" --start {self.start_s:g}" if self.start_s else ""
        return (f"scanfusion simulate {self.scenario} -o data_samples/{self.file} "
                f"--seed {self.seed}{start} --frames {self.frames}")


SAMPLES = (
    Sample("corridor.bag", "corridor", seed=1, frames=8, start_s=2.0),
    Sample("fog_static.mcap", "fog_static", seed=2, frames=10, start_s=30.0),
    Sample("fog_room.mcap", "fog_room", seed=3, frames=20, start_s=21.5),
)


def make(sample: Sample, out_dir: Path) -> SimResult:
    """Write one sample into out_dir (replacing it)."""
    return simulate(sample.scenario, out_dir / sample.file, seed=sample.seed,
                    frames=sample.frames, start_s=sample.start_s, force=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="output directory (default: here)")
    ap.add_argument("--only", nargs="*", default=None, help="sample file names to make")
    ap.add_argument("--check", action="store_true",
                    help="regenerate into a temporary directory and compare with --out")
    args = ap.parse_args(argv)
    chosen = [s for s in SAMPLES if not args.only or s.file in args.only]
    if args.only and len(chosen) != len(args.only):
        known = ", ".join(s.file for s in SAMPLES)
        print(f"unknown sample in {args.only}; samples: {known}", file=sys.stderr)
        return 2
    if args.check:
        bad = 0
        with tempfile.TemporaryDirectory() as tmp:
            for s in chosen:
                make(s, Path(tmp))
                same = filecmp.cmp(Path(tmp) / s.file, args.out / s.file, shallow=False)
                print(f"{s.file}: {'identical' if same else 'DIFFERS'}")
                bad += not same
        return 1 if bad else 0
    total = 0
    for s in chosen:
        res = make(s, args.out)
        total += res.size_bytes
        print(f"{s.file}: {res.summary()}")
    print(f"total {total / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
