"""ruff runs inside the test suite, so ``colcon test`` lints as ``make lint`` does.

Same configuration (``ruff.toml``: 99 columns, pep257 docstrings, google import order) and the
same scope (the repository: package, tests, bench, scripts, setup.py). Skipped, with the reason,
only where no ruff is installed (a colcon environment without the dev requirements).
"""

import importlib.util
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]


def _ruff_command() -> list[str] | None:
    """The running venv's ruff, else ``python -m ruff``, else a ruff on PATH; None if none."""
    beside_python = shutil.which('ruff', path=str(Path(sys.executable).parent))
    if beside_python:
        return [beside_python]
    if importlib.util.find_spec('ruff') is not None:
        return [sys.executable, '-m', 'ruff']
    on_path = shutil.which('ruff')
    return [on_path] if on_path else None


def test_ruff_is_clean():
    command = _ruff_command()
    if command is None:
        pytest.skip('ruff is not installed in this environment (pip install -r '
                    'requirements-dev.txt); `make test` lints with it')
    completed = subprocess.run(
        [*command, 'check', '--no-cache', '--config', str(REPO / 'ruff.toml'), str(REPO)],
        cwd=REPO, capture_output=True, text=True, timeout=100, check=False)
    assert completed.returncode == 0, (
        f'ruff found problems (fix them, or run `ruff check --fix`):\n'
        f'{completed.stdout}{completed.stderr}')
