"""The examples in docstrings run: every module of ours with a ``>>>`` line is doctested, so an
example cannot drift from the code it shows."""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {
    "interfaces": "pidrone.interfaces",
    "services": "pidrone.services",
    "grader": "pidrone.grader",
}


def modules_with_examples() -> list[str]:
    found = []
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "lcmtypes" in path.parts or ">>> " not in path.read_text():
                continue
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            found.append(".".join([package, *(p for p in parts if p != "__init__")]))
    return found


def test_some_modules_have_examples() -> None:
    assert modules_with_examples(), "the scan found no example: it is looking in the wrong place"


@pytest.mark.parametrize("name", modules_with_examples())
def test_the_examples_run(name: str) -> None:
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0, f"{name} has a '>>> ' line but doctest found no example"
    assert result.failed == 0
