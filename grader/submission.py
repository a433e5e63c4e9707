"""Find the student's file in what was handed in, whatever shape the hand-in has.

Submissions arrive as a repository (the file at ``state_estimators/``), a zip unpacked with its
top folder (the repository one folder down), or the file alone (Gradescope's plain upload puts
it straight into the submission folder, perhaps under another name). :func:`located` gives the
folder to grade, laid out as a repository: the hand-in itself where it is one, else a staging
copy of just the student's file (and the written solutions beside it, if any).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pidrone.services.student import CLASS_NAME, DEFAULT_STUDENT_FILE

WRITTEN = ("ukf2d_written_solutions.tex", "ukf2d_written_solutions.pdf")
# A loose file larger than this is not read to look for the class (the copy is still bounded
# by the sandbox's own submission budget).
_SNIFF_BYTES = 2_000_000


@dataclass(frozen=True)
class Located:
    """Where the student's file was found: ``folder`` is laid out as a repository."""

    folder: Path
    how: str  # "repository", "top folder", "single file" or "missing"
    source: Path | None  # the student's file as handed in

    @property
    def found(self) -> bool:
        return self.how != "missing"


def _defines_the_class(path: Path, class_name: str = CLASS_NAME) -> bool:
    try:
        if path.stat().st_size > _SNIFF_BYTES:
            return False
        text = path.read_text(errors="replace")
    except OSError:
        return False
    return f"class {class_name}" in text


def _loose_file(folder: Path, student_file: Path, class_name: str) -> Path | None:
    """The one Python file at the top of ``folder`` that is the student's filter."""
    named = folder / student_file.name
    if named.is_file():
        return named
    candidates = [
        p for p in sorted(folder.glob("*.py")) if p.is_file() and _defines_the_class(p, class_name)
    ]
    return candidates[0] if len(candidates) == 1 else None


def _top_folder(folder: Path, student_file: Path) -> Path | None:
    """The one folder directly below ``folder`` laid out as a repository."""
    found = [p for p in sorted(folder.iterdir()) if p.is_dir() and (p / student_file).is_file()]
    return found[0] if len(found) == 1 else None


@contextlib.contextmanager
def located(
    handed_in: Path,
    student_file: Path = DEFAULT_STUDENT_FILE,
    class_name: str = CLASS_NAME,
    written: tuple[str, ...] = WRITTEN,
) -> Iterator[Located]:
    """The folder to grade for ``handed_in`` (a folder or a ``.py`` file); a staging copy, if
    one is made, is removed when the block ends. Never raises for the hand-in's shape. The
    student's file is the 2-D filter's unless another part's is named (``student_file``, whose
    class is ``class_name``, its written part ``written``)."""
    handed_in = Path(handed_in)
    if handed_in.is_dir() and (handed_in / student_file).is_file():
        yield Located(handed_in, "repository", handed_in / student_file)
        return
    loose: Path | None = None
    if handed_in.is_dir():
        top = _top_folder(handed_in, student_file)
        if top is not None:
            yield Located(top, "top folder", top / student_file)
            return
        loose = _loose_file(handed_in, student_file, class_name)
    elif handed_in.is_file() and handed_in.suffix == ".py":
        loose = handed_in
    if loose is None:
        yield Located(handed_in, "missing", None)
        return
    with tempfile.TemporaryDirectory(prefix="pidrone-submission-") as scratch:
        staged = Path(scratch)
        (staged / student_file).parent.mkdir(parents=True)
        shutil.copyfile(loose, staged / student_file)
        for name in written:
            beside = loose.parent / name
            if beside.is_file():
                shutil.copyfile(beside, staged / name)
        yield Located(staged, "single file", loose)
