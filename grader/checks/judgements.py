"""One judgement per quantity a filter chooses (R, the control input u, dt), made once from
what the filter did and quoted by every check that needs it, so that a report never judges
one number two ways.

* **R** as the updates used it, against the variance of the flights' own IR readings: right
  within a factor of 3; "looks like a standard deviation" only where it is close to the
  square root of that variance; else how many times too large or too small.
* **u**: the control input the predictions held, and which axis of the IMU's acceleration it
  was (a filter that keeps ``[ax, ay, az]`` and reads ``u[0]`` flies on the x axis).
* **dt**: a ``predict(dt=None)`` makes FilterPy fall back to the dt its constructor was given.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from pidrone.grader.checks.trace_reading import first_number, shown_argument

# A plausible IR/ToF range variance: σ between 1 mm and about 6 cm.
PLAUSIBLE_R = (1e-6, 4e-3)
R_FACTOR = 3.0  # R within this factor of the flights' variance is right
SIGMA_FACTOR = 1.5  # R within this factor of the flights' σ reads as a standard deviation


def flights_ir_variance(references: Iterable[Mapping[str, float | None]]) -> float | None:
    """The variance of the raw range readings about the truth, pooled over flights, from each
    flight's ``ir_raw`` RMSE (the reference summaries' ``{estimator: rmse}``)."""
    squares = [ir**2 for r in references if (ir := r.get("ir_raw")) and math.isfinite(ir)]
    return sum(squares) / len(squares) if squares else None


@dataclass(frozen=True)
class NoiseJudgement:
    """R as the filter's updates used it, judged once.

    ``verdict``: ``right`` (within :data:`R_FACTOR` of the flights' variance, or plausible when
    it is unknown), ``far`` (a plausible variance, but not these flights'), ``sigma`` (a
    standard deviation given as R), ``implausible``, ``not_positive`` or ``missing``.
    ``sentence`` says it (empty when right).
    """

    value: float | None
    flights: float | None
    verdict: str
    sentence: str

    @property
    def scores(self) -> bool:
        """Whether R earns its points at initialization: a plausible sensor variance."""
        return self.verdict in ("right", "far")


def judge_noise(value: float | None, flights: float | None) -> NoiseJudgement:
    """Judge R = ``value`` (m²) against ``flights``, the measured variance of the flights'
    readings (None when no flight was replayed)."""
    if value is None or not math.isfinite(value):
        return NoiseJudgement(
            value, flights, "missing", "R must hold one number (the IR variance)."
        )
    if value <= 0:
        return NoiseJudgement(
            value, flights, "not_positive", f"R = {value:g}: a variance must be positive."
        )
    plausible = PLAUSIBLE_R[0] <= value <= PLAUSIBLE_R[1]
    if flights is None or not math.isfinite(flights) or flights <= 0:
        if plausible:
            return NoiseJudgement(value, flights, "right", "")
        if PLAUSIBLE_R[0] <= value**2 <= PLAUSIBLE_R[1]:
            return NoiseJudgement(value, flights, "sigma", _as_sigma(value, value**2))
        return NoiseJudgement(
            value,
            flights,
            "implausible",
            f"R = {value:.3g} m² is not a plausible IR variance (expect {PLAUSIBLE_R[0]:g} to "
            f"{PLAUSIBLE_R[1]:g} m²): use your sample variance.",
        )
    ratio = value / flights
    if 1 / R_FACTOR < ratio < R_FACTOR:
        return NoiseJudgement(value, flights, "right", "")
    sigma = math.sqrt(flights)
    if 1 / SIGMA_FACTOR < value / sigma < SIGMA_FACTOR:
        return NoiseJudgement(value, flights, "sigma", _as_sigma(value, flights))
    how = f"{1 / ratio:.0f}x smaller" if ratio < 1 else f"{ratio:.0f}x larger"
    return NoiseJudgement(
        value,
        flights,
        "far" if plausible else "implausible",
        f"R = {value:.2g} m² is {how} than the variance of these flights' IR readings, "
        f"{flights:.1e} m²: R is the variance of the readings the filter fuses (your own "
        "sensor's sample variance, for your drone).",
    )


def _as_sigma(value: float, variance: float) -> str:
    return (
        f"R = {value:.3g} looks like a standard deviation: R is the variance σ², here about "
        f"{variance:.2g} m²."
    )


def noise_value(calls: Iterable[dict]) -> tuple[float | None, bool]:
    """(R of the first update, whether it was passed to ``update(R=...)``)."""
    for call in calls:
        if call.get("call") != "update":
            continue
        passed = call.get("R")
        used = passed if passed is not None else call.get("R_held")
        return (first_number(used) if isinstance(used, list) else None), passed is not None
    return None, False


# -- the control input ----------------------------------------------------------------------
AXES = ("x", "y", "z")


def vector_control(u: object, held: Iterable[float]) -> int | None:
    """The axis whose value a control input of three entries carries (2 for ``az``), when it
    is the IMU's whole acceleration ``[ax, ay, az]`` and its z entry is a value received."""
    if not isinstance(u, list) or len(u) != 3:
        return None
    az = first_number(u[2])
    return 2 if az is not None and any(abs(az - a) < 1e-9 for a in held) else None


def read_axis(outputs: list[dict], cases: list[dict]) -> int | None:
    """Which entry of a three-entry u ``state_transition_function`` reads as the vertical
    acceleration, from its outputs on :data:`pidrone.grader.checks.transition.AXIS_CASES` (None when
    it reads none of them alone, or raised)."""
    for axis in range(3):
        if all(
            _kinematics_match(out, case, axis) for out, case in zip(outputs, cases, strict=True)
        ):
            return axis
    return None


def _kinematics_match(out: dict, case: dict, axis: int) -> bool:
    ok = out.get("ok")
    if not isinstance(ok, dict) or "values" not in ok or len(ok["values"]) != 2:
        return False
    (z, v), dt, a = case["x"], case["dt"], case["u"][axis]
    want = (z + v * dt + 0.5 * a * dt * dt, v + a * dt)
    return all(abs(g - w) <= 1e-9 * (1 + abs(w)) for g, w in zip(ok["values"], want, strict=True))


def control_sentence(u: list, axis_read: int | None) -> str:
    """What to say of predictions that hold the IMU's whole acceleration vector."""
    read = (
        f" and your state_transition_function reads u[{axis_read}], the {AXES[axis_read]} axis"
        if axis_read is not None and axis_read != 2
        else ""
    )
    return (
        f"Your predictions pass u with three entries, [ax, ay, az] = {shown_argument(u)}"
        f"{read}: the model's control input is the vertical acceleration alone; keep u = "
        "np.array([data.linear_acceleration[2]])."
    )


# -- dt -------------------------------------------------------------------------------------
def dt_none_sentence(calls: Iterable[dict]) -> str:
    """A sentence for predictions made with ``dt=None`` (empty when there are none)."""
    fallbacks = [c for c in calls if c.get("call") == "predict" and c.get("dt") is None]
    if not fallbacks:
        return ""
    default = first_number(fallbacks[0].get("dt_default"))
    given = f", {default:g} s," if default is not None else ""
    return (
        f"{len(fallbacks)} prediction(s) passed dt=None: FilterPy then falls back to the dt "
        f"given to its constructor{given} whatever time has passed; pass the time since the "
        "last estimate."
    )
