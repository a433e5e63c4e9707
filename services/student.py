"""Run a student's ``UKFStateEstimator2D`` (from their repo's file) as a service.

The class is built exactly as the handout's ``state_estimator.py`` did, on a Node instead of
rospy: ``UKFStateEstimator2D(node, loop_hz, ir_throttled, imu_throttled)``, then ``start_loop()``.
Exceptions in its callbacks are logged by the Node with the line they came from; an exception
in ``start_loop`` ends this process with the same one-line report (the launcher restarts it).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import traceback
from pathlib import Path
from types import ModuleType

from pidrone.interfaces import Node

DEFAULT_STUDENT_FILE = Path("state_estimators/student_state_estimator_ukf_2d.py")
CLASS_NAME = "UKFStateEstimator2D"


def load_student_module(path: Path) -> ModuleType:
    """Import the student's file as a module (its folder goes on sys.path for its imports)."""
    path = path.resolve()
    if not path.is_file():
        raise FileNotFoundError(f"student file not found: {path}")
    spec = importlib.util.spec_from_file_location("student_state_estimator_ukf_2d", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    spec.loader.exec_module(module)
    if not hasattr(module, CLASS_NAME):
        raise ImportError(f"{path} defines no class {CLASS_NAME}")
    return module


class StudentService:
    def __init__(self, node: Node, estimator: object) -> None:
        self.node = node
        self.estimator = estimator

    def run(self) -> None:
        try:
            self.estimator.start_loop()  # type: ignore[attr-defined]
        except Exception as exc:
            frame = traceback.extract_tb(exc.__traceback__)[-1]
            self.node.log.error(
                "student start_loop raised %s: %s (at %s:%s: %s)",
                type(exc).__name__,
                exc,
                frame.filename,
                frame.lineno,
                frame.line,
            )
            raise SystemExit(1) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--student",
        type=Path,
        default=DEFAULT_STUDENT_FILE,
        metavar="PATH",
        help=f"the student's estimator file (default {DEFAULT_STUDENT_FILE})",
    )
    parser.add_argument(
        "--hz",
        "-hz",
        "--loop-hz",
        "--loop_hz",
        dest="hz",
        type=float,
        default=30.0,
        help="loop rate of the student's filter (default 30)",
    )
    parser.add_argument("--ir-throttled", "--ir_throttled", action="store_true")
    parser.add_argument("--imu-throttled", "--imu_throttled", action="store_true")


def build(node: Node, args: argparse.Namespace) -> StudentService:
    module = load_student_module(args.student)
    cls = getattr(module, CLASS_NAME)
    estimator = cls(
        node, loop_hz=args.hz, ir_throttled=args.ir_throttled, imu_throttled=args.imu_throttled
    )
    return StudentService(node, estimator)
