"""The type checker on the library: ``python -m mypy`` with the project's configuration
(``[tool.mypy]`` in pyproject.toml: every module under src/parkour) reports no error."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_mypy_finds_no_error():
    out = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True,
                         text=True, timeout=900)
    report = out.stdout + out.stderr
    assert out.returncode == 0, report
    n_files = len(list((ROOT / "src" / "parkour").rglob("*.py")))
    assert f"Success: no issues found in {n_files} source files" in report, report
