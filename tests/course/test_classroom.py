"""The stencil is generated from the solutions, and a template export leaks no answer."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from pidrone.services import classroom

ROOT = classroom.REPO_ROOT


def fenced_lines(text: str) -> list[str]:
    """Non-trivial lines inside BEGIN/END SOLUTION fences."""
    lines, inside = [], False
    for line in text.splitlines():
        if "BEGIN SOLUTION" in line:
            inside = True
        elif "END SOLUTION" in line:
            inside = False
        elif inside and len(line.strip()) > 12:
            lines.append(line.strip())
    return lines


def test_committed_stencil_is_what_the_solutions_generate() -> None:
    assert classroom.stale_stencil_files() == [], "run `pidrone classroom stencil`"
    assert len(classroom.stencil_files()) >= 2


def test_strip_solutions() -> None:
    text = "a\n# STENCIL: b = 1\n# BEGIN SOLUTION\nsecret\n# END SOLUTION\nc\n"
    assert classroom.strip_solutions(text) == "a\nb = 1\nc\n"
    assert classroom.strip_solutions("  % STENCIL: \\answer{}\n") == "  \\answer{}\n"
    with pytest.raises(classroom.MarkerError, match="never closed"):
        classroom.strip_solutions("# BEGIN SOLUTION\nx\n")
    with pytest.raises(classroom.MarkerError, match="without BEGIN"):
        classroom.strip_solutions("# END SOLUTION\n")
    with pytest.raises(classroom.MarkerError, match="inside the block"):
        classroom.strip_solutions("# BEGIN SOLUTION\n# BEGIN SOLUTION\n")


def test_template_leaks_nothing_from_solutions(tmp_path: Path) -> None:
    out = classroom.write_template(tmp_path / "template")
    exported = {p.relative_to(out) for p in out.rglob("*") if p.is_file() and ".git" not in p.parts}
    stencil = {
        p.relative_to(ROOT / "stencil")
        for p in (ROOT / "stencil").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    }
    assert exported == stencil, "the template is the stencil, nothing more"
    secrets = []  # answer lines that the question itself does not contain
    for source in (ROOT / "solutions").rglob("*"):
        if source.suffix in (".py", ".tex"):
            question = classroom.strip_solutions(source.read_text())
            secrets += [s for s in fenced_lines(source.read_text()) if s not in question]
    assert len(secrets) > 10
    solution_only = {p.name for p in (ROOT / "solutions").iterdir() if p.suffix == ".png"}
    for path in exported:
        assert path.name not in solution_only
        if path.suffix in classroom.TEXT_SUFFIXES:
            text = (out / path).read_text()
            assert not any(word in text for word in classroom.MARKER_WORDS), path
            leaked = [line for line in secrets if line in text]
            assert not leaked, f"{path} holds answer lines: {leaked[:3]}"
    log = subprocess.run(["git", "log", "--oneline"], cwd=out, capture_output=True, text=True)
    assert log.returncode == 0 and len(log.stdout.splitlines()) == 1


def test_template_refuses_a_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "x").write_text("keep me")
    with pytest.raises(FileExistsError):
        classroom.write_template(tmp_path, init_git=False)
    assert (tmp_path / "x").read_text() == "keep me"


def test_solution_repo_is_complete(tmp_path: Path) -> None:
    out = classroom.write_solution(tmp_path / "solution")
    student = (out / "state_estimators/student_state_estimator_ukf_2d.py").read_text()
    assert "BEGIN SOLUTION" in student and "NotImplementedError" not in student.replace(
        "# STENCIL: raise NotImplementedError", ""
    )
    assert (out / "ir_sample_variance_calculation.py").is_file()
    assert (out / "ir_histogram.png").is_file()


def test_the_classroom_workflow_runs_commands_that_exist() -> None:
    from pidrone.services import cli

    workflow = (ROOT / "stencil" / ".github" / "workflows" / "classroom.yml").read_text()
    commands = [
        line.strip().split("run:")[-1].strip()
        for line in workflow.splitlines()
        if line.strip().startswith(("pidrone ", "run: pidrone "))
    ]
    assert any(c.startswith("pidrone grade .") for c in commands), commands
    parser = cli.build_parser()
    for command in commands:
        args = parser.parse_args(command.split()[1:])
        assert args.func is not None
