"""The Makefile's guard of the interpreter: `make demo` / `make test` with a Python older than
requires-python say which version is needed and leave no .venv; a stale .venv of an old or
vanished Python is removed; `make clean` removes .venv. Run with `make` in a copy of the
Makefile (the guard stops before anything is installed)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: A Python that any version check takes for 3.9.18: `-V` says so, and `-c CODE` runs CODE in
#: this interpreter with sys.version_info replaced by 3.9's.
FAKE_39 = f"""#!/bin/sh
case "$1" in
  -V|--version) echo "Python 3.9.18"; exit 0;;
  -c) exec {sys.executable} -c "import sys
sys.version_info = (3, 9, 18, 'final', 0)
exec(compile(sys.argv[1], '<string>', 'exec'))" "$2";;
  *) echo "fake python 3.9: $*" >&2; exit 3;;
esac
"""


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    d = tmp_path / "repo"
    d.mkdir()
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy(ROOT / name, d / name)
    fake = tmp_path / "python3.9"
    fake.write_text(FAKE_39)
    fake.chmod(0o755)
    return d


def _make(repo: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", "--no-print-directory", *args], cwd=repo,
                          capture_output=True, text=True, timeout=120)


def test_the_fake_is_3_9(repo: Path) -> None:
    fake = repo.parent / "python3.9"
    r = subprocess.run([str(fake), "-c", "import sys; print(sys.version_info[:2])"],
                       capture_output=True, text=True)
    assert r.stdout.strip() == "(3, 9)"


@pytest.mark.parametrize("goal", ["demo", "test", "install"])
def test_a_python_too_old_is_named_and_no_venv_is_made(repo: Path, goal: str) -> None:
    fake = repo.parent / "python3.9"
    r = _make(repo, goal, f"PYTHON={fake}")
    assert r.returncode != 0
    assert (f"scanfusion needs Python 3.10 or newer; PYTHON={fake} is Python 3.9.18: give a "
            f"newer one, e.g. make {goal} PYTHON=python3.11") in r.stderr
    assert not (repo / ".venv").exists()
    assert "fake python 3.9" not in r.stderr  # no venv, no pip was ever asked of it


def test_a_missing_python_is_named(repo: Path) -> None:
    r = _make(repo, "demo", "PYTHON=python2.0-nowhere")
    assert r.returncode != 0
    assert "PYTHON=python2.0-nowhere is not found" in r.stderr
    assert not (repo / ".venv").exists()


def test_a_stale_venv_of_an_old_python_is_removed(repo: Path) -> None:
    """A .venv left by an earlier run with an old (or since removed) interpreter: removed,
    then the too-old PYTHON is named; nothing is left."""
    venv_bin = repo / ".venv" / "bin"
    venv_bin.mkdir(parents=True)
    shutil.copy(repo.parent / "python3.9", venv_bin / "python")
    (repo / ".venv" / ".installed").write_text("")
    fake = repo.parent / "python3.9"
    r = _make(repo, "demo", f"PYTHON={fake}")
    assert r.returncode != 0
    assert "removing .venv: its Python is missing or older than 3.10" in r.stderr
    assert "scanfusion needs Python 3.10 or newer" in r.stderr
    assert not (repo / ".venv").exists()


def test_a_good_venv_is_kept_whatever_python_is(repo: Path) -> None:
    """A working .venv (3.10+) is used as it is, even when PYTHON is too old to make one."""
    venv = repo / ".venv"
    venv.mkdir()
    (venv / "bin").mkdir()
    (venv / "bin" / "python").symlink_to(sys.executable)
    r = _make(repo, "python-check", f"PYTHON={repo.parent / 'python3.9'}")
    assert r.returncode == 0, r.stderr
    assert (venv / "bin" / "python").exists()


def test_clean_removes_the_venv_and_the_builds(repo: Path) -> None:
    (repo / ".venv" / "bin").mkdir(parents=True)
    (repo / "build").mkdir()
    ext = repo / "scanfusion_cli" / "extract"
    ext.mkdir(parents=True)
    for name in ("_binning.pyx", "_binning.c", "_binning.cpython-311-x86_64-linux-gnu.so",
                 "_fastatan.h", "scans.py"):
        (ext / name).write_text("")
    r = _make(repo, "clean")
    assert r.returncode == 0, r.stderr
    assert not (repo / ".venv").exists() and not (repo / "build").exists()
    assert sorted(p.name for p in ext.iterdir()) == ["_binning.pyx", "_fastatan.h", "scans.py"]
