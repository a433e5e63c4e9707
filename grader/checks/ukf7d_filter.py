"""The 7-D filter's initialization and its asynchronous inputs, judged on one short scripted
flight (:data:`SCRIPT`) that the sandbox replays into the unmodified class in virtual time
(the ``flight7d`` task): every predict and update it makes is recorded, in a callback or in its
own loop, so either form of the handout is judged by what it does.

The script: a camera pose heard before the first range (where x, y and ψ start), the first
range (the filter starts), then the four sensors in turn, with a flow of quality 0 and a pose
marked invalid (neither may be fused), a yaw that crosses ±π, and a range delivered late,
behind a newer one (no prediction may go back in time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pidrone.grader.checks.task_outcome import explain_failure
from pidrone.grader.checks.ukf7d import ASYNC, INITIALIZATION, empty
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome, Status
from pidrone.interfaces import camera_pose_t, flow_t, frames, imu_t, range_t
from pidrone.interfaces.states import YAW, X, Y, Z

CLOCK_TOLERANCE_S = 1e-3  # a prediction ends at the reading's time (or the loop's) within this
# The simulator's noise (course_docs/ukf7d.md; the stencil quotes it): R may be this many times
# off each variance and still count as set from it.
FLOW_VAR = 0.05**2
POSE_VAR = 0.03**2
R_FACTOR = 2.0
IR_VAR_RANGE = (1e-5, 1e-2)  # a range's variance in m² a measured one falls in


@dataclass(frozen=True)
class Reading:
    """One scripted message: its kind, its header time and when it arrives (later for a late
    one), and its values."""

    kind: str  # "range", "imu", "flow" or "pose"
    utime: int
    values: tuple[float, ...]
    arrives: int | None = None
    quality: int = 200  # a flow's
    valid: bool = True  # a pose's

    @property
    def fused(self) -> bool:
        """Whether the filter must update with it (once it has started). A late one may be
        fused over dt = 0 or dropped: either is right."""
        if self.arrives is not None:
            return False
        if self.kind == "flow":
            return self.quality > 0
        return (self.kind == "pose" and self.valid) or self.kind == "range"


T0 = 2_000_000
FIRST_POSE = (0.6, -0.4, 3.0)
FIRST_RANGE = 0.42
SCRIPT = (
    Reading("pose", T0, FIRST_POSE),
    Reading("range", T0 + 20_000, (FIRST_RANGE,)),
    Reading("imu", T0 + 40_000, (0.5, 0.2, 0.1, 3.0)),  # level acceleration, and the yaw
    Reading("flow", T0 + 60_000, (0.05, -0.02)),
    Reading("flow", T0 + 80_000, (2.0, 2.0), quality=0),
    Reading("pose", T0 + 100_000, (0.0, 0.0, 0.0), valid=False),
    Reading("imu", T0 + 120_000, (-0.3, 0.4, 0.0, 3.05)),
    Reading("pose", T0 + 140_000, (0.601, -0.399, -3.13)),  # ψ across ±π from 3.0
    Reading("range", T0 + 160_000, (0.43,)),
    Reading("range", T0 + 150_000, (0.425,), arrives=T0 + 170_000),  # late
    Reading("imu", T0 + 190_000, (0.1, 0.0, 0.0, 3.05)),
    Reading("range", T0 + 210_000, (0.435,)),
    # the replay runs to its last event: a loop that fuses at its next tick has one more
    Reading("imu", T0 + 280_000, (0.1, 0.0, 0.0, 3.05)),
)
STARTED_AT = SCRIPT[1].utime  # the first range: the filter's clock starts at its time
QUALITY_0_FLOW, INVALID_POSE = SCRIPT[4], SCRIPT[5]  # the two readings never to fuse


def message(reading: Reading) -> range_t | imu_t | flow_t | camera_pose_t:
    """The scripted reading as the LCM message its sensor publishes."""
    msg: range_t | imu_t | flow_t | camera_pose_t
    if reading.kind == "range":
        msg = _range(reading.values[0])
    elif reading.kind == "imu":
        *level, yaw = reading.values
        msg = _imu(level, yaw)
    elif reading.kind == "flow":
        msg = _flow(reading.values, reading.quality)
    else:
        msg = _pose(reading.values, reading.valid)
    msg.header.utime = reading.utime
    return msg


def _range(value: float) -> range_t:
    msg = range_t()
    msg.range, msg.min_range, msg.max_range = value, 0.0, 3.0
    msg.header.frame_id = "range_vertical"
    return msg


def _imu(level: list[float], yaw: float) -> imu_t:
    msg = imu_t()
    msg.orientation = list(frames.quaternion_from_euler(0.0, 0.0, yaw))
    msg.linear_acceleration = list(frames.level_to_world(yaw, level))
    msg.header.frame_id = "body_z_up"
    return msg


def _flow(values: tuple[float, ...], quality: int) -> flow_t:
    msg = flow_t()
    msg.vx, msg.vy = values
    msg.quality = quality
    return msg


def _pose(values: tuple[float, ...], valid: bool) -> camera_pose_t:
    msg = camera_pose_t()
    msg.x, msg.y, msg.yaw = values
    msg.valid = valid
    return msg


# -- reading the record --------------------------------------------------------------------
def _array(entry: Any) -> np.ndarray | None:
    if not isinstance(entry, dict) or "values" not in entry:
        return None
    values = np.asarray(entry["values"], dtype=float)
    return values.reshape(entry["shape"]) if entry["shape"] else values


def _same(a: np.ndarray | None, b: Any, atol: float = 1e-6) -> bool:
    if a is None:
        return False
    b = np.asarray(b, dtype=float)
    return a.size == b.size and bool(np.allclose(a.ravel(), b.ravel(), atol=atol, rtol=1e-6))


@dataclass
class FilterRecord:
    """The flight's predicts and updates, read: the updates by sensor (told by the size of z),
    and the filter's clock after each prediction (its start plus every dt so far)."""

    predicts: list[dict]
    updates: dict[int, list[dict]]  # by the size of z: 1 range, 2 flow, 3 pose

    @classmethod
    def read(cls, calls: list[dict]) -> FilterRecord:
        started = [c for c in calls if c["now"] >= STARTED_AT]
        updates: dict[int, list[dict]] = {1: [], 2: [], 3: []}
        for call in started:
            z = _array(call.get("z"))
            if call["call"] == "update" and z is not None and z.size in updates:
                updates[z.size].append({**call, "z_values": z.ravel()})
        return cls([c for c in started if c["call"] == "predict"], updates)

    def r_of(self, size: int) -> np.ndarray | None:
        """The R the filter fused a ``size``-long reading with (its first such update)."""
        return _array(self.updates[size][0]["R"]) if self.updates[size] else None

    def fused(self, reading: Reading) -> bool:
        size = len(reading.values) if reading.kind != "imu" else 0
        return any(_same(u["z_values"], reading.values) for u in self.updates.get(size, []))


def _level_and_world(reading: Reading) -> tuple[np.ndarray, np.ndarray]:
    *level, yaw = reading.values
    return np.array(level), frames.level_to_world(yaw, level)


# -- initialization ------------------------------------------------------------------------
INIT_POINTS = {"dims": 2.0, "x": 4.0, "P": 3.0, "R": 3.0, "clock": 3.0}


def check_initialization_7d(outcome: Outcome) -> CheckResult:
    """The state as the first range left it (x, and P from each sensor's R), the filter's
    dimension, the three measurement covariances, and the clock starting at that range."""
    check = empty(INITIALIZATION)
    if not _ran(check, outcome):
        return check
    answer = outcome.result
    record = FilterRecord.read(answer["calls"])
    if answer.get("dim_x") == 7:
        check.score += INIT_POINTS["dims"]
    else:
        check.say(f"The UKF is built with dim_x = {answer.get('dim_x')}: the state has 7 entries.")
    if not record.predicts:
        check.say(
            "After the first range reading the filter never predicted. "
            + (_stopped(answer) or "Nothing was predicted or published.")
        )
        return _rounded(check)
    first = record.predicts[0]
    x0, p0 = _array(first["x"]), _array(first["P"])
    wanted_x = np.zeros(7)
    wanted_x[[X, Y, YAW]] = FIRST_POSE
    wanted_x[Z] = FIRST_RANGE
    if _same(x0, wanted_x):
        check.score += INIT_POINTS["x"]
    elif x0 is None or x0.size != 7:
        check.say("The state x is not 7 numbers when the filter starts.")
    elif not _same(x0[Z], FIRST_RANGE):
        check.say(
            f"z starts at {x0[Z]:.4g}, not at the first range reading ({FIRST_RANGE}): the "
            "first reading sets z (Initialize the filter)."
        )
    elif not _same(x0[[X, Y, YAW]], FIRST_POSE):
        check.say(
            "x, y and ψ do not start from the camera pose heard before the first range "
            f"({FIRST_POSE}): keep the last valid pose and start from it."
        )
    else:
        check.say("The velocities do not start at 0.")
    check.score += _judge_start_p(check, p0, record.r_of(1), record.r_of(3))
    check.score += _judge_covariances(check, record)
    clock_end = STARTED_AT / 1e6 + (first["dt"] or 0.0)
    if first["dt"] is not None and _on_time(clock_end, first):
        check.score += INIT_POINTS["clock"]
    else:
        check.say(
            f"The first prediction after the first range ran over dt = {first['dt']} s, not "
            "from that reading's header time to the next's: start the filter's clock at the "
            "first range's header.utime (initialize_input_time)."
        )
    return _rounded(check)


def _judge_start_p(
    check: CheckResult, p0: np.ndarray | None, r_ir: np.ndarray | None, r_pose: np.ndarray | None
) -> float:
    if p0 is None or p0.shape != (7, 7):
        check.say("P is not a 7 × 7 matrix when the filter starts.")
        return 0.0
    wrong = []
    if r_ir is None or not _same(p0[Z, Z], r_ir.ravel()[0]):
        wrong.append("P[z, z] is not the range's R")
    if r_pose is None or r_pose.shape != (3, 3):
        wrong.append("the pose's R is unknown (no pose was fused)")
    elif not _same(np.diag(p0)[[X, Y, YAW]], np.diag(r_pose)):
        wrong.append("the variances of x, y and ψ are not the pose's R")
    if not wrong:
        return INIT_POINTS["P"]
    check.say(f"At the start, {'; '.join(wrong)}: the first readings set them (P from R).")
    return 0.0


NOISE_SENSORS = {  # a sensor's words, the size of its readings, the variances R should hold
    "ir": ("range", 1, None),
    "flow": ("optical flow", 2, [FLOW_VAR] * 2),
    "pose": ("camera pose", 3, [POSE_VAR] * 3),
}


def noise_verdicts(record: FilterRecord) -> dict[str, str]:
    """What is wrong with each sensor's R as the filter fused its readings (``"ir"``,
    ``"flow"``, ``"pose"``): a sentence, or ``""`` when it is the right size and holds
    variances (not standard deviations) of about the sensor's noise, its axes uncorrelated."""
    verdicts = {}
    for sensor, (name, size, variances) in NOISE_SENSORS.items():
        r = record.r_of(size)
        if r is None:
            verdicts[sensor] = f"No {name} reading was fused, so its R could not be judged."
            continue
        if r.size != size * size:
            verdicts[sensor] = f"The {name}'s R has {r.size} entries, not {size} × {size}."
            continue
        r = r.reshape(size, size)
        diagonal = np.diag(r)
        if variances is None:
            low, high = IR_VAR_RANGE
            ok = low <= diagonal[0] <= high
            wanted = f"a measured variance of the range, {low:g} to {high:g} m²"
        else:
            ratio = diagonal / np.array(variances)
            ok = bool(np.all(ratio <= R_FACTOR) and np.all(ratio >= 1 / R_FACTOR))
            ok = ok and bool(np.allclose(r - np.diag(diagonal), 0.0))
            wanted = f"diag({', '.join(f'{v:g}' for v in variances)}), the simulator's noise"
        if ok:
            verdicts[sensor] = ""
        elif variances is not None and _same(np.sqrt(np.array(variances)), diagonal, 1e-4):
            verdicts[sensor] = (
                f"The {name}'s R holds standard deviations ({', '.join(map(str, diagonal))}): "
                "R holds variances, their squares."
            )
        else:
            verdicts[sensor] = f"The {name}'s R is {np.round(r, 6).tolist()}, not {wanted}."
    return verdicts


def _judge_covariances(check: CheckResult, record: FilterRecord) -> float:
    """A third of the points for each sensor's R (:func:`noise_verdicts`)."""
    points = 0.0
    for wrong in noise_verdicts(record).values():
        if wrong:
            check.say(wrong)
        else:
            points += INIT_POINTS["R"] / 3
    return points


# -- asynchronous inputs -------------------------------------------------------------------
ASYNC_POINTS = {"fused": 5.0, "skipped": 3.0, "clock": 3.0, "u": 2.0, "residual": 2.0}
_SENSOR_WORDS = {
    "range": ("range readings", "ir_data_callback", "[range]"),
    "flow": ("optical flow readings", "optical_flow_data_callback", "[vx, vy]"),
    "pose": ("camera poses", "camera_pose_data_callback", "[x, y, yaw]"),
}


def check_asynchronous_7d(outcome: Outcome) -> CheckResult:
    """Each sensor's readings fused once the filter runs (and the flow of quality 0 and the
    invalid pose not), every prediction to the reading's time (never back), with the last
    IMU's level-frame acceleration as u, and the pose's update on the circle."""
    check = empty(ASYNC)
    if not _ran(check, outcome):
        return check
    answer = outcome.result
    record = FilterRecord.read(answer["calls"])
    later = SCRIPT[2:]
    share = ASYNC_POINTS["fused"] / 3
    for kind, (what, callback, z) in _SENSOR_WORDS.items():
        due = [r for r in later if r.kind == kind and r.fused]
        missed = [r for r in due if not record.fused(r)]
        if not missed:
            check.score += share
        elif len(missed) == len(due):
            stop = _stopped(answer)
            check.say(
                f"The {what} are never fused: {callback} must predict to the reading's time "
                f"and update with {z}." + (f" The filter stopped: {stop}" if stop else "")
            )
        else:
            check.say(f"{len(missed)} of {len(due)} {what} were not fused.")
    skipped = ASYNC_POINTS["skipped"] / 2
    for reading, why in (
        (QUALITY_0_FLOW, "A flow of quality 0 was fused: it has no velocity in it (skip it)."),
        (
            INVALID_POSE,
            "A camera pose with valid false was fused: its x, y and yaw are 0 and mean "
            "nothing (skip it).",
        ),
    ):
        if record.fused(reading):
            check.say(why)
        else:
            check.score += skipped
    check.score += _judge_predictions(check, record)
    check.score += _judge_control(check, record)
    if record.updates[3] and not plain_pose_residual(record):
        check.score += ASYNC_POINTS["residual"]
    elif record.updates[3]:
        check.say(
            "The pose's update runs with FilterPy's plain residual (np.subtract): set "
            "self.ukf.residual_z to residual_camera_pose for it, so a yaw across ±π is a small "
            "innovation."
        )
    return _rounded(check)


def plain_pose_residual(record: FilterRecord) -> bool:
    """Whether a pose's update ran with FilterPy's plain residual (np.subtract), not its hook."""
    return any(u.get("residual_is_subtract", False) for u in record.updates[3])


def _judge_predictions(check: CheckResult, record: FilterRecord) -> float:
    """Every dt a number, never negative, and each prediction ending at the time of the
    reading being handled (or of the loop's tick, when the loop predicts)."""
    if not record.predicts:
        check.say("The filter never predicted once it had started.")
        return 0.0
    clock = STARTED_AT / 1e6
    for call in record.predicts:
        dt = call["dt"]
        if dt is None or not math.isfinite(dt):
            check.say(f"predict was given dt = {dt}: dt is the seconds since the last estimate.")
            return 0.0
        if dt < 0:
            check.say(
                f"A prediction went back in time (dt = {dt * 1e3:.0f} ms) for a reading "
                "older than the estimate: predict over dt = 0 then, never backwards."
            )
            return 0.0
        clock += dt
        if dt > 0 and not _on_time(clock, call):
            check.say(
                f"After a prediction the filter's clock reads {clock:.3f} s, the header time "
                f"of no reading it had heard (it was at {_stamp(call)}): dt must be the header "
                "times' difference (update_input_time), not the wall clock's or the loop's "
                "period."
            )
            return 0.0
    return ASYNC_POINTS["clock"]


def control_mistake(record: FilterRecord) -> tuple[str, str]:
    """The first prediction whose u is not the level-frame acceleration of an IMU reading
    heard before it (zero before the first): ``(kind, sentence)``, kind ``"world"`` (imu_t's
    world-frame acceleration as it comes), ``"missing"`` or ``"other"``; ``("", "")`` when
    every u is right."""
    imus = [r for r in SCRIPT if r.kind == "imu"]
    for call in record.predicts:
        u = _array(call["u"])
        heard = [r for r in imus if (r.arrives or r.utime) <= call["now"]]
        levels = [np.zeros(3)] + [_level_and_world(r)[0] for r in heard]
        if u is not None and any(_same(u, level) for level in levels):
            continue
        if u is not None and any(_same(u, _level_and_world(r)[1]) for r in heard):
            return "world", (
                "u is imu_t's acceleration as the message carries it, in the world frame: the "
                "model's control input is the level frame's (frames.level_acceleration)."
            )
        if u is None:
            return "missing", "predict is called without u: pass the last IMU's acceleration."
        return "other", (
            f"A prediction's u is {np.round(u, 4).tolist()}, not the level-frame "
            "acceleration of the last IMU reading."
        )
    return "", ""


def _judge_control(check: CheckResult, record: FilterRecord) -> float:
    _, wrong = control_mistake(record)
    if wrong:
        check.say(wrong)
        return 0.0
    return ASYNC_POINTS["u"]


# -- shared ---------------------------------------------------------------------------------
def _on_time(clock_s: float, call: dict) -> bool:
    """Whether a prediction ended at a time it may end at: the header time of a reading
    heard by then (the one a callback handles, or one the loop takes up later), or the
    virtual now (a loop that predicts to its tick)."""
    heard = [r.utime for r in SCRIPT if (r.arrives or r.utime) <= call["now"]]
    return any(abs(clock_s - t / 1e6) <= CLOCK_TOLERANCE_S for t in (*heard, call["now"]))


def _stamp(call: dict) -> str:
    at = call.get("header")
    return f"{(call['now'] if at is None else at) / 1e6:.3f} s"


def _stopped(answer: dict) -> str:
    """Why the flight ended early, as the other checks say it (empty when it did not)."""
    error = answer.get("error") or ""
    if not error.strip():
        return ""
    return explain_failure(Outcome(Status.ERROR, None, error))


def _ran(check: CheckResult, outcome: Outcome) -> bool:
    """Whether the flight has predictions or updates to judge; else say why not."""
    if not outcome.answered:
        check.say(f"The filter could not be run: {explain_failure(outcome)}")
        return False
    if not outcome.result["calls"] and (stop := _stopped(outcome.result)):
        check.say(f"Not graded: the filter stopped before it predicted or updated once. {stop}")
        return False
    return True


def _rounded(check: CheckResult) -> CheckResult:
    check.score = round(check.score, 6)
    return check
