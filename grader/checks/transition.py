"""The check of the transition function: its outputs on canned states, inputs and time steps
against the reference model's kinematics in ``pidrone.services.ukf2d``, computed here in the
parent, never in the sandbox; a wrong function is fitted per time step to name what differs.
"""

from __future__ import annotations

import numpy as np

from pidrone.grader.checks import rubric
from pidrone.grader.checks.task_outcome import blocked, close, returned_none, unfinished
from pidrone.grader.results import CheckResult
from pidrone.grader.sandbox.outcome import Outcome
from pidrone.services import ukf2d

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


# Inputs with the IMU's whole acceleration [ax, ay, az] as u, each axis its own value: not
# scored here, they tell which entry a filter that keeps the whole vector reads (judgements).
AXIS_CASES = [
    {"x": [0.5, 0.2], "dt": 0.1, "u": [0.7, -1.3, 2.9]},
    {"x": [1.0, -0.4], "dt": 0.05, "u": [-2.1, 0.6, 1.7]},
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
    if returned_none(results):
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
    if not all(np.all(np.isfinite(v)) for v in values):
        check.say(
            "state_transition_function returns values that are not finite numbers (NaN or "
            "infinite) on ordinary inputs: a division by dt or by zero?"
        )
        return check
    exact = all(
        close(v, ukf2d.transition(np.array(c["x"]), c["dt"], np.array(c["u"])))
        for v, c in zip(values, cases, strict=True)
    )
    simple = all(
        close(v, handout_form(c["x"], c["dt"], c["u"])) for v, c in zip(values, cases, strict=True)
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
    if any(not close(v, c["x"]) for c, v in zero_dt):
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
