"""Kernel-level confinement that the sandboxed child applies to itself before it imports a
submission.

Runs inside the child (see :mod:`pidrone.grader.sandbox.child`), never in the grader. Every layer is
applied by the process to itself, in an order where each one is still permitted, and none of
them can be undone by the code that runs afterwards:

1. resource limits, soft and hard (lowering a hard limit is irreversible without
   ``CAP_SYS_RESOURCE``, which step 3 removes);
2. optionally a switch to an unprivileged, run-specific uid, so the kernel counts
   ``RLIMIT_NPROC`` for exactly this run and ordinary file permissions apply;
3. all capabilities dropped (bounding, ambient, effective, permitted, inheritable) and
   ``no_new_privs`` set, so no later ``execve`` can gain privileges back;
4. a seccomp filter that refuses ``socket(2)`` and, where ``RLIMIT_NPROC`` cannot count
   (a root uid is exempt from it), the creation of processes (threads are allowed);
5. Landlock, where the kernel has it: read access only to the interpreter, its libraries and
   the pidrone packages the child needs; write access only to the scratch folder; no
   ``execve`` at all; no TCP; no signals to (or ptrace of) processes outside the sandbox.

Only Linux is supported; seccomp only on x86_64 and aarch64 (elsewhere it is skipped: the
network namespace and Landlock still stop TCP, and the grader's process watchdog is then the
only cap on process creation for a root uid).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import platform
import resource
import stat
import struct
from collections.abc import Iterable
from pathlib import Path

# Files of this package the sandboxed child may import: bwrap binds these (and nothing else of
# grader/) into the sandbox and Landlock lets it read only these. A task that needs another
# child-side module (one with no reference answers in it) adds that file here. Kept here, not in
# child.py, so that the grader reads it without importing the child's tasks (numpy, FilterPy).
# Paths relative to the grader package: the only files of the grader the child may read.
CHILD_FILES = (
    "__init__.py",
    "sandbox/__init__.py",
    "sandbox/child.py",
    "sandbox/confine.py",
    "sandbox/handout.py",
    "sandbox/harness.py",
    "sandbox/harness7d.py",
    "sandbox/traces.py",
    "sandbox/tracebacks.py",
    "sandbox/zygote_child.py",
)

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long
_libc.prctl.restype = ctypes.c_int
_libc.prctl.argtypes = [
    ctypes.c_int,
    ctypes.c_ulong,
    ctypes.c_ulong,
    ctypes.c_ulong,
    ctypes.c_ulong,
]

PR_SET_DUMPABLE = 4
PR_SET_SECCOMP = 22
PR_CAPBSET_DROP = 24
PR_SET_NO_NEW_PRIVS = 38
PR_CAP_AMBIENT = 47
PR_CAP_AMBIENT_CLEAR_ALL = 4


def _check(result: int) -> int:
    """Turn a libc ``-1`` into an ``OSError`` carrying errno, as the os module does."""
    if result < 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    return result


def prctl(option: int, arg2: int = 0, arg3: int = 0) -> int:
    return _check(_libc.prctl(option, arg2, arg3, 0, 0))


# -- 1. resource limits -------------------------------------------------------------------
def set_limits(
    cpu_s: float,
    memory_mb: int,
    file_mb: int,
    open_files: int,
    max_procs: int | None,
) -> None:
    """Set soft and hard limits together, so the submission cannot raise them again.

    The CPU limit counts from the process's start, so the CPU already used (our imports) is
    added: the submission gets ``cpu_s`` of its own. The hard limit is one second above the
    soft one: the soft limit sends ``SIGXCPU`` (deadly unless handled), the hard one
    ``SIGKILL`` for a submission that ignores it.
    ``max_procs`` is None where ``RLIMIT_NPROC`` would count processes that are not this
    run's (a shared uid), and is then left alone.
    """
    used = resource.getrusage(resource.RUSAGE_SELF)
    cpu = max(1, int(-(-(cpu_s + used.ru_utime + used.ru_stime) // 1)))
    limits: list[tuple[int, tuple[int, int]]] = [
        (resource.RLIMIT_CPU, (cpu, cpu + 1)),
        (resource.RLIMIT_AS, (memory_mb << 20, memory_mb << 20)),
        (resource.RLIMIT_FSIZE, (file_mb << 20, file_mb << 20)),
        (resource.RLIMIT_CORE, (0, 0)),
        (resource.RLIMIT_NOFILE, (open_files, open_files)),
    ]
    if max_procs is not None:
        limits.append((resource.RLIMIT_NPROC, (max_procs, max_procs)))
    for which, (soft, hard) in limits:
        _old_soft, old_hard = resource.getrlimit(which)
        if old_hard != resource.RLIM_INFINITY:
            hard = min(hard, old_hard)
            soft = min(soft, hard)
        resource.setrlimit(which, (soft, hard))


# -- 2. uid -------------------------------------------------------------------------------
def drop_uid(uid: int) -> None:
    """Become ``uid`` for real, effective and saved ids (groups too): no way back to root."""
    os.setgroups([])
    os.setresgid(uid, uid, uid)
    os.setresuid(uid, uid, uid)


# -- 3. capabilities ----------------------------------------------------------------------
class _CapHeader(ctypes.Structure):
    _fields_ = (("version", ctypes.c_uint32), ("pid", ctypes.c_int))


class _CapData(ctypes.Structure):
    _fields_ = (
        ("effective", ctypes.c_uint32),
        ("permitted", ctypes.c_uint32),
        ("inheritable", ctypes.c_uint32),
    )


def drop_capabilities() -> None:
    """Empty every capability set and set ``no_new_privs``.

    A root uid without capabilities can no longer raise hard limits, mount, load modules,
    reboot, change the clock or bypass file permissions. The bounding set needs
    ``CAP_SETPCAP`` to shrink; where that is missing it is already as small as it gets for us
    and no_new_privs keeps ``execve`` from using it.
    """
    try:
        last_cap = int(Path("/proc/sys/kernel/cap_last_cap").read_text())
    except (OSError, ValueError):
        last_cap = 63
    for cap in range(last_cap + 1):
        try:
            prctl(PR_CAPBSET_DROP, cap)
        except OSError:
            break
    with contextlib.suppress(OSError):
        prctl(PR_CAP_AMBIENT, PR_CAP_AMBIENT_CLEAR_ALL)
    header = _CapHeader(0x20080522, 0)  # _LINUX_CAPABILITY_VERSION_3: two data words
    data = (_CapData * 2)()
    _check(_libc.capset(ctypes.byref(header), data))
    prctl(PR_SET_NO_NEW_PRIVS, 1)


def make_undumpable() -> None:
    """Keep processes of the same uid from ptracing or reading the memory of this one."""
    prctl(PR_SET_DUMPABLE, 0)


# -- 4. seccomp: no sockets, optionally no new processes ----------------------------------
_AUDIT_ARCH = {"x86_64": 0xC000003E, "aarch64": 0xC00000B7}
# clone, clone3, and the calls that only create processes
_PROCESS_CALLS = {"x86_64": (56, 435, (57, 58)), "aarch64": (220, 435, ())}
# Always refused: socket, socketpair (EACCES, as a blocked socket says); io_uring, which can
# open sockets without socket(2); the keyrings, shared by every process of a uid; bpf,
# userfaultfd and perf_event_open, kernel surface no submission needs.
_DENIED_CALLS = {
    "x86_64": {
        **dict.fromkeys((41, 53), errno.EACCES),
        **dict.fromkeys((425, 426, 427, 248, 249, 250, 321, 323, 298), errno.EPERM),
    },
    "aarch64": {
        **dict.fromkeys((198, 199), errno.EACCES),
        **dict.fromkeys((425, 426, 427, 217, 218, 219, 280, 282, 241), errno.EPERM),
    },
}
_CLONE_THREAD = 0x00010000
_RET_ALLOW = 0x7FFF0000
_RET_ERRNO = 0x00050000
_LD_W_ABS, _JEQ_K, _JGE_K, _JSET_K, _RET_K = 0x20, 0x15, 0x35, 0x45, 0x06


def _insn(code: int, jt: int, jf: int, k: int) -> bytes:
    return struct.pack("=HBBI", code, jt, jf, k)


def seccomp_supported() -> bool:
    return platform.machine() in _AUDIT_ARCH


def install_seccomp(forbid_processes: bool) -> None:
    """Install a seccomp filter: sockets (and the few other calls in ``_DENIED_CALLS``)
    always fail; with ``forbid_processes``, so do fork, vfork and every non-thread clone.

    Sockets are refused at the kernel too because Python's socket module is only a
    convenience a submission can bypass (ctypes), and a path-named unix socket is reachable
    from any network namespace. Processes fail with ``EAGAIN``, the errno ``RLIMIT_NPROC``
    gives, so a submission sees the same ``BlockingIOError`` whichever of the two caps it.
    ``clone3`` answers ``ENOSYS`` (its flags live in memory a filter cannot read), which
    makes the C library fall back to ``clone`` for threads. System calls of a foreign ABI
    (x32, i386) are refused outright.
    """
    machine = platform.machine()
    arch = _AUDIT_ARCH[machine]
    clone, clone3, forks = _PROCESS_CALLS[machine]
    eagain, eperm = _RET_ERRNO | errno.EAGAIN, _RET_ERRNO | errno.EPERM
    prog = [_insn(_LD_W_ABS, 0, 0, 4), _insn(_JEQ_K, 1, 0, arch), _insn(_RET_K, 0, 0, eperm)]
    prog.append(_insn(_LD_W_ABS, 0, 0, 0))
    if machine == "x86_64":
        prog += [_insn(_JGE_K, 0, 1, 0x40000000), _insn(_RET_K, 0, 0, eperm)]
    for nr, err in _DENIED_CALLS[machine].items():
        prog += [_insn(_JEQ_K, 0, 1, nr), _insn(_RET_K, 0, 0, _RET_ERRNO | err)]
    if forbid_processes:
        for nr in forks:
            prog += [_insn(_JEQ_K, 0, 1, nr), _insn(_RET_K, 0, 0, eagain)]
        prog += [
            _insn(_JEQ_K, 0, 1, clone3),
            _insn(_RET_K, 0, 0, _RET_ERRNO | errno.ENOSYS),
            _insn(_JEQ_K, 0, 3, clone),
            _insn(_LD_W_ABS, 0, 0, 16),  # low word of args[0], the clone flags (little-endian)
            _insn(_JSET_K, 1, 0, _CLONE_THREAD),
            _insn(_RET_K, 0, 0, eagain),
        ]
    prog.append(_insn(_RET_K, 0, 0, _RET_ALLOW))
    code = b"".join(prog)
    buffer = ctypes.create_string_buffer(code, len(code))

    class _Prog(ctypes.Structure):
        _fields_ = (("len", ctypes.c_ushort), ("filter", ctypes.c_void_p))

    fprog = _Prog(len(prog), ctypes.addressof(buffer))
    prctl(PR_SET_NO_NEW_PRIVS, 1)
    _check(_libc.prctl(PR_SET_SECCOMP, 2, ctypes.addressof(fprog), 0, 0))


# -- 5. Landlock --------------------------------------------------------------------------
_SYS_CREATE_RULESET, _SYS_ADD_RULE, _SYS_RESTRICT_SELF = 444, 445, 446
_FS_EXECUTE = 1 << 0
_FS_WRITE_FILE = 1 << 1
_FS_READ_FILE = 1 << 2
_FS_READ_DIR = 1 << 3
_FS_MAKE_CHAR = 1 << 6
_FS_MAKE_BLOCK = 1 << 11
_FS_TRUNCATE = 1 << 14
_FS_IOCTL_DEV = 1 << 15
_FILE_RIGHTS = _FS_EXECUTE | _FS_WRITE_FILE | _FS_READ_FILE | _FS_TRUNCATE | _FS_IOCTL_DEV
_NET_TCP = 0b11  # bind and connect
_SCOPE_ALL = 0b11  # abstract unix sockets and signals

READ = _FS_READ_FILE | _FS_READ_DIR
DEVICE = _FS_READ_FILE | _FS_WRITE_FILE | _FS_TRUNCATE | _FS_IOCTL_DEV

# System locations the interpreter and the numeric libraries may read after confinement.
SYSTEM_READ = ("/usr", "/lib", "/lib64", "/lib32", "/libx32", "/bin", "/sbin", "/proc")
SYSTEM_READ_EXTRA = (
    "/sys/devices/system/cpu",
    "/etc/ld.so.cache",
    "/etc/ld.so.conf",
    "/etc/ld.so.conf.d",
    "/etc/localtime",
    "/etc/timezone",
    "/etc/passwd",
    "/etc/group",
    "/etc/nsswitch.conf",
    "/etc/mime.types",
    "/etc/os-release",
    "/etc/locale.alias",
)
DEVICES = ("/dev/null", "/dev/zero", "/dev/full", "/dev/random", "/dev/urandom")


def landlock_abi() -> int:
    """The kernel's Landlock ABI version, 0 where Landlock is missing or disabled."""
    result = _libc.syscall(ctypes.c_long(_SYS_CREATE_RULESET), None, ctypes.c_size_t(0), 1)
    return max(0, int(result))


class _RulesetAttr(ctypes.Structure):
    _fields_ = (
        ("handled_access_fs", ctypes.c_uint64),
        ("handled_access_net", ctypes.c_uint64),
        ("scoped", ctypes.c_uint64),
    )


class _PathBeneath(ctypes.Structure):
    _pack_ = 1
    _fields_ = (("allowed_access", ctypes.c_uint64), ("parent_fd", ctypes.c_int32))


def restrict_filesystem(
    abi: int,
    read: Iterable[str | Path],
    write: Iterable[str | Path],
) -> None:
    """Apply a Landlock domain: ``read`` may be read, ``write`` fully used, nothing else.

    Rights the kernel's ABI does not know are left out, so an older kernel still gets every
    restriction it can enforce. No rule ever grants ``EXECUTE``: the child is already running
    and a submission has no business starting programs. Paths that do not exist are skipped.
    """
    handled_fs = (1 << 13) - 1
    if abi >= 2:
        handled_fs |= 1 << 13  # REFER
    if abi >= 3:
        handled_fs |= _FS_TRUNCATE
    if abi >= 5:
        handled_fs |= _FS_IOCTL_DEV
    attr = _RulesetAttr(handled_fs, _NET_TCP if abi >= 4 else 0, _SCOPE_ALL if abi >= 6 else 0)
    size = 24 if abi >= 6 else 16 if abi >= 4 else 8
    ruleset = _check(
        _libc.syscall(
            ctypes.c_long(_SYS_CREATE_RULESET), ctypes.byref(attr), ctypes.c_size_t(size), 0
        )
    )
    writable = handled_fs & ~(_FS_EXECUTE | _FS_MAKE_CHAR | _FS_MAKE_BLOCK)
    try:
        rules = [(path, READ) for path in read] + [(path, writable) for path in write]
        rules += [(device, DEVICE) for device in DEVICES]
        for path, access in rules:
            try:
                fd = os.open(path, os.O_PATH | os.O_CLOEXEC)
            except OSError:
                continue
            try:
                if not stat.S_ISDIR(os.fstat(fd).st_mode):
                    access &= _FILE_RIGHTS
                rule = _PathBeneath(access & handled_fs, fd)
                _check(
                    _libc.syscall(
                        ctypes.c_long(_SYS_ADD_RULE),
                        ctypes.c_int(ruleset),
                        ctypes.c_int(1),  # LANDLOCK_RULE_PATH_BENEATH
                        ctypes.byref(rule),
                        ctypes.c_uint32(0),
                    )
                )
            finally:
                os.close(fd)
        prctl(PR_SET_NO_NEW_PRIVS, 1)
        _check(
            _libc.syscall(
                ctypes.c_long(_SYS_RESTRICT_SELF), ctypes.c_int(ruleset), ctypes.c_uint32(0)
            )
        )
    finally:
        os.close(ruleset)
