"""The stencil is generated from the solutions, and a template export leaks no answer."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from pidrone.services.student import DEFAULT_STUDENT_FILE, STUDENT_FILE_7D
from pidrone.services.tools import classroom
from pidrone.services.tools.wheel import wheel_texts

ROOT = classroom.REPO_ROOT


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


def test_template_leaks_nothing_from_solutions(tmp_path: Path, course_wheel: Path) -> None:
    out = classroom.write_template(tmp_path / "template", wheel=course_wheel)
    exported = {p.relative_to(out) for p in out.rglob("*") if p.is_file() and ".git" not in p.parts}
    stencil = {
        p.relative_to(ROOT / "stencil")
        for p in (ROOT / "stencil").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    }
    extra = {Path(".gitignore"), Path("tools") / course_wheel.name}
    extra |= {Path(name) for name in classroom.student_files(ROOT)}
    assert {Path("docs/handout.md"), Path("docs/tuning.md"), Path("launch/sim.toml")} <= extra
    assert Path("docs/ukf7d.md") in extra, "the 7-D part's model, as the handout is"
    assert exported == stencil | extra, "the stencil, what students read, the course tools"
    assert {DEFAULT_STUDENT_FILE, STUDENT_FILE_7D, Path("ukf7d_written_solutions.tex")} <= exported
    secrets = classroom.answer_lines()
    assert len(secrets) > 10
    # the 7-D part's answers are among those looked for (its R, its start, its written part)
    for answer in (
        "self.measurement_cov_camera_pose = np.diag([0.03**2, 0.03**2, 0.03**2])",
        "self.ukf.x[[X, Y, YAW]] = self.last_camera_pose",
        "\\answer{A yaw is a point on a circle: $\\psi$ and $\\psi + 2\\pi$ are one heading, but "
        "the filter's",
    ):
        assert answer in secrets, answer
    solution_only = {p.name for p in (ROOT / "solutions").iterdir() if p.suffix == ".png"}
    texts = {}
    for path in exported:
        assert path.name not in solution_only
        if path.suffix in classroom.TEXT_SUFFIXES:
            texts[str(path)] = (out / path).read_text()
            assert not any(word in texts[str(path)] for word in classroom.MARKER_WORDS), path
    texts |= {
        name: text
        for name, text in wheel_texts(out / "tools" / course_wheel.name).items()
        if name not in classroom.REFERENCE_FILES
    }
    assert any(name.startswith("pidrone/grader/") for name in texts), "the wheel was read"
    assert classroom.answers_in(texts, secrets) == []
    log = subprocess.run(["git", "log", "--oneline"], cwd=out, capture_output=True, text=True)
    assert log.returncode == 0 and len(log.stdout.splitlines()) == 1


def test_the_leak_check_finds_an_answer_and_refuses(tmp_path: Path, course_wheel: Path) -> None:
    answer = sorted(classroom.answer_lines())[0]
    texts = {"README.md": f"intro\n    {answer}\n"}
    assert classroom.answers_in(texts, classroom.answer_lines()) == [f"README.md:2: {answer}"]
    # a stencil that grew an answer line is refused, and nothing is left behind
    root = tmp_path / "course"
    for part in ("stencil", "solutions", "course_docs", "pyproject.toml"):
        source = ROOT / part
        if source.is_dir():
            shutil.copytree(source, root / part)
        else:
            shutil.copy2(source, root / part)
    readme = root / "stencil" / "README.md"
    readme.write_text(readme.read_text() + f"\n    {answer}\n")
    out = tmp_path / "template"
    with pytest.raises(RuntimeError, match="answers found in the template"):
        classroom.write_template(out, root=root, init_git=False, wheel=course_wheel)
    assert not out.exists()


def test_the_template_ignores_what_the_tools_leave_behind() -> None:
    ignored = classroom.GITIGNORE.splitlines()
    for pattern in ("*.lcmlog", "ir_data.txt", "out/", "*.png", "!ir_histogram.png"):
        assert pattern in ignored
    readme = (ROOT / "stencil" / "README.md").read_text()
    for words in ("pidrone dashboard", "--save ir_histogram.png", "kill %1", "tools/pidrone_ukf"):
        assert words in readme, words
    assert "git+" not in readme and "COURSE_TOOLS" not in readme


def test_template_refuses_a_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "x").write_text("keep me")
    with pytest.raises(FileExistsError):
        classroom.write_template(tmp_path, init_git=False)
    assert (tmp_path / "x").read_text() == "keep me"


def test_solution_repo_is_complete(tmp_path: Path) -> None:
    out = classroom.write_solution(tmp_path / "solution")
    student = (out / DEFAULT_STUDENT_FILE).read_text()
    assert "BEGIN SOLUTION" in student and "NotImplementedError" not in student.replace(
        "# STENCIL: raise NotImplementedError", ""
    )
    assert (out / "ir_sample_variance_calculation.py").is_file()
    assert (out / "ir_histogram.png").is_file()


def test_the_classroom_workflow_runs_commands_that_exist() -> None:
    from pidrone.services.tools import cli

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


@pytest.mark.heavy  # three wheel builds; the TA guide's heavy run takes the relative path too
def test_template_and_wheel_take_paths_relative_to_the_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The TA guide's first command, from a folder that is not the checkout: pip builds the
    wheel in a scratch copy, so a relative OUT_DIR must not be read from there."""
    from pidrone.services.tools import cli

    work = tmp_path / "course"
    work.mkdir()
    monkeypatch.chdir(work)
    assert cli.main(["classroom", "template", "../ukf2d-template"]) == 0, capsys.readouterr()
    template = tmp_path / "ukf2d-template"
    wheels = list((template / "tools").glob("pidrone_ukf-*.whl"))
    assert len(wheels) == 1 and (template / DEFAULT_STUDENT_FILE).is_file()
    assert str(template) in capsys.readouterr().out, "says where it went, as an absolute path"
    log = subprocess.run(["git", "log", "--oneline"], cwd=template, capture_output=True, text=True)
    assert len(log.stdout.splitlines()) == 1

    assert cli.main(["classroom", "wheel", "dist"]) == 0, capsys.readouterr()
    built = list((work / "dist").glob("pidrone_ukf-*.whl"))
    assert len(built) == 1 and any(n.startswith("pidrone/grader/") for n in wheel_texts(built[0]))
    relative = os.path.relpath(built[0], work)
    argv = ["classroom", "wheel", "drone", "--drone", "--from-wheel", relative]
    assert cli.main(argv) == 0, capsys.readouterr()
    (drone,) = (work / "drone").glob("pidrone_ukf-*.whl")
    assert not any(n.startswith("pidrone/grader/") for n in wheel_texts(drone))
