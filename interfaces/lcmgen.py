"""Regenerate the Python LCM types from ``interfaces/lcm/*.lcm`` with ``lcm-gen``.

The generated package is committed (so an install needs no code generation) and a test
regenerates it into a scratch folder and diffs, so the sources and the Python never drift.

    python -m pidrone.interfaces.lcmgen          # rewrite interfaces/lcmtypes/
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

INTERFACES_DIR = Path(__file__).resolve().parent
LCM_SOURCES_DIR = INTERFACES_DIR / "lcm"
GENERATED_DIR = INTERFACES_DIR / "lcmtypes"
# Generated modules live at pidrone.interfaces.lcmtypes.pidrone.<type>: the LCM package
# is `pidrone`, prefixed so it does not shadow the Python namespace of the same name.
PACKAGE_PREFIX = "pidrone.interfaces.lcmtypes"


def find_lcm_gen() -> str:
    """Return the path of the ``lcm-gen`` that ships in the ``lcm`` wheel."""
    beside_python = Path(sys.executable).with_name("lcm-gen")
    if beside_python.exists():
        return str(beside_python)
    found = shutil.which("lcm-gen")
    if found is None:
        raise FileNotFoundError("lcm-gen not found: install the `lcm` package (pip install lcm)")
    return found


def generate(out_dir: Path) -> Path:
    """Run lcm-gen on every ``.lcm`` source; write the ``lcmtypes`` package into ``out_dir``.

    Returns the path of the written ``lcmtypes`` folder.
    """
    sources = sorted(LCM_SOURCES_DIR.glob("*.lcm"))
    with tempfile.TemporaryDirectory() as scratch:
        subprocess.run(
            [find_lcm_gen(), "--python", "--ppath", scratch, "--package-prefix", PACKAGE_PREFIX]
            + [str(s) for s in sources],
            check=True,
        )
        produced = Path(scratch, *PACKAGE_PREFIX.split("."))
        target = out_dir / "lcmtypes"
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(produced, target)
    return target


if __name__ == "__main__":
    print(f"wrote {generate(INTERFACES_DIR)}")
