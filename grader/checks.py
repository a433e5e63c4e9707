"""The checks: each turns what the student's code returned (raw numbers from the sandbox) into
a score and feedback that names the cause. Expected values come from the reference model in
``pidrone.services.ukf2d`` and are computed here, in the parent, never in the sandbox.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pidrone.grader import rubric
from pidrone.grader.results import CheckResult
from pidrone.services import ukf2d

if TYPE_CHECKING:
    from pidrone.grader.asynchronous import MeasurementNoise

TOL = 1e-7
# A plausible IR/ToF range variance: σ between 1 mm and about 6 cm.
PLAUSIBLE_R = (1e-6, 4e-3)


@dataclass(frozen=True)
class Outcome:
    """What the parent knows of one sandboxed task: its status and result (see sandbox)."""

    status: str
    result: Any
    detail: str = ""


def blocked(check: CheckResult, outcome: Outcome) -> bool:
    """Say why a task gave nothing to check, and return True when that is the case."""
    if outcome.status == "ok" and isinstance(outcome.result, dict):
        return False
    check.say(explain_failure(outcome))
    return True


def unfinished(error: str) -> str | None:
    """The TODO an error comes from, when it is the stencil's NotImplementedError."""
    if "NotImplementedError" not in error:
        return None
    return error.split("NotImplementedError:", 1)[-1].strip()


# Errors that code brought over from the original ROS course (Python 2, rospy, the course's
# own FilterPy) raises here, and what to change.
PORTING_HINTS = (
    (
        "unexpected keyword argument 'compute_log_likelihood'",
        "compute_log_likelihood is an argument of the course's own older FilterPy; the "
        "FilterPy that comes with the course tools does not take it: remove it",
    ),
    ("No module named 'rospy'", "the pidrone Node API replaces rospy: see the stencil"),
    ("No module named 'tf'", "tf is ROS's; for the 2D filter no quaternion maths is needed"),
    ("Missing parentheses in call to 'print'", "this is Python 3: print(...) is a function"),
    ("msg.header.stamp", "header times are msg.header.utime, in microseconds"),
)


def porting_hint(detail: str) -> str:
    """What to change, when an error is one that code ported from the ROS course raises."""
    return next((hint for pattern, hint in PORTING_HINTS if pattern in detail), "")


def explain_failure(outcome: Outcome) -> str:
    detail = outcome.detail.strip()
    todo = unfinished(detail)
    if todo:
        return f"Your code stops at an unfinished TODO: {todo}. Fill it in first."
    hint = porting_hint(detail)
    if hint:
        detail = f"{detail.rstrip('.')}. {hint[0].upper()}{hint[1:]}."
    messages = {
        "timeout": "Your code did not finish within the time limit (an endless loop, or a "
        "wait that never ends?).",
        "cpu": "Your code used more CPU time than allowed (an endless loop?).",
        "memory": "Your code used more memory than allowed.",
        "crashed": "Your code crashed the Python process (killed by a signal).",
        "exited": "Your code ended the process (sys.exit or os._exit) before it returned.",
        "bad_result": "Your code's process returned no readable result.",
        "error": "Your code raised an exception",
    }
    text = messages.get(outcome.status, f"The check could not run ({outcome.status}).")
    if not detail:
        return text
    if text.endswith("."):  # "... (an endless loop?): CPU limit of 5 s reached."
        return f"{text[:-1]}: {detail.rstrip('.')}."
    return f"{text}: {detail}"


def _close(a: Iterable[float], b: Iterable[float], tol: float = TOL) -> bool:
    a, b = np.asarray(list(a), dtype=float), np.asarray(list(b), dtype=float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol * (1.0 + np.abs(b))))


# -- transition function ------------------------------------------------------------------
TRANSITION_STATES = ([0.0, 0.0], [0.4, 0.0], [0.4, 0.5], [1.2, -0.8])
TRANSITION_INPUTS = ([0.0], [2.0], [-1.5])
TRANSITION_DTS = (0.0, 0.01, 0.035, 0.2, 1.0)


def transition_cases() -> list[dict]:
    return [
        {"x": x, "dt": dt, "u": u}
        for dt in TRANSITION_DTS
        for x in TRANSITION_STATES
        for u in TRANSITION_INPUTS
    ]


def handout_form(x: list[float], dt: float, u: list[float]) -> list[float]:
    """The simplified kinematics some handouts use: u·dt on velocity, nothing on position."""
    return [x[0] + x[1] * dt, x[1] + u[0] * dt]


def _fit(cases: list[dict], outputs: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Least-squares coefficients of each output on [z, ż, u, 1], and the worst residual."""
    a = np.array([[c["x"][0], c["x"][1], c["u"][0], 1.0] for c in cases])
    y = np.array(outputs)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    residual = float(np.max(np.abs(a @ coef - y))) if len(y) else 0.0
    return coef.T, residual


def _near(value: float, target: float) -> bool:
    return abs(value - target) <= 1e-6 * (1.0 + abs(target))


def _explain(
    value: float, expected: tuple[float, ...], known: tuple[tuple[float, str], ...], otherwise: str
) -> str | None:
    """None when ``value`` is one of the ``expected`` coefficients; else the message of the
    first known mistake it matches, or ``otherwise``."""
    if any(_near(value, e) for e in expected):
        return None
    return next((text for target, text in known if _near(value, target)), otherwise)


def diagnose_transition(dt: float, coef: np.ndarray, residual: float) -> list[str]:
    """Name what differs from x' = [z + ż·dt + ½·u·dt², ż + u·dt] at one dt."""
    (z_z, z_v, z_u, z_c), (v_z, v_v, v_u, v_c) = coef
    half = 0.5 * dt * dt
    says = [
        _explain(
            residual,
            (0.0,),
            (),
            "the output is not linear in x and u: look for squared or stray terms",
        )
        if residual > 1e-6
        else None,
        _explain(
            z_z,
            (1.0,),
            (),
            f"the new position does not carry the old one over (z is scaled by {z_z:.3g})",
        ),
        _explain(
            z_v,
            (dt,),
            (
                (0.0, "the position ignores the velocity: it needs + ż·dt"),
                (-dt, "ż·dt enters the position with the wrong sign"),
                (1.0, "the velocity is added to the position without multiplying by dt"),
            ),
            f"the position gains {z_v:.4g}·ż instead of ż·dt = {dt:g}·ż",
        ),
        _explain(
            z_u,
            (half, 0.0),
            (
                (dt * dt, "the ½ of ½·u·dt² is missing"),
                (-half, "½·u·dt² enters the position with the wrong sign"),
                (dt, "the position gets u·dt; the kinematics give ½·u·dt²"),
            ),
            f"the position gains {z_u:.4g}·u instead of ½·u·dt²",
        ),
        _explain(v_z, (0.0,), (), "the new velocity depends on the altitude z; it should not"),
        _explain(
            v_v,
            (1.0,),
            ((0.0, "the velocity is not carried over (ż' should start from ż)"),),
            f"the velocity is scaled by {v_v:.3g} instead of carried over",
        ),
        _explain(
            v_u,
            (dt,),
            (
                (0.0, "the velocity ignores the control input: it needs + u·dt"),
                (-dt, "the control input enters with the wrong sign (u is up-positive)"),
                (1.0, "u is added to the velocity without multiplying by dt"),
            ),
            f"the velocity gains {v_u:.4g}·u instead of u·dt = {dt:g}·u",
        ),
    ]
    for name, c in (("position", z_c), ("velocity", v_c)):
        if not _near(c, 0.0):
            gravity = (
                " (gravity? the IMU acceleration already has it removed)"
                if any(_near(abs(c), g * k) for g in (9.81, 9.8) for k in (dt, half))
                else ""
            )
            says.append(f"the {name} has a constant {c:+.4g} added{gravity}")
    return [text for text in says if text]


def _returned_none(results: list[dict]) -> bool:
    return any(isinstance(r.get("ok"), dict) and r["ok"].get("none") for r in results)


def check_transition(outcome: Outcome, max_score: float = rubric.TRANSITION.points) -> CheckResult:
    check = rubric.TRANSITION.result(max_score)
    if blocked(check, outcome):
        return check
    cases = transition_cases()
    results = outcome.result.get("outputs", [])
    if len(results) != len(cases):
        check.say("The transition check returned an unexpected number of results.")
        return check
    errors = [r["error"] for r in results if "error" in r]
    if errors and len(errors) == len(cases) and unfinished(errors[0]):
        check.say(f"Not written yet: {unfinished(errors[0])}.")
        return check
    if errors:
        check.say(
            f"state_transition_function raised on {len(errors)} of {len(cases)} inputs, "
            f"e.g. {errors[0]}."
        )
        if any("index" in e.lower() for e in errors):
            check.say(
                "FilterPy passes x as a 1-D array of shape (2,) and u of shape (1,): "
                "index them as x[0], x[1], u[0]."
            )
        return check
    if _returned_none(results):
        check.say("state_transition_function returns None (no return statement?).")
        return check
    shapes = {tuple(r["ok"]["shape"]) for r in results}
    values = [np.asarray(r["ok"]["values"], dtype=float) for r in results]
    if any(v.size != 2 for v in values):
        check.say(
            f"state_transition_function must return 2 numbers [z, ż]; it returned "
            f"arrays of shape {sorted(shapes)}."
        )
        return check
    exact = all(
        _close(v, ukf2d.transition(np.array(c["x"]), c["dt"], np.array(c["u"])))
        for v, c in zip(values, cases, strict=True)
    )
    simple = all(
        _close(v, handout_form(c["x"], c["dt"], c["u"])) for v, c in zip(values, cases, strict=True)
    )
    if exact or simple:
        check.score = max_score
        check.say(
            "Correct: the exact constant-acceleration kinematics, "
            "z' = z + ż·dt + ½·u·dt², ż' = ż + u·dt."
            if exact
            else "Correct, in the simplified form z' = z + ż·dt, ż' = ż + u·dt (the handout's "
            "u·dt on velocity). The exact kinematics add ½·u·dt² to the position."
        )
        if shapes != {(2,)}:
            check.score = max_score * 0.75
            check.say(
                f"But it returns shape {sorted(shapes)[0]}: FilterPy expects a 1-D array "
                "of shape (2,), the shape of x (return e.g. F @ x + B @ u with B of "
                "shape (2, 1))."
            )
        return check
    zero_dt = [(c, v) for c, v in zip(cases, values, strict=True) if c["dt"] == 0.0]
    if any(not _close(v, c["x"]) for c, v in zero_dt):
        check.say("With dt = 0 the state must not change, but yours does.")
    seen: list[str] = []
    for dt in TRANSITION_DTS[1:]:
        subset = [(c, v) for c, v in zip(cases, values, strict=True) if c["dt"] == dt]
        coef, residual = _fit([c for c, _ in subset], [v for _, v in subset])
        for text in diagnose_transition(dt, coef, residual):
            if text not in seen:
                seen.append(text)
                check.say(f"At dt = {dt:g} s: {text}.")
    if not seen:
        check.say(
            "The outputs differ from x' = F x + B u (F = [[1, dt], [0, 1]], "
            "B = [½dt², dt]) in a way not linear per dt."
        )
    example = cases[len(cases) // 2 + 2]
    got = values[len(cases) // 2 + 2]
    want = ukf2d.transition(np.array(example["x"]), example["dt"], np.array(example["u"]))
    check.say(
        f"Example: x = {example['x']}, dt = {example['dt']}, u = {example['u']} gave "
        f"{np.round(got, 6).tolist()}; expected {np.round(want, 6).tolist()}."
    )
    return check


# -- measurement function ------------------------------------------------------------------
MEASUREMENT_STATES = ([0.0, 0.0], [0.35, 0.0], [0.35, 0.8], [1.1, -0.6])


def check_measurement(
    outcome: Outcome,
    max_score: float = rubric.MEASUREMENT.points,
    used_hx: list[dict] | None = None,
) -> CheckResult:
    """h(x) on canned states. ``used_hx`` are the outputs of a function the filter passed to
    ``update(hx=...)`` instead of its ``measurement_function``: what it really measures with,
    so that is what is graded."""
    check = rubric.MEASUREMENT.result(max_score)
    if used_hx is None and blocked(check, outcome):
        return check
    results = used_hx if used_hx is not None else outcome.result.get("outputs", [])
    name = "measurement_function"
    if used_hx is not None:
        name = "the hx your update() passes"
        check.say(f"Your filter passes hx=... to update(): graded {name}.")
    errors = [r["error"] for r in results if "error" in r]
    if errors and unfinished(errors[0]):
        check.say(f"Not written yet: {unfinished(errors[0])}.")
        return check
    if errors or len(results) != len(MEASUREMENT_STATES):
        check.say(f"{name} raised: {errors[0] if errors else 'no result'}.")
        return check
    if _returned_none(results):
        check.say(f"{name} returns None (no return statement?): return H @ x.")
        return check
    shapes = {tuple(r["ok"]["shape"]) for r in results}
    values = [np.asarray(r["ok"]["values"], dtype=float) for r in results]
    states = [np.array(s) for s in MEASUREMENT_STATES]
    if all(v.size == 1 for v in values):
        flat = np.array([v[0] for v in values])
        if np.allclose(flat, [s[0] for s in states], atol=TOL):
            check.score = max_score
            check.say("Correct: h(x) = H x with H = [1, 0], the range sees the altitude.")
            if shapes != {(1,)}:
                check.score = max_score * 0.5
                shape = sorted(shapes - {(1,)})[0]
                check.say(
                    f"But it returns shape {shape}; return a 1-D array of shape (1,) "
                    "like the measurement vector"
                    + (
                        ": a (1, 1) result makes FilterPy turn x into a (2, 2) array."
                        if shape == (1, 1)
                        else "."
                    )
                )
            return check
        if np.allclose(flat, [s[1] for s in states], atol=TOL):
            check.say(
                "It returns the velocity ż: H should pick the altitude, H = [1, 0], not [0, 1]."
            )
        elif not np.all(np.isfinite(flat)):
            check.say(f"{name} returns NaN or inf; it should return [z].")
        else:
            a = np.array([[s[0], s[1], 1.0] for s in states])
            coef, *_ = np.linalg.lstsq(a, flat, rcond=None)
            check.say(
                f"It returns {coef[0]:.3g}·z + {coef[1]:.3g}·ż + {coef[2]:.3g}; the "
                "range sensor measures the altitude: h(x) = [z]."
            )
        return check
    if all(v.size == 2 for v in values):
        check.say(
            "It returns the whole state (2 values): the measurement is one range, "
            "so h(x) = H x with H = [1, 0] is 1-D of shape (1,)."
        )
    else:
        check.say(f"It returns shapes {sorted(shapes)}; expected (1,).")
    return check


# -- initialization ------------------------------------------------------------------------
FIRST_RANGE = {"utime": 2_000_000, "range": 0.42}


def _array(item: Any) -> np.ndarray | None:
    if not isinstance(item, dict) or "values" not in item:
        return None
    return np.asarray(item["values"], dtype=float).reshape(item["shape"])


def _size_one(item: Any) -> float | None:
    """The value of a 1-element matrix, whatever its shape: a scalar, (1,) or (1, 1)."""
    array = _array(item)
    if array is None or array.size != 1:
        return None
    value = float(array.ravel()[0])
    return value if math.isfinite(value) else None


def check_initialization(
    outcome: Outcome,
    max_score: float = rubric.INITIALIZATION.points,
    noise: MeasurementNoise | None = None,
    clock_started: bool = False,
    predicted_q: dict | None = None,
) -> CheckResult:
    """The filter's set-up and its first range reading.

    ``noise`` is the R the filter's updates used (passed to ``update(R=...)`` or held in
    ``self.ukf.R``), from the traces; ``clock_started`` whether its first prediction ran from
    the first reading's time; ``predicted_q`` the Q its first prediction added (for a filter
    that sets Q before each prediction). All judge behaviour, whatever the attributes are
    called.
    """
    check = rubric.INITIALIZATION.result(max_score)
    if blocked(check, outcome):
        return check
    raw = outcome.result
    before, after = raw["before"], raw["after"]
    points = {"dims": 2, "Q": 3, "R": 4, "x": 4, "P": 4, "time": 3}
    scale = max_score / sum(points.values())
    got = 0.0
    if before["dim_x"] == 2 and before["dim_z"] == 1:
        got += points["dims"]
    else:
        check.say(
            f"The UKF has dim_x = {before['dim_x']}, dim_z = {before['dim_z']}; "
            "the state [z, ż] has 2 entries and the measurement [range] 1."
        )
    q = _array(before["Q"])
    used = _array(predicted_q)
    if (q is None or not np.any(q)) and used is not None:
        q = used  # set before each prediction: judged on what the predictions add
    if q is None or q.shape != (2, 2):
        check.say(f"Q must be a 2×2 matrix; it is {None if q is None else q.shape}.")
    elif not np.allclose(q, q.T) or np.min(np.linalg.eigvalsh((q + q.T) / 2)) < -1e-12:
        check.say("Q must be symmetric positive semi-definite.")
    elif not np.any(q):
        check.say(
            "Q is all zeros: the filter then trusts its model completely and stops "
            "listening to the sensor; keep the given process noise."
        )
    else:
        got += points["Q"]
    held = _size_one(after["R"]) if _array(after["R"]) is not None else _size_one(before["R"])
    if held is None:
        held = _size_one(before["R"])
    r_value = held
    if noise is not None and noise.passed and noise.value is not None:
        # The filter fuses with the R it passes to update(): that is its measurement noise.
        r_value = noise.value
        if held is None or abs(held - noise.value) > 1e-12 * (1 + abs(noise.value)):
            check.say(
                f"Your updates pass R = {noise.value:.3g} to update() and use it, but "
                "self.ukf.R is not set to it as the handout asks (Process noise and "
                "measurement noise): set self.ukf.R in initialize_ukf_matrices()."
            )
            got -= 1
    shown_r = _array(after["R"]) if _array(after["R"]) is not None else _array(before["R"])
    if r_value is None:
        shape = None if shown_r is None else shown_r.shape
        check.say(f"R must hold one number (the IR variance); it is {shape}.")
    elif not r_value > 0:
        check.say(f"R = {r_value:g}: a variance must be positive.")
    elif not PLAUSIBLE_R[0] <= r_value <= PLAUSIBLE_R[1]:
        if PLAUSIBLE_R[0] <= r_value**2 <= PLAUSIBLE_R[1]:
            check.say(
                f"R = {r_value:.4g} looks like a standard deviation: R is the variance "
                f"σ², here {r_value**2:.3g} m²."
            )
        else:
            check.say(
                f"R = {r_value:.4g} m² is not a plausible IR variance (expect "
                f"{PLAUSIBLE_R[0]:g} to {PLAUSIBLE_R[1]:g} m²): use your sample variance."
            )
    else:
        got += points["R"]
    if raw.get("error"):
        check.say(f"ir_data_callback raised on the first range reading: {raw['error']}.")
    x = _array(after["x"])
    first = FIRST_RANGE["range"]
    if x is not None and x.size == 2 and _close(x.ravel(), [first, 0.0], 1e-9):
        got += points["x"]
    else:
        shown = None if x is None else np.round(x.ravel(), 6).tolist()
        check.say(
            f"After the first range reading ({first} m) x should be [{first}, 0]; it is {shown}."
        )
    p = _array(after["P"])
    if p is None or p.shape != (2, 2):
        check.say("P must stay a 2×2 matrix.")
    elif r_value is not None and abs(p[0, 0] - r_value) <= 1e-12 + 1e-9 * abs(r_value):
        got += points["P"]
    else:
        check.say(
            f"After the first range reading P[0, 0] should be the IR variance R = "
            f"{r_value:.4g}; it is {p[0, 0]:.6g}."
            if r_value is not None
            else f"After the first range reading P[0, 0] should be the IR variance; it is "
            f"{p[0, 0]:.6g}."
        )
    calls = [c["call"] for c in after["calls"]]
    starts = calls.count("initialize_input_time")
    if starts == 1 or (starts == 0 and clock_started):
        got += points["time"]
    elif starts == 0:
        check.say(
            "The filter's clock is not started on the first range reading (call "
            "initialize_input_time() there), so the first prediction has no start time."
        )
    else:
        check.say(
            f"initialize_input_time() was called {starts} times on the first range reading; "
            "call it once."
        )
    if "predict" in calls or "update" in calls:
        check.say(
            "The first range reading should only initialise the filter, without a "
            "predict or update."
        )
        got -= 1
    check.score = round(max(0.0, got) * scale, 6)
    if check.passed:
        check.say(
            "Correct: 2×2 state, 1×1 measurement, Q and R sensible, x = [range, 0], "
            "P[0,0] = R and the clock started at the first reading."
        )
    return check


# -- the whole filter on scenarios -----------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """A canned flight: simulated deterministically, or a recorded log (``log``, the path of an
    LCM event log such as ``pidrone log import`` writes; its truth is what the log has on
    ``truth/state``, for a real flight the flight controller's own estimate)."""

    name: str
    profile: str
    seed: int
    duration: float
    log: str = ""


def flight(path: Path) -> Scenario:
    """A recorded flight as a scenario, named after its file."""
    return Scenario(f"flight {path.stem}", "", 0, 0.0, log=str(path.resolve()))


@dataclass
class ScenarioRun:
    """One scenario's student estimates next to ground truth and the reference filters."""

    scenario: Scenario
    truth: Any  # TruthTrack
    student: Any  # analytics.Track
    reference: dict[str, float | None]  # RMSE of ukf2d, ema and raw IR on the same flight
    error: str = ""
    log: tuple[str, ...] = ()
    publish_utimes: tuple[int, ...] = ()

    @functools.cached_property
    def residuals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times s, errors m, σ m) of the estimates that have truth."""
        t, err, sig = [], [], []
        for utime, z, var in zip(self.student.utime, self.student.z, self.student.var, strict=True):
            true_z = self.truth.at(utime)
            if true_z is not None and math.isfinite(z) and math.isfinite(var) and var > 0:
                t.append(utime / 1e6)
                err.append(z - true_z)
                sig.append(math.sqrt(var))
        return np.array(t), np.array(err), np.array(sig)


SCENARIOS = (
    Scenario("hover", "hover", 21, 20.0),
    Scenario("up-down", "up-down", 22, 20.0),
    Scenario("step", "step", 23, 21.0),
    Scenario("ir-dropout", "ir-dropout", 24, 20.0),
)
COVERAGE_BAND = (0.55, 0.80)
NEES_BAND = (0.5, 2.0)
STEP_SETTLE_S = 1.5
STEP_TOLERANCE_M = 0.03
DROPOUT_END_ERROR_M = 0.10
DROPOUT_RECOVERY_S = 0.5
DROPOUT_RECOVERED_M = 0.03


def _rmse(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(err**2))) if err.size else math.inf


def _finite(run: ScenarioRun) -> bool:
    values = [*run.student.z, *run.student.var]
    return (
        bool(values)
        and all(math.isfinite(v) for v in values)
        and all(v > 0 for v in run.student.var)
    )


def _ir_variance(runs: Iterable[ScenarioRun]) -> float | None:
    """The variance of the raw range readings about the truth, pooled over ``runs``."""
    squares = [r.reference["ir_raw"] ** 2 for r in runs if r.reference.get("ir_raw")]
    return float(np.mean(squares)) if squares else None


def _noise_against_flights(noise: MeasurementNoise | None, runs: list[ScenarioRun]) -> str:
    """A sentence comparing the filter's R with the readings' variance, when they are far
    apart (a factor of 3 or more); else empty."""
    measured = _ir_variance(runs)
    if noise is None or noise.value is None or noise.value <= 0 or not measured:
        return ""
    ratio = noise.value / measured
    if 1 / 3 < ratio < 3:
        return ""
    how = f"{1 / ratio:.0f}x smaller" if ratio < 1 else f"{ratio:.0f}x larger"
    return (
        f"R = {noise.value:.2g} is {how} than the IR variance of these flights, "
        f"{measured:.1e}: use the variance of your own sensor's readings."
    )


def check_scenarios(
    runs: list[ScenarioRun],
    loop_hz: float = 30.0,
    max_score: float = rubric.SCENARIOS.points,
    noise: MeasurementNoise | None = None,
    form: str = "callbacks",
) -> CheckResult:
    """The whole filter: accuracy, honest σ, NEES, against the EMA, steps and dropouts.

    ``form`` is the filter's structure (see :mod:`pidrone.grader.asynchronous`); a loop-form
    filter's scenarios ran its loop at ``loop_hz``, fast enough to see every reading, so that
    it is compared with references that fuse every reading. ``noise`` is the R its updates
    used, named when the σ it reports is dishonest.
    """
    check = rubric.SCENARIOS.result(max_score)
    if form == "loop":
        check.say(
            f"Your filter runs in start_loop(): the scenarios ran its loop at {loop_hz:g} Hz, "
            "so that it sees every range reading, as the reference filters do."
        )
    points = {
        "finite": 5,
        "accuracy": 6,
        "coverage": 6,
        "nees": 3,
        "ema": 3,
        "step": 4,
        "dropout": 3,
    }
    got = 0.0
    by_name = {run.scenario.name: run for run in runs}
    broken = [r for r in runs if r.error or not r.student.z or not _finite(r)]
    for run in broken:
        if run.error:
            check.say(f"{run.scenario.name}: {run.error}")
        elif not run.student.z:
            check.say(
                f"{run.scenario.name}: the filter published no estimate "
                "(is publish_current_state() called in the callbacks?)."
            )
        else:
            check.say(
                f"{run.scenario.name}: the filter published NaN, inf or a non-positive "
                "variance; check P stays positive definite (is Q or R zero?)."
            )
        for line in run.log[:2]:
            check.say(f"    {line}")
    if not broken:
        got += points["finite"]
    # Accuracy on the steady profiles, against the reference filter on the same flights.
    steady = [by_name[n] for n in ("hover", "up-down") if n in by_name and by_name[n] not in broken]
    accurate = 0
    for run in steady:
        _, err, _ = run.residuals
        rmse, ref = _rmse(err), run.reference.get("ukf2d") or math.inf
        bound = max(1.5 * ref, ref + 0.003)
        if rmse <= bound:
            accurate += 1
        else:
            check.say(
                f"{run.scenario.name}: RMSE {rmse * 1e3:.1f} mm against ground truth; the "
                f"reference filter gets {ref * 1e3:.1f} mm on the same flight (allowed "
                f"{bound * 1e3:.1f} mm)."
            )
    got += points["accuracy"] * accurate / 2
    # Honest sigma: coverage and NEES pooled over the steady profiles.
    if steady:
        err = np.concatenate([r.residuals[1] for r in steady])
        sig = np.concatenate([r.residuals[2] for r in steady])
        coverage = float(np.mean(np.abs(err) <= sig)) if err.size else 0.0
        nees = float(np.mean((err / sig) ** 2)) if err.size else math.inf
        cause = _noise_against_flights(noise, steady)
        if COVERAGE_BAND[0] <= coverage <= COVERAGE_BAND[1]:
            got += points["coverage"]
            check.say(f"{coverage * 100:.1f} % of errors inside ±1σ (target about 68 %).")
        elif coverage < COVERAGE_BAND[0]:
            check.say(
                f"Only {coverage * 100:.1f} % of errors are inside ±1σ (target about 68 %):"
                " the filter is overconfident. "
                + (cause or "Raise Q (accel_var), or check that R is the IR variance.")
            )
        else:
            check.say(
                f"{coverage * 100:.1f} % of errors are inside ±1σ (target about 68 %): "
                "σ overstates the error. " + (cause or "Lower Q, or check that R is not too large.")
            )
        if NEES_BAND[0] <= nees <= NEES_BAND[1]:
            got += points["nees"]
        else:
            check.say(
                f"Mean normalised error squared (NEES) is {nees:.2f}; a consistent "
                f"filter gives about 1 (allowed {NEES_BAND[0]} to {NEES_BAND[1]})."
            )
    # Better than the EMA where there is motion.
    run = by_name.get("up-down")
    if run and run not in broken:
        rmse, ema = _rmse(run.residuals[1]), run.reference.get("ema") or 0.0
        if rmse < ema:
            got += points["ema"]
        else:
            check.say(
                f"up-down: RMSE {rmse * 1e3:.1f} mm, no better than the EMA's "
                f"{ema * 1e3:.1f} mm: a tuned UKF should follow motion with less lag."
            )
    # Convergence after each step of the step profile.
    run = by_name.get("step")
    if run and run not in broken:
        t, err, _ = run.residuals  # t is scenario time: scenarios start at 0
        late = []
        for onset in np.arange(5.0, run.scenario.duration - 1e-9, 5.0):
            window = (t >= onset + STEP_SETTLE_S) & (t < onset + 5.0)
            if window.any() and np.max(np.abs(err[window])) > STEP_TOLERANCE_M:
                late.append(onset)
        if late:
            check.say(
                f"step: {STEP_SETTLE_S:g} s after the steps at t = "
                f"{', '.join(f'{s:g}' for s in late)} s the error is still over "
                f"{STEP_TOLERANCE_M * 100:g} cm: the filter converges too slowly "
                "(Q too small?) or not at all."
            )
        else:
            got += points["step"]
    # Through an IR dropout: σ grows, the estimate coasts, and recovers when readings return.
    run = by_name.get("ir-dropout")
    if run and run not in broken:
        got += points["dropout"] * _dropouts_ok(run, check, form)
    check.score = round(got * max_score / sum(points.values()), 6)
    if form != "loop":
        _publish_rate(runs, check)
    return check


def check_flights(runs: list[ScenarioRun]) -> CheckResult:
    """Recorded flights, reported and not scored: their reference is the flight controller's
    estimate, not ground truth, so no bound on the error is fair to hold a student to."""
    check = rubric.FLIGHTS.result()
    for run in runs:
        name = run.scenario.name
        if run.error or not run.student.z or not _finite(run):
            check.say(f"{name}: {run.error or 'no finite estimate was published.'}")
            continue
        _, err, sig = run.residuals
        if not err.size:
            check.say(f"{name}: the log has no reference altitude to compare with.")
            continue
        ukf, ema = run.reference.get("ukf2d"), run.reference.get("ema")
        check.say(
            f"{name}: RMSE {_rmse(err) * 1e3:.1f} mm against the flight controller's estimate "
            f"(the reference UKF {_mm(ukf)}, the EMA {_mm(ema)} on the same flight); "
            f"{float(np.mean(np.abs(err) <= sig)) * 100:.1f} % inside ±1σ."
        )
    return check


def _mm(rmse: float | None) -> str:
    return "–" if rmse is None or not math.isfinite(rmse) else f"{rmse * 1e3:.1f} mm"


def _growth_across(t: np.ndarray, sig: np.ndarray, start: float, end: float) -> str:
    """ ", σ hardly grew across the gap (...)" when the first estimate after a gap is barely
    less certain than the last one before it: a Q that does not grow with dt."""
    before, after = sig[t < start], sig[t >= end]
    if not before.size or not after.size or after[0] > 1.5 * before[-1]:
        return ""
    return (
        f": σ hardly grew across the {end - start:g} s gap ({before[-1] * 1e3:.1f} to "
        f"{after[0] * 1e3:.1f} mm), so the filter trusted its stale estimate; Q should grow "
        "with dt"
    )


def _dropouts_ok(run: ScenarioRun, check: CheckResult, form: str = "callbacks") -> float:
    """The share of the dropouts the filter came through: σ grew while it coasted on the IMU,
    it drifted little, and it recovered once readings returned. A loop-form filter that, as
    the handout's loop does, predicts only before updates does not coast at all: it is judged
    on its recovery, and told what a drone flying on it would see."""
    from pidrone.services.simulator import SimConfig

    windows = SimConfig(profile="ir-dropout", duration=run.scenario.duration).dropout_windows()
    t, err, sig = run.residuals  # scenario time: scenarios start at 0
    judged = [w for w in windows if w[1] + 1.5 < run.scenario.duration]
    good = 0
    still: list[str] = []
    for start, end in judged:
        inside = (t >= start) & (t < end)
        after = (t >= end + DROPOUT_RECOVERY_S) & (t < end + DROPOUT_RECOVERY_S + 1.0)
        if not after.any():
            check.say(
                f"ir-dropout: no estimate was published in the second after readings came "
                f"back at {end:g} s."
            )
            continue
        recovered = np.max(np.abs(err[after])) < DROPOUT_RECOVERED_M
        if not inside.any():
            frozen = form == "loop"
            if frozen:
                still.append(f"{start:g}–{end:g} s")
            else:
                check.say(
                    f"ir-dropout {start:g}–{end:g} s: the filter published nothing without "
                    "range readings; the IMU callback should keep predicting."
                )
            if not recovered:
                check.say(
                    f"ir-dropout: {DROPOUT_RECOVERY_S:g} s after readings came back at "
                    f"{end:g} s the error is still over {DROPOUT_RECOVERED_M * 100:g} cm"
                    + _growth_across(t, sig, start, end)
                    + "."
                )
            good += 1 if frozen and recovered else 0
            continue
        grew = sig[inside][-1] > 1.5 * sig[inside][0]
        coasted = abs(err[inside][-1]) < DROPOUT_END_ERROR_M
        if grew and coasted and recovered:
            good += 1
            continue
        if not grew:
            check.say(
                f"ir-dropout {start:g}–{end:g} s: σ did not grow without range readings; "
                "predictions should add Q (uncertainty grows with time)."
            )
        if not coasted:
            check.say(
                f"ir-dropout {start:g}–{end:g} s: the estimate drifted "
                f"{abs(err[inside][-1]) * 100:.1f} cm while coasting on the IMU."
            )
        if not recovered:
            check.say(
                f"ir-dropout: {DROPOUT_RECOVERY_S:g} s after readings came back at "
                f"{end:g} s the error is still over {DROPOUT_RECOVERED_M * 100:g} cm."
            )
    if still:
        check.say(
            f"ir-dropout {', '.join(still)}: your loop predicts only before updates, so "
            "without readings the estimate stood still (a drone flying on it sees a frozen "
            "altitude); judged on the recovery only."
        )
    return good / max(1, len(judged))


def _publish_rate(runs: list[ScenarioRun], check: CheckResult) -> None:
    """Say how often a callback-form filter published on the hover scenario."""
    run = next((r for r in runs if r.scenario.name == "hover" and r.publish_utimes), None)
    if run is None or len(run.publish_utimes) < 10:
        return
    gaps = np.diff(np.asarray(run.publish_utimes, dtype=float)) / 1e6
    rate = len(gaps) / max(1e-9, float(np.sum(gaps)))
    check.say(
        f"The filter runs on its callbacks and publishes {rate:.0f} estimates a second, one "
        "per sensor message."
    )
