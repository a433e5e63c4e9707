"""The checks of the whole filter on replayed flights: the scored check on the canned
scenarios (accuracy against the reference filter, honest σ, NEES, the EMA, steps and dropouts),
and the unscored report on recorded flights.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pidrone.grader.checks import rubric
from pidrone.grader.checks.judgements import NoiseJudgement, flights_ir_variance, judge_noise
from pidrone.grader.results import CheckResult
from pidrone.grader.scenarios import ScenarioRun

if TYPE_CHECKING:
    from pidrone.grader.checks.asynchronous import MeasurementNoise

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


def check_scenarios(
    runs: list[ScenarioRun],
    loop_hz: float = 30.0,
    max_score: float = rubric.SCENARIOS.points,
    noise: MeasurementNoise | None = None,
    form: str = "callbacks",
    r_judgement: NoiseJudgement | None = None,
    explained_by: str = "",
    refuses: bool = False,
) -> CheckResult:
    """The whole filter: accuracy, honest σ, NEES, against the EMA, steps and dropouts.

    ``form`` is the filter's structure (see :mod:`pidrone.grader.checks.asynchronous`); a loop-form
    filter's scenarios ran its loop at ``loop_hz``, fast enough to see every reading, so that
    it is compared with references that fuse every reading. ``r_judgement`` is the report's
    one judgement of R (else R is judged here from ``noise``, the R its updates used, against
    these flights), named when the σ it reports is dishonest. ``explained_by`` names a cause
    an earlier check found (a wrong model) that explains a dishonest σ: it is said instead of
    advice of this check's own. ``refuses``: the loop fuses its last reading again on every
    tick (from the loop trace), the cause of what the dropouts show.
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
        if r_judgement is None and noise is not None:
            r_judgement = judge_noise(noise.value, flights_ir_variance(r.reference for r in steady))
        cause = f"{explained_by} explains it." if explained_by else ""
        if not cause and r_judgement is not None and r_judgement.verdict != "right":
            cause = r_judgement.sentence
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
    flight = by_name.get("up-down")
    if flight and flight not in broken:
        rmse, ema = _rmse(flight.residuals[1]), flight.reference.get("ema") or 0.0
        if rmse < ema:
            got += points["ema"]
        else:
            check.say(
                f"up-down: RMSE {rmse * 1e3:.1f} mm, no better than the EMA's "
                f"{ema * 1e3:.1f} mm: a tuned UKF should follow motion with less lag."
            )
    # Convergence after each step of the step profile.
    flight = by_name.get("step")
    if flight and flight not in broken:
        t, err, _ = flight.residuals  # t is scenario time: scenarios start at 0
        late = []
        for onset in np.arange(5.0, flight.scenario.duration - 1e-9, 5.0):
            window = (t >= onset + STEP_SETTLE_S) & (t < onset + 5.0)
            if window.any() and np.max(np.abs(err[window])) > STEP_TOLERANCE_M:
                late.append(onset)
        if late:
            check.say(
                f"step: {STEP_SETTLE_S:g} s after the steps at t = "
                f"{', '.join(f'{s:g}' for s in late)} s the error is still over "
                f"{STEP_TOLERANCE_M * 100:g} cm"
                + (
                    f": {explained_by[0].lower()}{explained_by[1:]} explains it."
                    if explained_by
                    else ": the filter converges too slowly (Q too small?) or not at all."
                )
            )
        else:
            got += points["step"]
    # Through an IR dropout: σ grows, the estimate coasts, and recovers when readings return.
    flight = by_name.get("ir-dropout")
    if flight and flight not in broken:
        got += points["dropout"] * _dropouts_ok(flight, check, form, refuses)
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


def _growth_across(
    t: np.ndarray, sig: np.ndarray, start: float, end: float, err: np.ndarray | None = None
) -> str:
    """ ", σ hardly grew across the gap (...)" when the first estimate after a gap is barely
    less certain than the last one before it: a Q that does not grow with dt."""
    before, after = sig[t < start], sig[t >= end]
    if not before.size or not after.size or after[0] > 1.5 * before[-1]:
        return ""
    if err is not None and abs(err[t >= end][0]) <= after[0]:
        return ""  # its σ covered the stale estimate's error: it did not trust it too much
    return (
        f": σ hardly grew across the {end - start:g} s gap ({before[-1] * 1e3:.1f} to "
        f"{after[0] * 1e3:.1f} mm), so the filter trusted its stale estimate; Q should grow "
        "with dt"
    )


def _dropouts_ok(
    run: ScenarioRun, check: CheckResult, form: str = "callbacks", refuses: bool = False
) -> float:
    """The share of the dropouts the filter came through: σ grew while it coasted on the IMU,
    it drifted little, and it recovered once readings returned. A loop-form filter that, as
    the handout's loop does, predicts only before updates does not coast at all: it is judged
    on its recovery, and told what a drone flying on it would see. One that ``refuses`` (fuses
    its last reading again on every tick, as the loop trace showed) is told that cause once."""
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
                    + _growth_across(t, sig, start, end, err)
                    + "."
                )
            good += 1 if frozen and recovered else 0
            continue
        grew = sig[inside][-1] > 1.5 * sig[inside][0]
        coasted = abs(err[inside][-1]) < DROPOUT_END_ERROR_M
        if grew and coasted and recovered:
            good += 1
            continue
        if refuses:
            continue  # one sentence below names the cause of every window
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
    if refuses and judged:
        check.say(
            f"ir-dropout: your loop fuses its last reading again on every tick, so through "
            f"each gap in the readings ({', '.join(f'{a:g}–{b:g} s' for a, b in judged)}) the "
            "estimate was pinned to the last reading instead of coasting on the IMU: fuse a "
            "reading once, when it is new."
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
