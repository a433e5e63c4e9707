"""The scratch copy of a submission: the only folder a sandboxed run may write.

Copied without following links (the grader may be root), bounded in size and entries, handed
to the run's uid, and removed afterwards whatever the submission did to its permissions.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from pathlib import Path

# Never copied into the scratch folder: history and caches are not part of a submission.
_SKIP_NAMES = {".git", "__pycache__", ".venv", ".mypy_cache", ".pytest_cache"}


class TooLarge(Exception):
    pass


def copy_submission(src: Path, dst: Path, budget: int, max_entries: int = 20_000) -> None:
    """Copy regular files, folders and symlinks (as links, never followed) of ``src``.

    Following a link would let a submission make the grader, which may be root, copy any file
    of the machine into the scratch folder; fifos and devices are skipped (opening a fifo
    would block). Iterative, so deep nesting cannot exhaust the grader's stack.
    """
    used = entries_seen = 0
    stack = [(src, dst)]
    while stack:
        source, target = stack.pop()
        with os.scandir(source) as entries:
            for entry in entries:
                if entry.name in _SKIP_NAMES:
                    continue
                entries_seen += 1
                if entries_seen > max_entries:
                    raise TooLarge(f"the submission has more than {max_entries} files")
                out = target / entry.name
                if entry.is_symlink():
                    os.symlink(os.readlink(entry.path), out)
                elif entry.is_dir(follow_symlinks=False):
                    out.mkdir()
                    stack.append((Path(entry.path), out))
                elif entry.is_file(follow_symlinks=False):
                    used += entry.stat(follow_symlinks=False).st_size
                    if used > budget:
                        raise TooLarge(f"the submission is larger than {budget} bytes")
                    shutil.copyfile(entry.path, out, follow_symlinks=False)


def chown_tree(root: Path, uid: int) -> None:
    os.chown(root, uid, uid, follow_symlinks=False)
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            os.chown(os.path.join(folder, name), uid, uid, follow_symlinks=False)


def remove_tree(root: Path) -> None:
    """Delete the scratch folder even where the submission made parts of it read-only."""

    def unlock(_function: object, path: str, _exc: object) -> None:
        for target in (os.path.dirname(path), path):
            with contextlib.suppress(OSError, NotImplementedError):
                os.chmod(target, 0o700, follow_symlinks=False)
        try:
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path, ignore_errors=True)
            else:
                os.unlink(path)
        except OSError:
            pass

    if sys.version_info >= (3, 12):
        shutil.rmtree(root, onexc=unlock)
    else:
        shutil.rmtree(root, onerror=unlock)
