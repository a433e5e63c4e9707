"""How the child describes an exception to a student: its type, its message and the student's
own line, never a file or line of the grader's.

Runs in the sandboxed child (a file of ``CHILD_FILES``). Which frames are the student's is
decided by the scratch copy the submission runs from, which the child names with
:func:`set_scratch` before it imports the submission.
"""

from __future__ import annotations

import traceback
from pathlib import Path

GRADER_DIR = Path(__file__).resolve().parent.parent  # the grader package
# How a description of an error raised in the grader's own code ends (no file or line of
# ours is ever shown to a student): the parent reports it as the grader's failure.
INSIDE_GRADER = "(inside the grader, not in your code)"

_scratch: Path | None = None  # the submission's scratch copy: frames in it are the student's


def set_scratch(folder: Path) -> None:
    """Name the scratch copy the submission is imported from, resolved (its frames are the
    student's)."""
    global _scratch
    _scratch = folder


class HandoutNameMissing(AttributeError):
    """The student's class lacks a name the handout fixes (``self.ukf``, a callback): raised by
    the grader's code, but the submission's to fix, so it is described as theirs."""


def student_line(exc: BaseException) -> str:
    """``file:line, in function: source`` of the innermost frame in the submission's files.

    A student needs the line of their own code, not the library frame where numpy finally
    complained; when no frame is theirs (an error at the task's own level) the innermost
    frame is given, and a SyntaxError gives the offending line of the file it could not
    compile. Frames of frozen or generated code (``<frozen importlib._bootstrap>``) are never
    chosen, and neither is a frame of the grader's own files: that error is the grader's
    (:data:`INSIDE_GRADER`), and a student has nothing to look up there.
    """
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if _is_file(f.filename)]
    chosen = None
    for frame in reversed(frames):
        if _scratch is not None and _is_within(Path(frame.filename), _scratch):
            chosen = frame
            break
    if chosen is None and isinstance(exc, SyntaxError) and exc.filename:
        text = (exc.text or "").strip()
        return f"{_shown_path(exc.filename)}:{exc.lineno}: {text}"
    if chosen is None and frames:
        chosen = frames[-1]
    if chosen is None or _is_within(Path(chosen.filename), GRADER_DIR):
        return ""
    return f"{_shown_path(chosen.filename)}:{chosen.lineno}, in {chosen.name}: {chosen.line}"


def describe(exc: BaseException) -> str:
    """One line for an exception: type, message (shortened) and the student's line; an error
    raised in the grader's own code, with no frame of the submission's, ends with
    :data:`INSIDE_GRADER` instead of a line."""
    try:
        message = str(exc)
    except Exception:  # a student's __str__ may raise too
        message = "<message not printable>"
    if len(message) > 500:
        message = message[:500] + "..."
    text = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
    line = student_line(exc)
    if line:
        return f"{text} (at {line})"
    frames = traceback.extract_tb(exc.__traceback__)
    ours = frames and _is_within(Path(frames[-1].filename), GRADER_DIR)
    if ours and not isinstance(exc, SyntaxError | HandoutNameMissing):
        return f"{text} {INSIDE_GRADER}"
    return text


def _is_file(filename: str) -> bool:
    """Whether a frame's file is a real one (not ``<frozen ...>``, ``<string>``): a relative
    name like that would resolve into the working directory, the scratch copy."""
    return bool(filename) and not filename.startswith("<")


def _is_within(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder)
    except (ValueError, OSError):
        return False
    return True


def _shown_path(filename: str) -> str:
    if _scratch is not None and _is_within(Path(filename), _scratch):
        return str(Path(filename).resolve().relative_to(_scratch))
    return filename
