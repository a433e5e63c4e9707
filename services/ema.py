"""The handout's EMA altitude filter: an exponential moving average of the raw range.

    ẑ_k = α · z_k + (1 − α) · ẑ_{k−1}

It has no model and no uncertainty: it publishes a 1-D ``state_t`` whose covariance is 0,
which analytics reads as "no σ to check coverage against".
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Self

import numpy as np

from pidrone.interfaces import Node
from pidrone.services.estimator_base import AltitudeEstimator, EstimatorService

ESTIMATOR_NAME = "ema"
DEFAULT_ALPHA = 0.2


@dataclass(frozen=True)
class EmaConfig:
    alpha: float = DEFAULT_ALPHA  # weight of the newest reading, in (0, 1]

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Self:
        return cls(alpha=args.alpha)


class Ema(AltitudeEstimator):
    def __init__(self, alpha: float = DEFAULT_ALPHA) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"EMA alpha must be in (0, 1], got {alpha}")
        self.alpha = alpha
        self.reset()

    def reset(self) -> None:
        self.z: float | None = None
        self._utime: int | None = None

    @property
    def initialized(self) -> bool:
        return self.z is not None

    @property
    def last_utime(self) -> int | None:
        return self._utime

    def on_range(self, utime: int, z: float) -> bool:
        self.z = z if self.z is None else self.alpha * z + (1.0 - self.alpha) * self.z
        self._utime = utime
        return True

    def on_imu(self, utime: int, accel_z: float) -> bool:
        return False

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([self.z if self.z is not None else 0.0]), np.zeros((1, 1))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--alpha",
        type=float,
        default=DEFAULT_ALPHA,
        help=f"weight of the newest reading, in (0, 1] (default {DEFAULT_ALPHA})",
    )


def build(node: Node, config: EmaConfig) -> EstimatorService:
    return EstimatorService(node, ESTIMATOR_NAME, Ema(alpha=config.alpha), use_imu=False)
