"""What the 7-D flights fly in place of the parts the other checks found wrong, so that the
whole-filter check judges the rest of the filter and each mistake costs its own check's points
only.

In the flights alone: a wrong transition or measurement function, or a pose update without
the yaw's residual, runs as the course's own model (:mod:`pidrone.services.ukf7d_model`, which
ships with the reference filters; the sandbox applies it at the FilterPy object's predict and
update, ``harness7d.stand_in``); a wrong R is the course's; a reading the filter must skip but
fuses (a flow of quality 0, an invalid camera pose) is withheld; an IMU acceleration taken as
it comes, in the world frame, is handed over in the level frame. The readings are changed here,
before the flights go to the sandbox.
"""

from __future__ import annotations

from dataclasses import dataclass

from pidrone.grader.checks.ukf7d import measurement_verdicts
from pidrone.grader.checks.ukf7d_filter import (
    INVALID_POSE,
    NOISE_SENSORS,
    QUALITY_0_FLOW,
    FilterRecord,
    control_mistake,
    noise_verdicts,
    plain_pose_residual,
)
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome
from pidrone.interfaces import Keys, camera_pose_t, codec, flow_t, frames, imu_t
from pidrone.services.ukf7d import Ukf7dConfig

# What each stand-in is called in the feedback, in the order it is said.
FUNCTION_WORDS = {
    "transition": "state transition function",
    "ir": "range measurement function",
    "flow": "optical flow measurement function",
    "pose": "camera pose measurement function",
    "residual": "yaw-aware residual and mean for the pose's update",
}
NOISE_WORDS = {"ir": "range", "flow": "optical flow", "pose": "camera pose"}
WITHHELD_WORDS = {"flow": "the flows of quality 0", "pose": "the invalid camera poses"}


def course_noise() -> dict[str, list[list[float]]]:
    """Each sensor's R as the reference ukf7d holds it: the simulator's noise."""
    noise = zip(("ir", "flow", "pose"), Ukf7dConfig().measurement_noise(), strict=True)
    return {sensor: matrix.tolist() for sensor, matrix in noise}


@dataclass(frozen=True)
class StandIns:
    """The parts of a filter its flights run as the course's: ``functions`` (keys of
    ``FUNCTION_WORDS``), ``noise`` (sensors whose R is replaced), ``withheld`` (``"flow"``: the
    flows of quality 0; ``"pose"``: the invalid poses) and ``level_imu``."""

    functions: tuple[str, ...] = ()
    noise: tuple[str, ...] = ()
    withheld: tuple[str, ...] = ()
    level_imu: bool = False

    def __bool__(self) -> bool:
        return bool(self.functions or self.noise or self.withheld or self.level_imu)

    @classmethod
    def of(cls, transition: CheckResult, measurement: Outcome, flight: Outcome) -> StandIns:
        """What the transition check, the measurement functions' outcome and the scripted
        flight's record found wrong (a part that could not be judged is left as it is)."""
        functions = {"transition"} if not transition.passed else set()
        if measurement.answered:
            functions |= {
                part for part, wrong in measurement_verdicts(measurement).items() if wrong
            }
        else:
            functions |= {"ir", "flow", "pose", "residual"}
        noise: list[str] = []
        withheld: list[str] = []
        level_imu = False
        if flight.answered and flight.result.get("calls"):
            record = FilterRecord.read(flight.result["calls"])
            noise = [  # an R fused but wrong (one never fused cannot be stood in for)
                sensor
                for sensor, wrong in noise_verdicts(record).items()
                if wrong and record.r_of(NOISE_SENSORS[sensor][1]) is not None
            ]
            withheld = [
                sensor
                for sensor, reading in (("flow", QUALITY_0_FLOW), ("pose", INVALID_POSE))
                if record.fused(reading)
            ]
            level_imu = control_mistake(record)[0] == "world"
            if plain_pose_residual(record):
                functions.add("residual")
        ordered = tuple(part for part in FUNCTION_WORDS if part in functions)
        return cls(ordered, tuple(noise), tuple(withheld), level_imu)

    def params(self) -> dict[str, object]:
        """What the sandbox's replay applies (``harness7d.stand_in``)."""
        course = course_noise()
        return {
            "functions": list(self.functions),
            "noise": {sensor: course[sensor] for sensor in self.noise},
        }

    def events(self, sensors: list[list], keys: Keys) -> list[list]:
        """The flight's sensor events (``[utime, key, payload hex]``) with the withheld readings
        left out and, with ``level_imu``, each IMU acceleration in the level frame."""
        out = []
        for utime, key, payload in sensors:
            if key == keys.flow and "flow" in self.withheld:
                if codec.decode(bytes.fromhex(payload), flow_t, key).quality == 0:
                    continue
            elif key == keys.camera_pose and "pose" in self.withheld:
                if not codec.decode(bytes.fromhex(payload), camera_pose_t, key).valid:
                    continue
            elif key == keys.imu and self.level_imu:
                msg = codec.decode(bytes.fromhex(payload), imu_t, key)
                msg.linear_acceleration = [float(a) for a in frames.level_acceleration(msg)]
                payload = codec.encode(msg).hex()
            out.append([utime, key, payload])
        return out

    def sentence(self) -> str:
        """The feedback's opening: what the flights ran as the course's, and why."""
        parts = []
        if self.functions:
            parts.append(_listed([FUNCTION_WORDS[f] for f in self.functions]))
        if self.noise:
            parts.append(f"R for the {_listed([NOISE_WORDS[s] for s in self.noise])}")
        said = f"the course's own {_listed(parts)} in place of yours" if parts else ""
        changes = [f"without {WITHHELD_WORDS[s]}" for s in self.withheld]
        if self.level_imu:
            changes.append("with each IMU acceleration handed over in the level frame")
        said = ", ".join(p for p in (said, _listed(changes)) if p)
        return (
            f"These flights judge the rest of your filter: they ran {said}, because the checks "
            "above found a mistake there (it costs that check's points, not these too)."
        )


def _listed(words: list[str]) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " and " + words[-1]
