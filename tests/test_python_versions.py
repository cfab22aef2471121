"""Python 3.10 to 3.13: no syntax or standard-library call newer than 3.10 anywhere in the code
base, checked statically by vermin (standard-library members, modules and syntax, per version)
and ruff with target-version py310 (syntax newer than the target is an error, and its UP rules
follow the target); the planted cases show each check fails where it must."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The Python code of the repository (Cython .pyx files are not Python: vermin skips them).
CODE = ("scanfusion_cli", "tests", "bench", "experiments", "docs", "data_samples")
BIN = Path(sys.executable).parent


def vermin(*paths: str | Path) -> subprocess.CompletedProcess[str]:
    """The check `make test` runs: vermin, target 3.10 and later, annotations evaluated."""
    return subprocess.run(
        [str(BIN / "vermin"), "-t=3.10-", "--no-tips", "--violations", "--eval-annotations",
         "--exclude-regex", r"\.pyx$", *map(str, paths)],
        capture_output=True, text=True, cwd=ROOT, timeout=300)


def ruff_py310(*paths: str | Path) -> subprocess.CompletedProcess[str]:
    """ruff's pyupgrade rules and version-related syntax errors for Python 3.10."""
    return subprocess.run(
        [str(BIN / "ruff"), "check", "--no-cache", "--target-version", "py310",
         "--select", "UP", *map(str, paths)],
        capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_the_code_base_runs_on_python_3_10() -> None:
    r = vermin(*CODE)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Minimum required versions: 3.10" in r.stdout
    r = ruff_py310(*CODE)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize(("code", "what"), [
    ("import datetime\nWHEN = datetime.UTC\n", "'datetime.UTC' member requires !2, 3.11"),
    ("from datetime import UTC\n", "'datetime.UTC' member requires !2, 3.11"),
    ("from typing import Self\n", "'typing.Self' member requires !2, 3.11"),
    ("import typing\n\n\ndef f() -> typing.Self:\n    ...\n",
     "'typing.Self' member requires !2, 3.11"),
    ("try:\n    pass\nexcept* ValueError:\n    pass\n", "`except*` requires !2, 3.11"),
    ("import tomllib\n", "'tomllib' module requires !2, 3.11"),
    ("from enum import StrEnum\n", "'enum.StrEnum' member requires !2, 3.11"),
    ("from importlib.resources.abc import Traversable\n",
     "'importlib.resources.abc' module requires !2, 3.11"),
])
def test_vermin_refuses_what_3_10_lacks(tmp_path: Path, code: str, what: str) -> None:
    f = tmp_path / "new.py"
    f.write_text("from __future__ import annotations\n\n" + code)
    r = vermin(f)
    assert r.returncode != 0 and what in r.stdout, r.stdout


def test_vermin_accepts_3_10(tmp_path: Path) -> None:
    f = tmp_path / "ok.py"
    f.write_text("from datetime import datetime, timezone\n\nWHEN = datetime.now(timezone.utc)\n"
                 "PAIRS = list(zip([1], [2], strict=True))\n"
                 "match PAIRS:\n    case [(a, b)]:\n        pass\n")
    r = vermin(f)
    assert r.returncode == 0, r.stdout


@pytest.mark.parametrize(("code", "what"), [
    ("try:\n    pass\nexcept* ValueError:\n    pass\n", "Cannot use `except*` on Python 3.10"),
    ("type Pair = tuple[int, int]\n", "Cannot use `type` alias statement on Python 3.10"),
    ("def first[T](x: list[T]) -> T:\n    return x[0]\n", "Cannot use type parameter lists"),
])
def test_ruff_refuses_syntax_newer_than_3_10(tmp_path: Path, code: str, what: str) -> None:
    f = tmp_path / "new.py"
    f.write_text(code)
    r = ruff_py310(f)
    assert r.returncode != 0 and what in r.stdout, r.stdout


def test_the_project_declares_3_10() -> None:
    """pyproject.toml: the package installs on 3.10; ruff and mypy check for 3.10; vermin is a
    dev dependency (so `make install` brings the check)."""
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'^requires-python = ">=3\.10"$', text, re.M)
    assert re.search(r'^target-version = "py310"$', text, re.M)
    assert re.search(r'^python_version = "3\.10"$', text, re.M)
    assert re.search(r'^\s+"vermin>=[\d.]+,<\d+",', text, re.M)
