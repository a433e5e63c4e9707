"""A classroom router's password file: the ``user:password`` lines zenoh's ``dictionary_file``
reads, and the rule that a file of secrets is readable by its owner alone.

Read by the router when it checks its config before starting, and by ``pidrone classroom
credentials`` (:mod:`pidrone.services.tools.credentials`), which writes these files.
"""

from __future__ import annotations

from pathlib import Path


class CredentialsError(ValueError):
    """A value, file or folder this command cannot use; the message is one line naming it."""


def check_private(path: Path) -> None:
    """Refuse a secret file that other users can read, as ssh does with a private key."""
    mode = path.stat().st_mode & 0o777
    if mode & 0o077:
        raise CredentialsError(
            f"{path} holds secrets but other users may read it (mode {mode:04o}): chmod 600 {path}"
        )


def read_passwords(path: Path) -> dict[str, str]:
    """The ``user:password`` lines of a password file (the format zenoh's ``dictionary_file``
    reads), checked: mode 0600, one user per line, no empty user or password."""
    check_private(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CredentialsError(f"cannot read the password file {path}: {exc}") from None
    passwords: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = (part.strip() for part in line.partition(":"))
        if not sep or not user or not password:
            raise CredentialsError(f"{path}:{number}: expected user:password, got {line!r}")
        if user in passwords:
            raise CredentialsError(f"{path}:{number}: user {user!r} appears twice")
        passwords[user] = password
    return passwords
