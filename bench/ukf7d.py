"""The 7-D UKF: what a step costs against ukf2d's, and how honest its σ is on the planar flights.

**Cost.** A 60 s ``square`` flight (seed 0) is decoded beforehand into each filter's readings
(its inputs as the services hand them over), then fed to a bare ``Ukf7d`` and a bare ``Ukf2d``
in time order, every call timed on its own (``perf_counter_ns``; the median of each kind, best
of the repeats, so a moment another process held the core does not count). A predict is an IMU
step; an update is a sensor's step less a predict (each update predicts to its reading first).
**Baseline:** ukf2d's predict and its range step on the same flight's range and IMU readings.
Beside them, both services replayed over the whole log as ``pidrone replay`` does
(``replay_events``, CPU time of this thread, best of the repeats).

**Consistency.** Each planar profile, 30 s, seeds 0 to ``--seeds`` - 1, replayed through the
ukf7d service and scored by ``services/analytics7d.py`` (the summary of ``pidrone replay
--estimators ukf7d``): RMSE per state (root mean square over the seeds), the mean share inside
±1σ per state, the NEES's mean and share inside χ²(7)'s 95 % band. Two set-ups: the default
(the original assignment's model: the yaw held between poses, the flow taken as of its stamp)
and ``--yaw-from-gyro --flow-latency 0.05`` (the gyro turns the yaw; the flow's 50 ms taken
back along the acceleration).

    .venv/bin/python bench/ukf7d.py [--repeats 3] [--seeds 3]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from benchlib import Figure

from pidrone.interfaces import Keys, ReplayNode, camera_pose_t, decode, flow_t, imu_t, range_t
from pidrone.interfaces.eventlog import Event
from pidrone.services import analytics7d
from pidrone.services.estimator_base import EstimatorService
from pidrone.services.planar import PLANAR_PROFILES
from pidrone.services.simulator import SimConfig
from pidrone.services.tools.scenario import EstimatorConfigs, replay_events, simulated_events
from pidrone.services.ukf2d import Ukf2d
from pidrone.services.ukf7d import Ukf7d, Ukf7dConfig, Ukf7dInputs

DRONE = "benchukf7d"
COST_PROFILE, COST_S = "square", 60.0
CONSISTENCY_S = 30.0
SETUPS = {
    "default": Ukf7dConfig(),
    "gyro + flow latency": Ukf7dConfig(yaw_from_gyro=True, flow_latency=0.05),
}
STATES = ("x", "y", "z", "x_dot", "y_dot", "z_dot", "yaw")
Step = tuple[str, int, Any]  # (kind, header utime, reading)


def readings(events: list[Event]) -> list[Step]:
    """The flight's inputs as ukf7d's service reads them (its own checks: quality 0 and invalid
    poses left out), in time order."""
    node = ReplayNode([], drone=DRONE)
    read = Ukf7dInputs(EstimatorService(node, "bench", Ukf7d()), Ukf7d())
    keys = Keys(DRONE)
    kinds: dict[str, tuple[str, type, Callable[[Any], Any]]] = {
        keys.imu: ("imu", imu_t, read.imu),
        keys.range: ("range", range_t, read.range),
        keys.flow: ("flow", flow_t, read.flow),
        keys.camera_pose: ("pose", camera_pose_t, read.pose),
    }
    out = []
    for _, key, payload in events:
        if key in kinds:
            kind, msg_type, check = kinds[key]
            msg = decode(payload, msg_type)
            value = check(msg)
            if value is not None:
                out.append((kind, int(msg.header.utime), value))
    return out


def _timed(steps: list[Step], fold_in: dict[str, Callable[[int, Any], bool]]) -> dict[str, float]:
    """The median µs of each kind of step, over one pass of ``steps``."""
    times: dict[str, list[int]] = {kind: [] for kind in fold_in}
    clock = time.perf_counter_ns
    for kind, utime, value in steps:
        step = fold_in.get(kind)
        if step is None:
            continue
        t0 = clock()
        step(utime, value)
        times[kind].append(clock() - t0)
    return {kind: statistics.median(ns) / 1e3 for kind, ns in times.items() if ns}


def _replay_seconds(events: list[Event], estimator: str) -> float:
    """CPU seconds of this thread for ``estimator`` alone replayed over ``events``."""
    t0 = time.thread_time()
    replay_events(events, [estimator], EstimatorConfigs())
    return time.thread_time() - t0


@dataclass
class Result:
    cost_7d: dict[str, float]  # µs: imu (= a predict), range, flow, pose steps
    cost_2d: dict[str, float]  # µs: imu, range
    steps_7d: int
    steps_2d: int
    replay_7d_s: float
    replay_2d_s: float
    consistency: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    seeds: int = 0

    @property
    def figures(self) -> list[Figure]:
        predict_7d, predict_2d = self.cost_7d["imu"], self.cost_2d["imu"]
        update_2d = self.cost_2d["range"] - predict_2d
        out = [
            Figure(
                "ukf7d predict (an IMU step)",
                predict_7d,
                predict_2d,
                "µs",
                "ukf2d predict",
                "15 sigma points of 7 against 5 of 2",
            )
        ]
        for kind, what in (("range", "range"), ("flow", "optical flow"), ("pose", "camera pose")):
            out.append(
                Figure(
                    f"ukf7d {what} update",
                    self.cost_7d[kind] - predict_7d,
                    update_2d,
                    "µs",
                    "ukf2d range update",
                    f"a step with its predict {self.cost_7d[kind]:.0f} µs",
                )
            )
        out.append(
            Figure(
                f"replay {COST_S:g} s {COST_PROFILE}, ukf7d",
                self.replay_7d_s,
                self.replay_2d_s,
                "s CPU",
                "ukf2d on the same log",
                f"{self.steps_7d} inputs against ukf2d's {self.steps_2d}; "
                f"{COST_S / self.replay_7d_s:.0f}x real time",
            )
        )
        return out

    def lines(self) -> list[str]:
        out = [
            f"## ukf7d: a step against ukf2d's ({COST_S:g} s {COST_PROFILE}, medians in µs)",
            "  ukf7d  " + "  ".join(f"{k} {v:.0f}" for k, v in self.cost_7d.items()),
            "  ukf2d  " + "  ".join(f"{k} {v:.0f}" for k, v in self.cost_2d.items()),
            *(f"  {f.line()}" for f in self.figures),
            f"## ukf7d: consistency, {CONSISTENCY_S:g} s a flight, seeds 0-{self.seeds - 1}",
            "  RMSE: x, y, z mm; ẋ, ẏ, ż mm/s; ψ mrad. inside ±1σ: %. NEES: mean; % in "
            "[1.69, 16.01]",
        ]
        for setup, rows in self.consistency.items():
            out.append(f"  {setup}:")
            for profile, row in rows.items():
                rmse = " ".join(f"{row['rmse'][s] * 1e3:5.1f}" for s in STATES)
                cover = " ".join(f"{row['coverage'][s] * 100:3.0f}" for s in STATES)
                out.append(
                    f"    {profile:13s} RMSE {rmse} | ±1σ {cover} | "
                    f"NEES {row['nees']:6.2f} {row['inside'] * 100:5.1f} %"
                )
        return out


def consistency(profile: str, config: Ukf7dConfig, seeds: int) -> dict[str, Any]:
    rows = []
    for seed in range(seeds):
        events = simulated_events(SimConfig(profile, CONSISTENCY_S, seed=seed), DRONE)
        node, _ = replay_events(events, ["ukf7d"], EstimatorConfigs(ukf7d=config))
        rows.append(analytics7d.replay_summary(events, node.outputs)["states_7d"]["ukf7d"])
    return {
        "rmse": {s: float(np.sqrt(np.mean([r["rmse"][s] ** 2 for r in rows]))) for s in STATES},
        "coverage": {s: float(np.mean([r["coverage_1sigma"][s] for r in rows])) for s in STATES},
        "nees": float(np.mean([r["nees"]["mean"] for r in rows])),
        "inside": float(np.mean([r["nees"]["inside_band"] for r in rows])),
    }


def run(repeats: int = 3, seeds: int = 3) -> Result:
    logging.disable(logging.WARNING)  # a replay's start-over lines are not this bench's business
    try:
        events = simulated_events(SimConfig(COST_PROFILE, COST_S, seed=0), DRONE)
        steps = readings(events)
        steps_2d: list[Step] = [
            (kind, utime, float(value.accel[2]) if kind == "imu" else value.range)
            for kind, utime, value in steps
            if kind in ("imu", "range")
        ]
        best_7d: dict[str, float] = {}
        best_2d: dict[str, float] = {}
        replay_7d = replay_2d = float("inf")
        for _ in range(repeats):
            f7 = Ukf7d()
            fold_7d = {"imu": f7.on_imu, "range": f7.on_range, "flow": f7.on_flow}
            fold_7d["pose"] = f7.on_pose
            for kind, us in _timed(steps, fold_7d).items():
                best_7d[kind] = min(best_7d.get(kind, us), us)
            f2 = Ukf2d(innovations=False)
            for kind, us in _timed(steps_2d, {"imu": f2.on_imu, "range": f2.on_range}).items():
                best_2d[kind] = min(best_2d.get(kind, us), us)
            replay_7d = min(replay_7d, _replay_seconds(events, "ukf7d"))
            replay_2d = min(replay_2d, _replay_seconds(events, "ukf2d"))
        result = Result(
            best_7d, best_2d, len(steps), len(steps_2d), replay_7d, replay_2d, seeds=seeds
        )
        for setup, config in SETUPS.items():
            result.consistency[setup] = {
                profile: consistency(profile, config, seeds) for profile in PLANAR_PROFILES
            }
        return result
    finally:
        logging.disable(logging.NOTSET)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=3, help="timing passes (best of)")
    parser.add_argument("--seeds", type=int, default=3, help="flights per profile and set-up")
    args = parser.parse_args()
    print("\n".join(run(args.repeats, args.seeds).lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
