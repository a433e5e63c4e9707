"""ir_sample_variance_calculation.py gives numpy's sample variance and clear errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pidrone.services.tools import classroom

TOOL = classroom.REPO_ROOT / "stencil" / "ir_sample_variance_calculation.py"


def run_tool(cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(TOOL), *argv], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_variance_matches_numpy(tmp_path: Path) -> None:
    readings = np.random.default_rng(3).normal(0.3, 0.02, 500)
    (tmp_path / "ir_data.txt").write_text("\n".join(f"{r:.6f}" for r in readings) + "\n\n")
    result = run_tool(tmp_path, "--save", "h.png", "-n", "30")
    assert result.returncode == 0, result.stderr
    expected = np.var(np.round(readings, 6), ddof=1)
    printed = float(result.stdout.split("sample variance:")[1].split()[0])
    assert printed == pytest.approx(expected, rel=1e-6)
    assert (tmp_path / "h.png").stat().st_size > 5_000
    line = run_tool(tmp_path, "-l", "--save", "l.png")
    assert line.returncode == 0 and (tmp_path / "l.png").is_file()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "cannot find ir_data.txt"),
        ("", "holds 0 reading"),
        ("0.3\nrange: 0.31\n", "ir_data.txt:2: not a number"),
        ("0.3\nnan\n", "not a finite"),
    ],
)
def test_clear_errors(tmp_path: Path, content: str | None, message: str) -> None:
    if content is not None:
        (tmp_path / "ir_data.txt").write_text(content)
    result = run_tool(tmp_path, "--no-plot")
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
