"""The scripted messages of the asynchronous-input checks, and what the handout's filter does
with each, derived from the script itself.

Two scripts: :data:`ASYNC_STEPS` goes straight to the callbacks (the callback form's rules),
:data:`LOOP_STEPS` to an unmodified ``start_loop()`` at :data:`LOOP_TRACE_HZ` in virtual time
(the loop form's). Every expectation a rule holds a filter to (the dt of each prediction, the
control input it holds, what it publishes, which message came out of order) is computed here
from the messages' times, by :func:`expected_callbacks`, so that editing a script changes the
expectations with it and never silently a score.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _s(seconds: float) -> int:
    return round(seconds * 1e6)


# -- the callback script: messages straight to the callbacks --------------------------------
# A "blocked" message is delivered while the callback of the next message that is not blocked
# is running (the handout's in_callback flag, a lock or any scheme of the student's own
# decides what happens to it).
ASYNC_STEPS: list[dict] = [
    {"kind": "imu", "utime": _s(1.990), "value": 0.5, "why": "IMU before the first range"},
    {"kind": "range", "utime": _s(2.000), "value": 0.40, "why": "first range: initialise"},
    {"kind": "imu", "utime": _s(2.012), "value": 1.0, "why": "IMU: predict"},
    {"kind": "imu", "utime": _s(2.050), "value": -0.4, "why": "IMU: predict"},
    {"kind": "range", "utime": _s(2.061), "value": 0.43, "why": "range: predict, update"},
    {"kind": "range", "utime": _s(2.079), "value": 0.44, "why": "range: predict, update"},
    {"kind": "range", "utime": _s(2.070), "value": 0.44, "why": "out of order by 9 ms"},
    {"kind": "imu", "utime": _s(2.090), "value": 0.3, "blocked": True, "why": "during a callback"},
    {
        "kind": "range",
        "utime": _s(2.100),
        "value": 0.45,
        "blocked": True,
        "why": "during a callback",
    },
    {"kind": "imu", "utime": _s(2.110), "value": 0.2, "why": "IMU: predict"},
    {"kind": "imu", "utime": _s(2.120), "value": 0.1, "why": "IMU: predict"},
    {"kind": "range", "utime": _s(2.130), "value": 0.46, "why": "range after an IMU predict"},
]

# -- the loop script: start_loop() at 30 Hz in virtual time ---------------------------------
# The clock starts at the first message (1.990 s); tick k ends at 1.990 + k/30 s. "stamp" is a
# header time older than the delivery: a reading that arrived out of order.
LOOP_TRACE_HZ = 30.0
LOOP_STEPS: list[dict] = [
    {"kind": "imu", "utime": _s(1.990), "value": 0.5},  # tick 1: before the first range
    {"kind": "range", "utime": _s(2.000), "value": 0.40},  # tick 1: initialise
    {"kind": "imu", "utime": _s(2.012), "value": 1.0},  # tick 1
    {"kind": "range", "utime": _s(2.030), "value": 0.43},  # tick 2
    {"kind": "imu", "utime": _s(2.050), "value": -0.4},  # tick 2, after the reading
    {"kind": "range", "utime": _s(2.061), "value": 0.44},  # tick 3
    {"kind": "imu", "utime": _s(2.100), "value": 0.3},  # tick 4: no new reading
    {"kind": "range", "utime": _s(2.130), "value": 0.45},  # tick 5: two readings,
    {"kind": "range", "utime": _s(2.150), "value": 0.46},  # the later one must be fused
    {"kind": "range", "utime": _s(2.170), "value": 0.47},  # tick 6
    {"kind": "range", "utime": _s(2.200), "stamp": _s(2.160), "value": 0.455},  # tick 7: late
    {"kind": "imu", "utime": _s(2.230), "value": 0.2},  # tick 8
    {"kind": "range", "utime": _s(2.240), "value": 0.48},  # tick 8
]
LOOP_END_UTIME = _s(2.300)


def tick_end_s(tick: int, steps: list[dict] = LOOP_STEPS, hz: float = LOOP_TRACE_HZ) -> float:
    """When loop tick ``tick`` ends: the replay's clock starts at the first message."""
    return steps[0]["utime"] / 1e6 + tick / hz


def tick_of(step: dict, steps: list[dict] = LOOP_STEPS, hz: float = LOOP_TRACE_HZ) -> int:
    """The loop tick a message is delivered in (tick k ends at :func:`tick_end_s`)."""
    return math.ceil(round((step["utime"] / 1e6 - steps[0]["utime"] / 1e6) * hz, 9)) or 1


def late_readings(steps: list[dict] = LOOP_STEPS) -> tuple[float, ...]:
    """Readings delivered after their header time: they arrived out of order, and a filter
    may fuse them or not."""
    return tuple(
        s["value"]
        for s in steps
        if s["kind"] == "range" and s.get("stamp", s["utime"]) < s["utime"]
    )


def must_fuse(steps: list[dict] = LOOP_STEPS, hz: float = LOOP_TRACE_HZ) -> tuple[float, ...]:
    """Readings that are the newest at the end of their tick: each must be fused exactly once
    (the first initialised the filter; a reading superseded in its tick, or one that came
    late, may be fused or not)."""
    ranges = [s for s in steps if s["kind"] == "range"]
    newest: dict[int, dict] = {}
    for step in ranges[1:]:
        newest[tick_of(step, steps, hz)] = step
    late = late_readings(steps)
    return tuple(s["value"] for s in newest.values() if s["value"] not in late)


MUST_FUSE = must_fuse()


@dataclass(frozen=True)
class Expected:
    """What the handout's callback-form filter does with one scripted message.

    ``role``: ``early`` (before the first range: nothing to predict from), ``first`` (the first
    range: initialise and publish), ``predict`` (an IMU message: predict to its time),
    ``fuse`` (a range: predict to its time, then update), ``late`` (older than the estimate:
    never predict backwards), ``blocked`` (delivered during another callback).
    """

    index: int
    kind: str
    role: str
    t: float  # header time, s
    value: float
    dt: float | None = None  # the prediction's dt: the time since the last estimate
    dt_same_sensor: float | None = None  # the time since the last handled message of its kind
    control: float = 0.0  # the control input held until this message (the last IMU value)
    publishes: int | None = None  # None: either way is right
    after_late: bool = False  # the first prediction after a message that came out of order
    behind_s: float | None = None  # how much older than the estimate a late message is

    @property
    def name(self) -> str:
        """How the feedback names it: by its sensor and header time."""
        sensor = "IMU message" if self.kind == "imu" else "range reading"
        return f"the {sensor} at {self.t:.3f} s"


def expected_callbacks(steps: list[dict]) -> list[Expected]:
    """Run the handout's callback form over ``steps``, on times alone."""
    out: list[Expected] = []
    clock: float | None = None
    control = 0.0
    last_of: dict[str, float] = {}
    late_seen = False
    for index, step in enumerate(steps):
        kind, t, value = step["kind"], step["utime"] / 1e6, float(step["value"])
        base = {"index": index, "kind": kind, "t": t, "value": value, "control": control}
        if step.get("blocked"):
            out.append(Expected(role="blocked", **base))
        elif clock is None:
            role = "first" if kind == "range" else "early"
            out.append(Expected(role=role, publishes=1 if role == "first" else None, **base))
            clock = t if kind == "range" else None
        elif t < clock:
            out.append(Expected(role="late", behind_s=round(clock - t, 9), **base))
            late_seen = True
        else:
            since = t - last_of[kind] if kind in last_of else None
            out.append(
                Expected(
                    role="fuse" if kind == "range" else "predict",
                    dt=round(t - clock, 9),
                    dt_same_sensor=None if since is None else round(since, 9),
                    publishes=1,
                    after_late=late_seen,
                    **base,
                )
            )
            late_seen = False
            clock = t
        if not step.get("blocked"):
            if kind == "imu":
                control = value
            if clock is not None and t >= clock - 1e-12:
                last_of[kind] = t
    return out


FIRST_RANGE_S = next(e.t for e in expected_callbacks(ASYNC_STEPS) if e.role == "first")
