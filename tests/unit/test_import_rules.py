"""The import rules of the architecture, on every module's syntax tree.

interfaces -> nothing of ours; services -> interfaces (and services, but the services on the
bus never the desk tools of ``services/tools/``); grader -> interfaces, services and the desk
tools, never a device or the dashboard; within it the sandbox imports only itself, the checks
only outcomes, results and scenarios, the reports never the classroom, the sandbox or a grade;
nothing imports ``tests`` or ``solutions``. Every import counts: at the top, inside
functions (the lazy ones), relative ones, and ``importlib.import_module("...")`` or
``__import__("...")`` with a literal name. The generated LCM code is skipped.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PARTS = {
    "interfaces": "pidrone.interfaces",
    "services": "pidrone.services",
    "grader": "pidrone.grader",
}
GENERATED = ROOT / "interfaces" / "lcmtypes"
# By folder; a file follows the deepest folder listed that holds it.
ON_THE_DRONE = ("pidrone.services.dashboard", "pidrone.services.hardware")
FORBIDDEN = {
    "interfaces": ("pidrone.services", "pidrone.grader"),
    "services": ("pidrone.grader", "pidrone.services.tools"),
    "services/tools": ("pidrone.grader",),
    # the grader drives no device and no dashboard; its rooms know less than the whole of it
    "grader": ON_THE_DRONE,
    "grader/sandbox": ("pidrone.grader", "pidrone.services.tools", *ON_THE_DRONE),
    "grader/checks": ("pidrone.grader", "pidrone.services.tools", *ON_THE_DRONE),
    "grader/reports": (
        "pidrone.grader.classroom",
        "pidrone.grader.sandbox",
        "pidrone.grader.grade",
        "pidrone.grader.cli",
        *ON_THE_DRONE,
    ),
}
# Within what a folder is forbidden, what it may still import: the sandbox only itself (it knows
# nothing of what it runs for); the checks read outcomes and score them, they start no run.
ALLOWED = {
    "grader/sandbox": ("pidrone.grader.sandbox",),
    "grader/checks": (
        "pidrone.grader.checks",
        "pidrone.grader.results",
        "pidrone.grader.scenarios",
        "pidrone.grader.sandbox.outcome",
        "pidrone.grader.sandbox.tracebacks",
    ),
}
NEVER = ("tests", "solutions")
# Scripts of the repository that are no package: they too must not import tests or solutions.
SCRIPT_FOLDERS = ("bench", "docker")

# Known debts: edges that break a rule, in files this change does not own. Each is
# (file, imported module): line. A new edge fails; so does a debt that is paid and still listed.
KNOWN_DEBTS: dict[tuple[str, str], int] = {}

Edge = tuple[str, int, str]  # (file relative to the repository, line, imported module)


def package_of(path: Path) -> str:
    """The dotted package a module at ``path`` belongs to (for its relative imports)."""
    relative = path.relative_to(ROOT)
    part = relative.parts[0]
    base = PARTS.get(part, part)
    return ".".join([base, *relative.parts[1:-1]])


def imported(tree: ast.AST, package: str) -> list[tuple[int, str]]:
    """(line, module) of every import in ``tree``; ``from a import b`` gives ``a`` and ``a.b``."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            found.append((node.lineno, module))
            found += [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            first = node.args[0]
            literal = first.value if isinstance(first, ast.Constant) else None
            if name in ("import_module", "__import__") and isinstance(literal, str):
                found.append((node.lineno, literal))
    return found


def _within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def forbidden_edges(path: Path, source: str | None = None) -> list[Edge]:
    """The imports of the module at ``path`` that break a rule, each named once: ``from
    pidrone.grader import batch`` is the edge ``pidrone.grader``."""
    relative = path.relative_to(ROOT)
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    folders = [f for f in FORBIDDEN if relative.as_posix().startswith(f + "/")]
    folder = max(folders, key=len) if folders else ""
    banned = FORBIDDEN.get(folder, ()) + NEVER
    allowed = ALLOWED.get(folder, ())
    edges = {
        (line, module)
        for line, module in imported(tree, package_of(path))
        if _within(module, banned) and not _within(module, allowed)
    }
    return sorted(
        (relative.as_posix(), line, module)
        for line, module in edges
        if (line, module.rpartition(".")[0]) not in edges
    )


def modules() -> list[Path]:
    paths = [p for part in PARTS for p in (ROOT / part).rglob("*.py")]
    paths += [p for folder in SCRIPT_FOLDERS for p in (ROOT / folder).rglob("*.py")]
    return sorted(p for p in paths if GENERATED not in p.parents)


def test_the_scanner_sees_lazy_relative_and_literal_imports() -> None:
    """The check can fail: each kind of import it must catch, in a module of services/."""
    source = (
        "import importlib\n"
        "def lazy():\n"
        "    from pidrone.grader import batch\n"
        "    from ...grader.report import write_reports\n"
        "    importlib.import_module('pidrone.grader.redteam')\n"
        "    from pidrone import grader\n"
        "    import solutions.state_estimators\n"
        "from pidrone.interfaces import Node\n"
    )
    path = ROOT / "services" / "hardware" / "example.py"
    source += "from pidrone.services.tools import cli\n"
    found = {module for _, _, module in forbidden_edges(path, source)}
    assert found == {
        "pidrone.grader",  # from pidrone.grader import batch; from pidrone import grader
        "pidrone.grader.report",  # the relative one
        "pidrone.grader.redteam",
        "solutions.state_estimators",
        "pidrone.services.tools",  # a service reaching a desk tool
    }
    assert package_of(path) == "pidrone.services.hardware"
    tool = ROOT / "services" / "tools" / "example.py"
    assert {m for _, _, m in forbidden_edges(tool, source)} == found - {"pidrone.services.tools"}


def test_no_module_imports_across_the_rules() -> None:
    paths = modules()
    assert len(paths) > 60 and ROOT / "services" / "tools" / "cli.py" in paths
    edges = [edge for path in paths for edge in forbidden_edges(path)]
    new = [e for e in edges if (e[0], e[2]) not in KNOWN_DEBTS]
    assert not new, "imports that break the rules (file, line, module):\n" + "\n".join(
        f"  {file}:{line} imports {module}" for file, line, module in new
    )
    paid = set(KNOWN_DEBTS) - {(file, module) for file, _, module in edges}
    assert not paid, f"known debts no longer there: remove them from KNOWN_DEBTS: {sorted(paid)}"


@pytest.mark.parametrize("part", sorted(PARTS))
def test_every_part_is_walked(part: str) -> None:
    walked = [p for p in modules() if p.relative_to(ROOT).parts[0] == part]
    assert len(walked) >= 5, walked


def child_side_strays(
    name: str, readable: tuple[str, ...], source: str | None = None
) -> set[tuple[int, str]]:
    """(line, what) for each import of the child-side module ``name`` (a path relative to
    grader/) that reaches past the grader's files the sandboxed child may read (``readable``):
    a module of ``pidrone.grader`` that is not one of them, or sits in a package whose
    ``__init__.py`` is not, and the desk tools. Each imported name is followed down the
    grader's folders until it is a file (what remains is a name defined in it)."""
    grader = ROOT / "grader"
    path = grader / name
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    strays: set[tuple[int, str]] = set()
    for line, module in imported(tree, package_of(path)):
        if _within(module, ("pidrone.services.tools",)):
            strays.add((line, "pidrone.services.tools"))
        if not _within(module, ("pidrone.grader",)):
            continue
        parts = module.split(".")[2:]
        reached = ["__init__.py"]
        for depth in range(1, len(parts) + 1):
            folder = "/".join(parts[:depth])
            if (grader / folder).is_dir():
                reached.append(f"{folder}/__init__.py")
            elif (grader / f"{folder}.py").is_file():
                reached.append(f"{folder}.py")
                break
            else:
                break
        strays |= {(line, file) for file in reached if file not in readable}
    return strays


def test_the_child_side_imports_only_the_files_the_child_may_read() -> None:
    """The sandbox lets the child read only CHILD_FILES of the grader (bwrap binds them,
    Landlock allows them): a child-side module importing another of the grader's modules
    would fail only inside the sandbox, or read the parent's side."""
    from pidrone.grader.sandbox.confine import CHILD_FILES  # the one test here needing it

    probe = (
        "from pidrone.grader.sandbox import confine, run\n"
        "from pidrone.grader.sandbox.tracebacks import describe\n"
        "from pidrone.grader.checks.transition import check_transition\n"
        "from pidrone.services.tools import cli\n"
        "from pidrone.services.student import CLASS_NAME\n"
    )
    assert child_side_strays("sandbox/child.py", CHILD_FILES, probe) == {
        (1, "sandbox/run.py"),
        (3, "checks/__init__.py"),
        (3, "checks/transition.py"),
        (4, "pidrone.services.tools"),
    }
    assert "sandbox/child.py" in CHILD_FILES and "sandbox/harness.py" in CHILD_FILES
    missing = [name for name in CHILD_FILES if not (ROOT / "grader" / name).is_file()]
    assert not missing, f"CHILD_FILES names files that do not exist: {missing}"
    strays = {
        (name, *stray) for name in CHILD_FILES for stray in child_side_strays(name, CHILD_FILES)
    }
    assert not strays, "child-side imports of files the child cannot read:\n" + "\n".join(
        f"  grader/{name}:{line} imports {what}" for name, line, what in sorted(strays)
    )


@pytest.mark.parametrize(
    ("path", "source", "edges"),
    [
        ("grader/checks/x.py", "from pidrone.grader.classroom import batch\n", 1),
        ("grader/checks/x.py", "from pidrone.grader.sandbox.run import run_task\n", 1),
        ("grader/checks/x.py", "from pidrone.grader.sandbox.outcome import Outcome\n", 0),
        ("grader/sandbox/x.py", "from pidrone.grader.checks import rubric\n", 1),
        ("grader/sandbox/x.py", "from pidrone.grader import grade\n", 1),
        ("grader/sandbox/x.py", "from . import outcome\n", 0),
        ("grader/reports/x.py", "import pidrone.grader.classroom.batch\n", 1),
        ("grader/x.py", "from pidrone.services.hardware import vl53l0x\n", 1),
        ("grader/x.py", "from pidrone.services.tools import scenario\n", 0),
    ],
)
def test_the_grader_rooms_rules(path: str, source: str, edges: int) -> None:
    assert len(forbidden_edges(ROOT / path, source)) == edges


def test_every_package_folder_is_in_the_wheel() -> None:
    """A folder of ours with an ``__init__.py`` that pyproject.toml's package list misses is
    left out of the wheel (as grader/assignments once was: every installed grade failed)."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = set()
    for part, package in PARTS.items():
        for init in (ROOT / part).rglob("__init__.py"):
            relative = init.parent.relative_to(ROOT / part)
            found.add(".".join([package, *relative.parts]))
    assert found - listed == set(), "add these to [tool.setuptools] packages"
