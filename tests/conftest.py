"""Shared test fixtures: paths of the repository's folders, and running the CLI in-process."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def examples_dir() -> Path:
    """The commented example config files (examples/*.yaml)."""
    return REPO_ROOT / "examples"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """Test data committed with the tests (tests/data)."""
    return REPO_ROOT / "tests" / "data"


@dataclass
class CliResult:
    code: int
    out: str
    err: str

    @property
    def err_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line.strip()]


@pytest.fixture
def run_cli(capsys):
    """Run ``markercli ARGS...`` in-process: ``run_cli("gen", "marker", ...)`` -> CliResult.

    Runs in the current folder (use ``monkeypatch.chdir(tmp_path)`` first)."""
    from markercli.cli import main

    def run(*args: str) -> CliResult:
        capsys.readouterr()
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return run
