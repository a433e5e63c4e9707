"""Run a student's ``UKFStateEstimator2D`` (from their repo's file) as a service.

The class is built exactly as the handout's ``state_estimator.py`` did, on a Node instead of
rospy: ``UKFStateEstimator2D(node, loop_hz, ir_throttled, imu_throttled)``, then ``start_loop()``.

* An exception in one of its callbacks is logged by the Node with the line it came from, and the
  filter (and every other service) keeps running.
* An unfinished TODO (the stencil raises ``NotImplementedError`` at each) stops it politely: one
  line saying which TODO, where, and exit code 3, which the launcher does not restart.
* An exception in ``start_loop`` ends the process with a one-line report (exit code 1).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Protocol, Self

from pidrone.interfaces import Node
from pidrone.interfaces.keys import STUDENT_ESTIMATOR
from pidrone.services.innovations import InnovationPublisher, UpdateWatcher
from pidrone.services.ukf2d import add_throttle_arguments, apply_throttles

DEFAULT_STUDENT_FILE = Path("state_estimators/student_state_estimator_ukf_2d.py")
CLASS_NAME = "UKFStateEstimator2D"
EXIT_UNFINISHED = 3
DEFAULT_LOOP_HZ = 30.0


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


def load_student_module(path: Path) -> ModuleType:
    """Import the student's file as a module (its folder goes on sys.path for its imports)."""
    path = path.resolve()
    if not path.is_file():
        raise FileNotFoundError(f"student file not found: {path}")
    spec = importlib.util.spec_from_file_location(DEFAULT_STUDENT_FILE.stem, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    spec.loader.exec_module(module)
    if not hasattr(module, CLASS_NAME):
        raise ImportError(f"{path} defines no class {CLASS_NAME}")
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
        help=f"the student's estimator file (default {DEFAULT_STUDENT_FILE})",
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


def build(node: Node, config: StudentConfig) -> StudentService:
    apply_throttles(node, config.ir_throttled, config.imu_throttled)
    node.fatal_exceptions = (NotImplementedError,)
    module = load_student_module(config.path)
    cls = getattr(module, CLASS_NAME)
    name = str(getattr(module, "ESTIMATOR_NAME", STUDENT_ESTIMATOR))
    watcher = UpdateWatcher(node, InnovationPublisher(node, name).publish)  # hears readings first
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
    if ukf is not None and callable(getattr(ukf, "update", None)):
        watcher.watch(ukf)
    else:
        node.log.info("no self.ukf with an update(): innovations are not published")
    return StudentService(node, estimator)
