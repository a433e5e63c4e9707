"""This project's wheel: what the Gradescope bundle and the student template install, so that
students and TAs grade with the same, version-pinned code and nobody needs read access to the
course repository.

The wheel holds the packages only (interfaces, services, grader): never ``solutions/``. It is
built with ``pip wheel . --no-deps`` from a scratch copy of the checkout, so the build leaves
nothing behind in the tree.

A drone gets the same distribution without the grader (:func:`drone_wheel`): no
``pidrone/grader/`` files and none of the commands the grader adds to the CLI (its
``pidrone.commands`` entry points), so nothing of grading is installed where the filter flies
and ``pidrone --help`` there names no grade command.
"""

from __future__ import annotations

import base64
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from pidrone.services.tools.cli import ENTRY_POINT_GROUP

WHEEL_TIMEOUT_S = 600.0
WHEEL_GLOB = "pidrone_ukf-*.whl"
# Not copied for the wheel build: history, environments, caches, outputs of earlier builds.
_BUILD_IGNORE = (
    ".git",
    ".venv",
    "venv",
    "__pycache__",
    "*.pyc",
    "*.egg-info",
    "build",
    "dist",
    "out",
    ".pytest_cache",
    ".ruff_cache",
    ".mypy_cache",
    "*.lcmlog",
)


class WheelError(RuntimeError):
    """The wheel could not be built (no checkout to build from, or pip failed)."""


def build_wheel(root: Path, wheel_dir: Path, timeout: float = WHEEL_TIMEOUT_S) -> Path:
    """Build this project's wheel from a scratch copy of ``root`` into ``wheel_dir``; return
    its path. Either may be relative to the working directory: pip runs in the scratch copy,
    so both are made absolute first."""
    root, wheel_dir = root.resolve(), wheel_dir.resolve()
    if not (root / "pyproject.toml").is_file():
        raise WheelError(
            f"no pyproject.toml under {root}: run this from a checkout of the course repo"
        )
    with tempfile.TemporaryDirectory(prefix="pidrone-wheel-") as scratch:
        source = Path(scratch) / "src"
        shutil.copytree(root, source, ignore=shutil.ignore_patterns(*_BUILD_IGNORE))
        wheel_dir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "-w", str(wheel_dir)]
        env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}
        try:
            done = subprocess.run(
                cmd,
                cwd=source,
                env=env,
                stdin=subprocess.DEVNULL,
                capture_output=True,
                text=True,
                timeout=timeout,
                check=False,
            )
        except subprocess.TimeoutExpired as exc:
            raise WheelError(f"pip wheel took longer than {timeout:g} s") from exc
        if done.returncode != 0:
            tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-15:])
            raise WheelError(f"pip wheel failed (exit {done.returncode}):\n{tail}")
    wheels = sorted(wheel_dir.glob(WHEEL_GLOB))
    if len(wheels) != 1:
        raise WheelError(f"expected one pidrone_ukf wheel in {wheel_dir}, found {len(wheels)}")
    return wheels[0]


def wheel_texts(wheel: Path) -> dict[str, str]:
    """The text members of a wheel, by their name inside it (binary members are skipped)."""
    texts = {}
    with zipfile.ZipFile(wheel) as archive:
        for name in archive.namelist():
            try:
                texts[name] = archive.read(name).decode()
            except UnicodeDecodeError:
                continue
    return texts


GRADER_PACKAGE = "pidrone/grader/"


def _without_group(text: str, group: str) -> str:
    """An entry_points.txt without its ``[group]`` section."""
    kept, inside = [], False
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("[") and stripped.endswith("]"):
            inside = stripped[1:-1].strip() == group
        if not inside:
            kept.append(line)
    return "\n".join(kept).strip() + "\n"


def _record_row(name: str, data: bytes) -> str:
    """A RECORD line: the file, its sha256 (urlsafe base64, no padding) and its size."""
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{name},sha256={digest},{len(data)}"


def drone_wheel(wheel: Path, out_dir: Path) -> Path:
    """The drone's copy of ``wheel`` in ``out_dir`` (same name): without the grader's files and
    without the commands it adds, its RECORD written again to match."""
    wheel, out_dir = wheel.resolve(), out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / wheel.name
    if out.resolve() == wheel.resolve():
        raise WheelError(f"{out} would overwrite the wheel it is made from")
    with zipfile.ZipFile(wheel) as source, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as slim:
        records = [n for n in source.namelist() if n.endswith(".dist-info/RECORD")]
        if len(records) != 1:
            raise WheelError(f"{wheel} is not a wheel: {len(records)} RECORD files")
        rows = []
        for info in source.infolist():
            if info.filename.startswith(GRADER_PACKAGE) or info.filename == records[0]:
                continue
            data = source.read(info)
            if info.filename.endswith(".dist-info/entry_points.txt"):
                data = _without_group(data.decode(), ENTRY_POINT_GROUP).encode()
            slim.writestr(info, data)  # the original entry keeps its permissions
            rows.append(_record_row(info.filename, data))
        slim.writestr(records[0], "\n".join([*rows, f"{records[0]},,"]) + "\n")
    return out
