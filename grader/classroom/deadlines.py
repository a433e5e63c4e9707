"""Deadlines of a batch: parsing them, judging a commit's lateness in started days, and the
late policies (which commit is graded, what lateness costs). Committer dates are what a clone
has, and a student can set them; GitHub's push times are not in a clone.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
from dataclasses import dataclass


def iso_time(text: str, example: str = "2026-03-01T23:59:00-05:00") -> dt.datetime:
    """An ISO 8601 date or time (a date is its midnight); without an offset it is the grading
    machine's local time. A word that is none is refused with ``example`` as the hint."""
    try:
        when = dt.datetime.fromisoformat(text.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"not an ISO 8601 time: {text!r} (e.g. {example})"
        ) from exc
    return when if when.tzinfo else when.astimezone()


def parse_deadline(text: str) -> dt.datetime:
    """``--deadline``: an ISO 8601 time (see :func:`iso_time`)."""
    return iso_time(text)


def is_late(commit_time: str, deadline: dt.datetime | None) -> str:
    """``yes``/``no``, or empty when there is no deadline or no commit time to judge."""
    when = _commit_time(commit_time)
    if deadline is None or when is None:
        return ""
    return "yes" if when > deadline else "no"


def days_late(commit_time: str, deadline: dt.datetime | None) -> int | None:
    """The started days from ``deadline`` to ``commit_time``, rounded up: a second late is
    one day, exactly 24 h late is one day, 24 h and a second is two; 0 when it is not late;
    None when there is nothing to judge."""
    when = _commit_time(commit_time)
    if deadline is None or when is None:
        return None
    seconds = (when - deadline).total_seconds()
    return max(0, math.ceil(seconds / 86400.0))


def _commit_time(text: str) -> dt.datetime | None:
    try:
        when = dt.datetime.fromisoformat(text)
    except ValueError:
        return None
    return when if when.tzinfo else when.astimezone()


@dataclass(frozen=True)
class LatePolicy:
    """Which commit of a late repository is graded, and what its lateness costs.

    ``last-before`` (the default, GitHub Classroom's convention)
        grade the last commit at or before the deadline (see
        :func:`pidrone.grader.classroom.gitfetch.last_commit_before`); later commits are not graded.
        A repository with no commit at or before the deadline scores 0, with the status
        ``no-commit-before-deadline``.
    ``latest``
        grade the last commit, whenever it was made, and mark it late: no points are taken.
    ``penalty:PCT``
        grade the last commit and take PCT % of its score per started day late (rounded
        up: a minute late costs a whole day), down to 0: ``penalty:10`` turns 80 points two
        days and an hour late into 80 x (1 - 0.3) = 56.
    """

    kind: str = "last-before"
    percent_per_day: float = 0.0

    def __str__(self) -> str:
        return f"penalty:{self.percent_per_day:g}" if self.kind == "penalty" else self.kind

    @property
    def grades_latest(self) -> bool:
        return self.kind != "last-before"

    def final_score(self, score: float, late_days: int | None) -> float:
        """The score a commit ``late_days`` started days late keeps under this policy."""
        if self.kind != "penalty" or not late_days:
            return score
        kept = max(0.0, 1.0 - self.percent_per_day / 100.0 * late_days)
        return round(score * kept, 4)


def parse_late_policy(text: str) -> LatePolicy:
    """``last-before``, ``latest`` or ``penalty:PCT`` (0 < PCT <= 100, % per started day)."""
    word = text.strip().lower()
    if word in ("last-before", "latest"):
        return LatePolicy(word)
    kind, sep, pct = word.partition(":")
    if kind == "penalty" and sep:
        try:
            percent = float(pct)
        except ValueError:
            percent = math.nan
        if 0 < percent <= 100:
            return LatePolicy("penalty", percent)
    raise argparse.ArgumentTypeError(
        f"not a late policy: {text!r} (last-before, latest, or penalty:PCT with PCT the "
        "percent of the score taken per started day late, e.g. penalty:10)"
    )
