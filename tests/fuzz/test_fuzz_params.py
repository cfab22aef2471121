"""Fuzzing the parameter-file loader (`make fuzz`; skipped without --run-fuzz).

Inputs: real parameter files (a plain file from `params --yaml`, a ROS 2 file, a full
`rosparam dump`) mutated byte by byte; YAML documents hypothesis builds (nested mappings and
lists of every scalar, node sections, ros__parameters levels, system keys); and hand-written
hostile shapes with random sizes (nested aliases, recursive aliases, deep nesting, duplicate
keys, merge keys). Each is written to a file and read with ``load_config`` and
``read_params_file``.

The only acceptable failure is ConfigError whose one-line text names the file and stays short;
a result must be a valid configuration. Any other exception is a crash; a case that runs past
its time limit (SIGALRM, 20 s; the largest file within the limits takes 2-3 s) is a hang.
About a minute here; SCANFUSION_FUZZ_SCALE (default 1) multiplies the number of cases.
"""

from __future__ import annotations

import os
import signal
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.fuzz

SCALE = float(os.environ.get("SCANFUSION_FUZZ_SCALE", "1"))
TIME_LIMIT_S = 20


def _seeds() -> list[bytes]:
    from scanfusion_cli.config import Config, dump_yaml

    plain = dump_yaml(Config()).encode()
    ros2 = dump_yaml(Config(), "scan_fusion").encode()
    dump = (b"rosdistro: 'noetic\n\n  '\nroslaunch:\n  uris: {host_a__1: 'http://a:1/'}\n"
            b"run_id: 2b2d5a0e\nuse_sim_time: true\namcl: {laser_max_range: 12.0}\n"
            b"scan_fusion: {dF: 0.4, Fusion_Algorithm: GridBased}\n"
            b"velodyne_to_laserscan: {planar_points: 30}\n")
    wild = b"/**:\n  ros__parameters:\n    use_sim_time: true\n    alpha: 0.4\n"
    alias = b"common: &c {dF: 0.4}\nscan_fusion:\n  <<: *c\n  alpha: 0.2\n"
    return [plain, ros2, dump, wild, alias]


@contextmanager
def _time_limit() -> Iterator[None]:
    def hang(signum: int, frame: object) -> None:
        raise TimeoutError(f"no result within {TIME_LIMIT_S} s (a hang)")

    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(TIME_LIMIT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def check(data: bytes) -> None:
    from scanfusion_cli.config import Config, ConfigError, load_config, read_params_file

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.yaml"
        p.write_bytes(data)
        for fn in (load_config, read_params_file):
            try:
                with _time_limit():
                    out: Any = fn(p)
            except ConfigError as err:
                msg = str(err)
                assert "\n" not in msg and len(msg) < 600, msg[:700]
                assert str(p) in msg, msg
                continue
            if fn is load_config:
                assert isinstance(out, Config)


# ------------------------------------------------------------------------- byte mutations
@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    data = bytearray(draw(st.sampled_from(_seeds())))
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["flip", "set", "insert", "delete", "cut", "dup"]))
        i = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set" and data:
            data[i] = draw(st.sampled_from([0, 0xFF, ord("&"), ord("*"), ord("["), ord("{"),
                                            ord(":"), ord("\n"), ord(" "), ord("-")]))
        elif kind == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del data[i:i + draw(st.integers(1, 16))]
        elif kind == "cut":
            del data[i:]
        elif kind == "dup":
            j = draw(st.integers(i, len(data)))
            data[j:j] = data[i:j] * draw(st.integers(1, 4))
    return bytes(data)


@settings(max_examples=int(300 * SCALE), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzz_mutated_parameter_files(data: bytes) -> None:
    check(data)


# ------------------------------------------------------------------------- structured YAML
_NAMES = ["dF", "alpha", "planar_points", "maxIterations", "res", "Fusion_Algorithm",
          "MPR_Version", "sync_clock", "room_height_min", "room_height_max", "use_sim_time",
          "rosdistro", "run_id", "roslaunch", "ros__parameters", "scan_fusion",
          "velodyne_to_laserscan", "/**", "amcl", "p", "i", "d", "planar_point", ""]
_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
    st.sampled_from(["GridBased", "all", "LUH", "oru", "log", "nan", "inf", "1e400", "0x10",
                     "1_000", "~", "yes"]))
_KEYS = st.one_of(st.sampled_from(_NAMES), st.text(max_size=12), st.integers(-5, 5))
_TREES = st.recursive(_SCALARS, lambda children: st.one_of(
    st.lists(children, max_size=4), st.dictionaries(_KEYS, children, max_size=5)),
    max_leaves=30)


@settings(max_examples=int(300 * SCALE), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(_KEYS, _TREES, max_size=6))
def test_fuzz_structured_parameter_files(doc: dict[Any, Any]) -> None:
    check(yaml.safe_dump(doc, allow_unicode=True).encode())


# ------------------------------------------------------------------------- hostile shapes
@st.composite
def hostile(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["bomb", "recursive", "deep_flow", "deep_block", "duplicate",
                                 "merge", "wide"]))
    n = draw(st.integers(1, 40))
    if kind == "bomb":
        width = draw(st.integers(2, 12))
        text = "a0: &a0 [" + ",".join(["x"] * width) + "]\n"
        for i in range(1, n):
            text += f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * width) + "]\n"
    elif kind == "recursive":
        text = "a: &x " + "{b: " * n + "*x" + "}" * n + "\n"
    elif kind == "deep_flow":
        text = "scan_fusion: " + "[" * (n * draw(st.integers(1, 500))) + "\n"
    elif kind == "deep_block":
        text = "".join(" " * i + f"k{i}:\n" for i in range(n * 3)) + " " * (n * 3) + "x: 1\n"
    elif kind == "duplicate":
        text = "".join(f"scan_fusion: {{dF: 0.{i + 1}}}\n" for i in range(n))
    elif kind == "merge":
        text = "b: &b {dF: 0.4}\n" + "".join(f"n{i}: {{<<: *b, alpha: 0.{i % 9}}}\n"
                                           for i in range(n))
    else:
        text = "other:\n  big: [" + ",".join(["1"] * (n * draw(st.integers(1, 5000)))) + "]\n"
    return text.encode()


@settings(max_examples=int(300 * SCALE), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(hostile())
def test_fuzz_hostile_parameter_files(data: bytes) -> None:
    check(data)
