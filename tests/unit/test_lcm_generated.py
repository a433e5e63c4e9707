"""The committed Python LCM types are exactly what lcm-gen makes from the .lcm sources."""

from __future__ import annotations

import filecmp
from pathlib import Path

from pidrone.interfaces import lcmgen


def test_generated_types_match_sources(tmp_path: Path) -> None:
    fresh = lcmgen.generate(tmp_path)
    committed = lcmgen.GENERATED_DIR

    def files(root: Path) -> set[str]:
        return {str(p.relative_to(root)) for p in root.rglob("*.py")}

    assert files(fresh) == files(committed), "regenerate with: make lcm"
    for name in files(fresh):
        assert filecmp.cmp(fresh / name, committed / name, shallow=False), (
            f"{name} differs from lcm-gen's output: regenerate with `make lcm`, never edit it"
        )


def test_every_source_declares_the_pidrone_package() -> None:
    for source in lcmgen.LCM_SOURCES_DIR.glob("*.lcm"):
        assert "package pidrone;" in source.read_text(), source.name
