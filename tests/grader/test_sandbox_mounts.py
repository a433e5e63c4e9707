"""The sandbox's set-up, without starting one: bubblewrap's mount plan (what is covered stays
covered, what the child needs is bound back), and a machine where bubblewrap may not run.

No sandbox starts here: the plan is replayed on a model of a mount tree (a list of layers,
applied in order, later layers over earlier ones) and each path is asked what it shows. The
layouts are the install shapes the grader meets: an editable checkout (the grader's folder
inside the covered project), a wheel in a virtualenv (the grader's folder, covered, inside the
virtualenv, which is visible as it is), and a virtualenv inside a covered home.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from pidrone.grader.sandbox import isolation
from pidrone.grader.sandbox.isolation import bwrap_mounts

ROOT = Path(__file__).resolve().parents[2]

SCRATCH = Path("/tmp/pidrone-sandbox-x")


def _layers(mounts: list[str]) -> list[tuple[str, Path]]:
    """(``"cover"`` | ``"host"``, path) for every mount, in bwrap's order."""
    layers: list[tuple[str, Path]] = []
    args = iter(mounts)
    for arg in args:
        if arg in ("--ro-bind", "--bind"):
            source, dest = Path(next(args)), Path(next(args))
            assert source == dest, "the sandbox binds every path onto itself"
            layers.append(("host", dest))
        elif arg == "--tmpfs":
            layers.append(("cover", Path(next(args))))
        elif arg in ("--dev", "--proc", "--dir", "--size", "--perms"):
            next(args)
            if arg == "--perms":
                assert next(args) == "--dir"
                next(args)
        else:
            raise AssertionError(f"unexpected bwrap option {arg}")
    return layers


def _visible(mounts: list[str], path: Path) -> bool:
    """Whether ``path`` shows the host's file: the last layer over it decides."""
    shown = False
    for kind, where in _layers(mounts):
        if path == where or where in path.parents:
            shown = kind == "host"
    return shown


def _check(needed: list[Path], hidden: list[Path], secrets: list[Path]) -> list[str]:
    mounts = bwrap_mounts(needed, hidden, SCRATCH)
    for path in needed:
        assert _visible(mounts, path), f"{path} is needed but hidden: {mounts}"
    for path in secrets:
        assert not _visible(mounts, path), f"{path} must be hidden: {mounts}"
    assert _visible(mounts, SCRATCH)
    return mounts


def test_wheel_install_binds_the_child_files_back_inside_the_covered_grader() -> None:
    venv = Path("/opt/course/venv")
    grader = venv / "lib/python3.11/site-packages/pidrone/grader"
    child_files = [grader / "child.py", grader / "__init__.py", grader / "harness.py"]
    mounts = _check(
        needed=[venv, venv / "bin", grader.parent / "interfaces", *child_files],
        hidden=[grader, Path("/tmp"), Path("/root")],
        secrets=[grader / "transition.py", grader / "batch.py", Path("/root/.ssh/id_rsa")],
    )
    # The visible virtualenv itself is not bound again.
    assert ("host", venv) not in _layers(mounts)


def test_editable_checkout_hides_the_project_and_binds_its_packages_back() -> None:
    root = Path("/work/course")
    grader = root / "grader"
    _check(
        needed=[root / ".venv", root / "interfaces", root / "services", grader / "child.py"],
        hidden=[root, grader, Path("/tmp")],
        secrets=[root / "solutions/x.py", root / ".git/config", grader / "transition.py"],
    )


def test_virtualenv_inside_a_covered_home_with_the_grader_covered_inside_it() -> None:
    home = Path("/home/ta")
    venv = home / "venv"
    grader = venv / "lib/python3.11/site-packages/pidrone/grader"
    _check(
        needed=[venv, grader / "child.py"],
        hidden=[home, grader, Path("/tmp")],
        secrets=[home / "notes.txt", grader / "report.py"],
    )


def test_a_needed_folder_that_is_itself_covered_is_bound_over_its_cover() -> None:
    venv = Path("/srv/venv")
    _check(needed=[venv], hidden=[venv, Path("/tmp")], secrets=[])


def test_covers_come_before_the_binds_inside_them() -> None:
    venv = Path("/opt/venv")
    grader = venv / "site-packages/pidrone/grader"
    layers = _layers(bwrap_mounts([grader / "child.py"], [grader], SCRATCH))
    order = [where for _, where in layers]
    assert order.index(grader) < order.index(grader / "child.py")


# -- a machine whose bubblewrap may not create user namespaces ---------------------------------
@pytest.fixture
def userns_restricted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """bwrap as it fails on Ubuntu 24.04 with AppArmor's restriction (this kernel has no such
    setting, so the failing call is stood in for), and no fallback that is safe."""
    fake = tmp_path / "bin" / "bwrap"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'bwrap: setting up uid map: Permission denied' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}:{os.environ['PATH']}")
    monkeypatch.setattr(isolation, "unshare_prefix", lambda: None)
    monkeypatch.setattr(isolation, "_fallback_is_safe", lambda mode: False)
    for cached in (isolation.bwrap_prefix, isolation.bwrap_probe):
        cached.cache_clear()
    yield
    for cached in (isolation.bwrap_prefix, isolation.bwrap_probe):
        cached.cache_clear()


def test_a_refused_user_namespace_is_named_with_its_fix(userns_restricted: None) -> None:
    assert isolation.available_isolation() == []
    with pytest.raises(isolation.SandboxError) as raised:
        isolation.choose_isolation("auto")
    message = str(raised.value)
    assert "setting up uid map: Permission denied" in message
    assert f"sudo sysctl -w {isolation.USERNS_SYSCTL}=0" in message
    with pytest.raises(isolation.SandboxError, match="sysctl"):
        isolation.choose_isolation("bwrap")


def test_the_grade_says_the_fix_instead_of_a_bare_failure(userns_restricted: None) -> None:
    from pidrone.grader.grade import grade_submission
    from pidrone.grader.options import GradeOptions

    repo = ROOT / "solutions"
    grade = grade_submission(repo, GradeOptions(figures=False))
    assert grade.score == 0
    assert any(isolation.USERNS_SYSCTL in note for note in grade.notes), grade.notes


def test_the_template_workflow_lifts_the_restriction() -> None:
    workflow = (ROOT / "stencil/.github/workflows/classroom.yml").read_text()
    assert f"sudo sysctl -w {isolation.USERNS_SYSCTL}=0" in workflow
    assert workflow.index(isolation.USERNS_SYSCTL) < workflow.index("pidrone grade")
    assert "cache: pip" in workflow
