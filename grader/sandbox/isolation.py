"""Which isolation a sandboxed run gets, and what its file system shows.

Choosing a mode (bubblewrap, unshare, plain: see :mod:`pidrone.grader.sandbox.run`), probing that
it works here, and the bwrap mount plan: the paths the child needs bound back, the folders
covered with an empty tmpfs, the run's own uid when the grader is root, its environment.
"""

from __future__ import annotations

import os
import secrets
import shutil
import stat
import subprocess
import sys
from collections.abc import Iterable
from functools import cache
from pathlib import Path

ISOLATION_ENV = "PIDRONE_SANDBOX"


ISOLATION_MODES = ("bwrap", "unshare", "plain")


_TMPFS_BYTES = 4 << 20


class SandboxError(RuntimeError):
    """The sandbox itself could not be set up (never a verdict on the submission): grading
    without confinement must not happen silently."""


def _run_probe(cmd: list[str]) -> tuple[bool, str]:
    """Whether ``cmd`` succeeds, and what it printed on stderr when it did not."""
    try:
        done = subprocess.run(
            cmd, stdin=subprocess.DEVNULL, capture_output=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return False, str(exc)
    return done.returncode == 0, "" if done.returncode == 0 else done.stderr.decode(
        errors="replace"
    )


def _works(cmd: list[str]) -> bool:
    return _run_probe(cmd)[0]


@cache
def bwrap_prefix() -> tuple[str, ...] | None:
    """bwrap's namespace options, or None where bubblewrap is missing or cannot run."""
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        return None
    prefix = _bwrap_options(bwrap)
    return prefix if bwrap_probe(prefix)[0] else None


def _bwrap_options(bwrap: str) -> tuple[str, ...]:
    return (
        bwrap,
        "--die-with-parent",
        "--new-session",
        "--unshare-pid",
        "--unshare-net",
        "--unshare-ipc",
        "--unshare-uts",
        "--unshare-cgroup-try",
    )


@cache
def bwrap_probe(prefix: tuple[str, ...]) -> tuple[bool, str]:
    probe = [*prefix, "--ro-bind", "/", "/", "--dev", "/dev", "--proc", "/proc"]
    probe += ["--size", str(_TMPFS_BYTES), "--tmpfs", "/tmp", "true"]
    return _run_probe(probe)


# Ubuntu 24.04 (and so GitHub's ubuntu-latest runners) restricts unprivileged user namespaces
# with AppArmor; bubblewrap then fails with "setting up uid map: Permission denied".
USERNS_SYSCTL = "kernel.apparmor_restrict_unprivileged_userns"


_USERNS_REFUSED = ("uid map", "Permission denied", "Operation not permitted", "No permissions")


def bwrap_trouble() -> str:
    """Why bubblewrap, though installed, cannot run here, with what to do; '' when it runs
    or is not installed at all."""
    bwrap = shutil.which("bwrap")
    if bwrap is None or bwrap_prefix() is not None:
        return ""
    _, stderr = bwrap_probe(_bwrap_options(bwrap))
    said = next((line.strip() for line in stderr.splitlines() if line.strip()), "no message")
    if any(words in stderr for words in _USERNS_REFUSED):
        return (
            f"bubblewrap is installed but may not create user namespaces here ({said}); on "
            f"Ubuntu 24.04 AppArmor restricts them: run `sudo sysctl -w {USERNS_SYSCTL}=0` "
            "(the template's workflow does), or grade as root"
        )
    return f"bubblewrap is installed but does not run here ({said})"


@cache
def unshare_prefix() -> tuple[str, ...] | None:
    """unshare's options, or None where namespaces are not available to us."""
    unshare = shutil.which("unshare")
    if unshare is None:
        return None
    options = ("--net", "--pid", "--fork", "--kill-child", "--mount-proc", "--ipc", "--uts")
    candidates: list[tuple[str, ...]] = [(unshare, *options)] if os.geteuid() == 0 else []
    candidates.append((unshare, "--map-root-user", *options))
    for prefix in candidates:
        if _works([*prefix, "--", "true"]):
            return prefix
    return None


@cache
def _fallback_is_safe(mode: str) -> bool:
    """Whether ``unshare`` or ``plain`` can keep a submission in without bubblewrap.

    Without a private mount tree, what stops writes outside the scratch folder is either a
    uid switch (root, with an interpreter others may read) or Landlock; ``plain`` has no pid
    namespace either, so its Landlock must also scope signals (ABI 6), or ``kill(-1, 9)``
    would reach every process of the uid. Where neither holds the mode is not offered.
    """
    from pidrone.grader.sandbox import confine as sandbox_confine

    if sandbox_uid(needed_paths(), []) is not None:
        return True
    return sandbox_confine.landlock_abi() >= (6 if mode == "plain" else 1)


def available_isolation() -> list[str]:
    """The modes this machine supports safely, strongest first (may be empty)."""
    modes = ["bwrap"] if bwrap_prefix() else []
    if unshare_prefix() and _fallback_is_safe("unshare"):
        modes.append("unshare")
    if _fallback_is_safe("plain"):
        modes.append("plain")
    return modes


def choose_isolation(requested: str | None = None) -> str:
    """Resolve ``requested`` (or ``$PIDRONE_SANDBOX``, or ``auto``) to an available mode.

    Asking for a mode the machine cannot give raises SandboxError rather than quietly using a
    weaker one: a test or a grading run that asked for bubblewrap must not run without it.
    """
    wanted = (requested or os.environ.get(ISOLATION_ENV) or "auto").strip().lower()
    available = available_isolation()
    trouble = bwrap_trouble()
    if wanted == "auto":
        if not available:
            raise SandboxError(
                f"no safe isolation here: {trouble}"
                if trouble
                else "no safe isolation here: install bubblewrap, or use a kernel with Landlock"
            )
        return available[0]
    if wanted not in ISOLATION_MODES:
        raise SandboxError(f"unknown isolation {wanted!r}: use auto or one of {ISOLATION_MODES}")
    if wanted not in available:
        why = f"; {trouble}" if trouble and wanted == "bwrap" else ""
        raise SandboxError(f"isolation {wanted!r} is not available here (have: {available}){why}")
    return wanted


def grader_dir() -> Path:
    return Path(__file__).resolve().parent.parent  # the grader package, not its sandbox/


def _project_root() -> Path | None:
    """The source checkout this package runs from, if it is one (editable install)."""
    root = grader_dir().parent
    markers = ("pyproject.toml", ".git", "solutions")
    return root if any((root / marker).exists() for marker in markers) else None


def needed_paths() -> list[Path]:
    """Paths the child reads: interpreter, virtualenv, the pidrone packages it imports."""
    import pidrone.interfaces
    import pidrone.services
    from pidrone.grader.sandbox.confine import CHILD_FILES

    paths = {Path(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix, sys.base_exec_prefix)}
    paths.add(Path(sys.executable).resolve().parent)
    paths |= {Path(p) for p in (*pidrone.interfaces.__path__, *pidrone.services.__path__)}
    paths |= {grader_dir() / name for name in CHILD_FILES}
    resolved = {p.resolve() for p in paths} | {p.absolute() for p in paths}
    return sorted(p for p in resolved if p.exists())


def hidden_paths(submission_dir: Path | None, extra: Iterable[Path]) -> list[Path]:
    """Directories covered with an empty tmpfs in bwrap mode (the submission's own folder
    too, when the sandbox is made for one submission)."""
    hidden = {grader_dir(), Path("/tmp"), Path("/run"), Path("/var/tmp")}
    if submission_dir is not None:
        hidden.add(submission_dir.resolve())
    root = _project_root()
    if root is not None:
        hidden.add(root)
    try:
        home = Path.home().resolve()
    except (RuntimeError, KeyError, OSError):  # no HOME and no passwd entry
        home = Path("/")
    if home != Path("/"):
        hidden.add(home)
    hidden |= {Path(p).resolve() for p in extra}
    system = {
        Path(p) for p in ("/", "/usr", "/etc", "/lib", "/lib64", "/bin", "/sbin", "/proc", "/dev")
    }
    return sorted(p for p in hidden if p.is_dir() and not p.is_symlink() and p not in system)


def within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _others_can_use(path: Path, hidden: list[Path]) -> bool:
    """Whether an unprivileged uid could reach and read ``path`` (dirs need r-x, files r).

    In bwrap mode the ancestors that lie under a tmpfs cover are made by bwrap (mode 0755),
    so only the ones outside the covers count.
    """
    try:
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode):
            if mode & 0o005 != 0o005:
                return False
        elif not mode & stat.S_IROTH:
            return False
        for parent in path.parents:
            if any(within(parent, cover) for cover in hidden):
                continue
            if not parent.stat().st_mode & stat.S_IXOTH:
                return False
    except OSError:
        return False
    return True


def sandbox_uid(needed: list[Path], hidden: list[Path]) -> int | None:
    """A fresh uid for this run, when we are root and that uid can still run Python."""
    if os.geteuid() != 0:
        return None
    if not all(_others_can_use(path, hidden) for path in needed):
        return None
    return 1_000_000_000 + secrets.randbelow(1_000_000_000)


def _deepest(folders: Iterable[Path]) -> Path | None:
    return max(folders, key=lambda folder: len(folder.parts), default=None)


def bwrap_mounts(needed: list[Path], hidden: list[Path], scratch: Path) -> list[str]:
    """Mount options, shallowest path first (a cover before what is bound back inside it).

    A needed path is visible when no cover lies over it, or when a path bound back lies
    between it and the deepest cover over it; otherwise it is bound back itself. (In a wheel
    install the grader's folder, a cover, sits inside the virtualenv, a needed path that is
    visible as it is: the child's own files inside that cover must still be bound back.)
    bwrap would create the folders leading to a bind inside a cover with mode 0700, which a
    run with its own uid could not cross; they are made 0755 first.
    """
    ops: list[tuple[int, int, tuple[str, ...]]] = []
    for path in hidden:
        ops.append((len(path.parts), 0, ("--size", str(_TMPFS_BYTES), "--tmpfs", str(path))))
    bound: list[Path] = []
    binds = [(path, "--ro-bind") for path in sorted(needed, key=lambda p: len(p.parts))]
    for path, how in [*binds, (scratch, "--bind")]:
        cover = _deepest(c for c in hidden if within(path, c))
        if how == "--ro-bind":
            if cover is None:
                continue  # visible through the read-only root as it is
            if any(within(path, b) and within(b, cover) for b in bound):
                continue  # bound back already with a folder around it
        if cover is not None:
            for folder in path.parents:
                if folder != cover and within(folder, cover):
                    ops.append((len(folder.parts), 1, ("--perms", "0755", "--dir", str(folder))))
        ops.append((len(path.parts), 2, (how, str(path), str(path))))
        bound.append(path)
    mounts = ["--ro-bind", "/", "/", "--dev", "/dev", "--proc", "/proc"]
    for _, _, args in sorted(set(ops)):
        mounts += args
    return mounts


def child_env(scratch: Path) -> dict[str, str]:
    """The whole environment of the child: nothing of the grader's leaks in."""
    return {
        "PATH": "/usr/bin:/bin",
        "HOME": str(scratch),
        "TMPDIR": str(scratch),
        "LANG": "C.UTF-8",
        "LC_ALL": "C.UTF-8",
        "MPLBACKEND": "Agg",
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        "NUMEXPR_NUM_THREADS": "1",
    }
