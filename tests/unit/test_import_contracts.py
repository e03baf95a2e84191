"""The import contracts of docs/architecture.md ([tool.importlinter] in pyproject.toml) hold.

import-linter reads the package graph statically (no module is imported), so a contract broken
anywhere in markercli or sim fails this test with the chain of imports that breaks it."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_import_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe)] if exe.exists() else [shutil.which("lint-imports") or "lint-imports"]
    p = subprocess.run(cmd + ["--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "0 broken" in p.stdout
    out = " ".join(p.stdout.split())  # import-linter wraps long contract names
    for kept in ("layers: cli > mission > vision, vehicle > config", "vision never imports the vehicle link",
                 "the vehicle link never imports vision"):
        assert kept in out, f"contract missing from [tool.importlinter]: {kept}"


def test_a_stale_ignore_fails_the_check(tmp_path):
    """unmatched_ignored_imports_alerting = "error": an ignore that matches no import breaks the
    check, so ignores cannot outlive the imports they excused."""
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe)] if exe.exists() else [shutil.which("lint-imports") or "lint-imports"]
    text = (ROOT / "pyproject.toml").read_text()
    stale = '"markercli.cli.options -> sim.config", "markercli.cli.gen -> sim.config"]'
    assert '"markercli.cli.options -> sim.config"]' in text
    cfg = tmp_path / "importlinter.toml"
    cfg.write_text(text.replace('"markercli.cli.options -> sim.config"]', stale))
    p = subprocess.run(cmd + ["--no-cache", "--config", str(cfg)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode != 0
    assert "No matches for ignored import markercli.cli.gen -> sim.config" in p.stdout + p.stderr
