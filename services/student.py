"""Run a student's ``UKFStateEstimator2D`` or ``UKFStateEstimator7D`` (from their repo's file)
as a service.

The class is built exactly as the handout's ``state_estimator.py`` did, on a Node instead of
rospy: ``UKFStateEstimator2D(node, loop_hz, ir_throttled, imu_throttled)``, then ``start_loop()``;
the 7-D part's ``UKFStateEstimator7D`` the same way. Which of the two a file holds is read from
its text (``assignment_of``), so that ``pidrone up`` knows it before anything runs.

* An exception in one of its callbacks is logged by the Node with the line it came from, and the
  filter (and every other service) keeps running.
* An unfinished TODO (the stencil raises ``NotImplementedError`` at each) stops it politely: one
  line saying which TODO, where, and exit code 3, which the launcher does not restart.
* An exception in ``start_loop`` ends the process with a one-line report (exit code 1).
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import NamedTuple, Protocol, Self

from pidrone.interfaces import Node
from pidrone.interfaces.keys import ESTIMATOR_7D, STUDENT_ESTIMATOR, STUDENT_ESTIMATOR_7D
from pidrone.services.innovations import InnovationPublisher, UpdateWatcher
from pidrone.services.ukf2d import add_throttle_arguments, apply_throttles

DEFAULT_STUDENT_FILE = Path("state_estimators/student_state_estimator_ukf_2d.py")
STUDENT_FILE_7D = Path("state_estimators/student_state_estimator_ukf_7d.py")
CLASS_NAME = "UKFStateEstimator2D"
CLASS_NAME_7D = "UKFStateEstimator7D"
EXIT_UNFINISHED = 3
DEFAULT_LOOP_HZ = 30.0


class Assignment(NamedTuple):
    """A part of the course: the class a student writes, the reference filter it stands for
    (``pidrone up --primary``), the name it publishes under unless its file sets
    ``ESTIMATOR_NAME``, and where the stencil puts it."""

    class_name: str
    primary: str
    estimator: str
    default_file: Path


ASSIGNMENTS = (
    Assignment(CLASS_NAME, "ukf2d", STUDENT_ESTIMATOR, DEFAULT_STUDENT_FILE),
    Assignment(CLASS_NAME_7D, ESTIMATOR_7D, STUDENT_ESTIMATOR_7D, STUDENT_FILE_7D),
)
CLASS_NAMES = tuple(a.class_name for a in ASSIGNMENTS)
_CLASS_LINE = re.compile(rf"^class\s+({'|'.join(CLASS_NAMES)})\b", re.MULTILINE)


def assignment_for(primary: str) -> Assignment:
    """The assignment whose reference filter is ``primary`` (``ukf2d`` or ``ukf7d``)."""
    return next(a for a in ASSIGNMENTS if a.primary == primary)


def assignment_of(path: Path) -> Assignment | None:
    """Which assignment the file at ``path`` holds, read from its text (its code is not run):
    the one whose class it defines; None when it defines neither (or cannot be read).
    ``ImportError`` when it defines both: one filter a file."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    defined = set(_CLASS_LINE.findall(text))
    return _one_assignment(path, [a for a in ASSIGNMENTS if a.class_name in defined])


def _one_assignment(path: Path, found: list[Assignment]) -> Assignment | None:
    if len(found) > 1:
        names = " and ".join(a.class_name for a in found)
        raise ImportError(f"{path} defines both {names}: keep one filter a file")
    return found[0] if found else None


def estimator_name_of(path: Path) -> str:
    """The name the student's filter in ``path`` publishes under (``state/<name>``), as far
    as its text tells: ukf7d_student for a 7-D filter, else ukf2d_student."""
    found = assignment_of(path)
    return found.estimator if found is not None else STUDENT_ESTIMATOR


@dataclass(frozen=True)
class StudentConfig:
    """Which file holds the student's filter, and the handout's flags it is built with."""

    path: Path = DEFAULT_STUDENT_FILE
    loop_hz: float = DEFAULT_LOOP_HZ
    ir_throttled: bool = False
    imu_throttled: bool = False

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(
            path=args.student,
            loop_hz=args.hz,
            ir_throttled=args.ir_throttled,
            imu_throttled=args.imu_throttled,
        )


def load_student_module(path: Path, class_names: tuple[str, ...] = (CLASS_NAME,)) -> ModuleType:
    """Import the student's file as a module (its folder goes on sys.path for its imports);
    ``ImportError`` when it defines none of ``class_names``."""
    path = path.resolve()
    if not path.is_file():
        raise FileNotFoundError(f"student file not found: {path}")
    spec = importlib.util.spec_from_file_location(DEFAULT_STUDENT_FILE.stem, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    spec.loader.exec_module(module)
    if not any(hasattr(module, name) for name in class_names):
        raise ImportError(f"{path} defines no class {' or '.join(class_names)}")
    return module


def where(exc: BaseException) -> str:
    """``file:line, in function: source`` of the innermost frame of ``exc``."""
    frame = traceback.extract_tb(exc.__traceback__)[-1]
    return f"{frame.filename}:{frame.lineno}, in {frame.name}: {frame.line}"


def unfinished(node: Node, exc: BaseException) -> SystemExit:
    node.log.error("your filter stops at an unfinished TODO: %s (%s)", exc, where(exc))
    node.log.error("fill it in and run again; the other TODOs of the handout follow the same way")
    return SystemExit(EXIT_UNFINISHED)


class StudentEstimator(Protocol):
    """What the runner calls of the handout's class (the rest it reaches through the node)."""

    def start_loop(self) -> object: ...


class StudentService:
    def __init__(self, node: Node, estimator: StudentEstimator) -> None:
        self.node = node
        self.estimator = estimator

    def run(self) -> None:
        try:
            self.estimator.start_loop()
        except NotImplementedError as exc:
            raise unfinished(self.node, exc) from None
        except Exception as exc:
            self.node.log.error(
                "start_loop raised %s: %s (%s)", type(exc).__name__, exc, where(exc)
            )
            raise SystemExit(1) from None
        if self.node.fatal_error is not None:
            raise unfinished(self.node, self.node.fatal_error)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_loop_rate_argument(parser)
    add_throttle_arguments(parser)
    parser.add_argument(
        "--student",
        type=Path,
        default=DEFAULT_STUDENT_FILE,
        metavar="PATH",
        help=f"the student's estimator file, a {CLASS_NAME} or a {CLASS_NAME_7D} (default "
        f"{DEFAULT_STUDENT_FILE})",
    )


def add_loop_rate_argument(parser: argparse.ArgumentParser) -> None:
    """The handout's -hz flag (also --hz, --loop-hz, --loop_hz): the student's loop rate."""
    parser.add_argument(
        "--hz",
        "-hz",
        "--loop-hz",
        "--loop_hz",
        dest="hz",
        type=float,
        default=DEFAULT_LOOP_HZ,
        metavar="HZ",
        help=f"loop rate of the student's filter (default {DEFAULT_LOOP_HZ:g})",
    )


def check_args(args: argparse.Namespace) -> None:
    """The file must be there before anything starts (its code runs only in ``build``)."""
    if not args.student.is_file():
        raise FileNotFoundError(
            f"student file not found: {args.student.resolve()} (run from your repository, or "
            "give its path: --student PATH)"
        )
    assignment_of(args.student)  # a file with both classes is refused here


def build(node: Node, config: StudentConfig) -> StudentService:
    apply_throttles(node, config.ir_throttled, config.imu_throttled)
    node.fatal_exceptions = (NotImplementedError,)
    module = load_student_module(config.path, CLASS_NAMES)
    found = [a for a in ASSIGNMENTS if hasattr(module, a.class_name)]
    assignment = _one_assignment(config.path, found)
    assert assignment is not None  # load_student_module made sure of one
    cls = getattr(module, assignment.class_name)
    name = str(getattr(module, "ESTIMATOR_NAME", assignment.estimator))
    # The watcher tells each update's reading by its value among the range readings: the 2-D
    # filter's updates are all ranges, the 7-D filter's are not (its flows and poses).
    watcher = None
    if assignment.class_name == CLASS_NAME:
        watcher = UpdateWatcher(node, InnovationPublisher(node, name).publish)  # hears first
    try:
        estimator = cls(
            node,
            loop_hz=config.loop_hz,
            ir_throttled=config.ir_throttled,
            imu_throttled=config.imu_throttled,
        )
    except NotImplementedError as exc:
        raise unfinished(node, exc) from None
    # each update's innovation of the student's self.ukf (the handout's name), unchanged code
    ukf = getattr(estimator, "ukf", None)
    if watcher is None:
        node.log.info("innovations are published for a 2-D filter only")
    elif ukf is not None and callable(getattr(ukf, "update", None)):
        watcher.watch(ukf)
    else:
        node.log.info("no self.ukf with an update(): innovations are not published")
    return StudentService(node, estimator)
