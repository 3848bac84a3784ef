"""The linter (ruff, rules in ruff.toml) and the type checker (mypy) over the whole tree: they
run with the tests, so a change that breaks either fails CI."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the packages' Python modules (their tests are linted, not type-checked).
TYPED = ('knee_mocap/knee_mocap', 'knee_model/knee_model', 'knee_orthosis_ctrl/knee_orthosis_ctrl',
         'knee_bringup/knee_bringup')


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def test_ruff_finds_nothing() -> None:
    res = _run('ruff', 'check', '--no-cache', '.')
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


def test_mypy_finds_nothing(tmp_path: Path) -> None:
    res = _run('mypy', '--ignore-missing-imports', '--cache-dir', str(tmp_path / 'mypy'), *TYPED)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
