"""How a 7-D estimate compares with the simulator's 7-D truth: per state and as a whole.

A 7-D estimator (``state_t`` with n = 7, ``[x, y, z, ẋ, ẏ, ż, ψ]``: ``interfaces/states.py``)
is scored against ``truth/state7d`` (``ground_truth_7d_t``) at each estimate's header time
(exact when a truth sample has that time, as the simulator stamps one before every reading;
else linear between its neighbours, the yaw the short way round):

* per state, the RMSE and the share of errors inside ±1σ (σ = √P_ii); a yaw error is wrapped to
  [-π, π) first, so a yaw of 3.1 against a truth of -3.1 is 0.08 rad off, not 6.2;
* as a whole, the NEES eᵀ P⁻¹ e of each estimate. Of a consistent filter it is χ² with 7
  degrees of freedom: its mean is 7, and 95 % of the steps lie in the two-sided 95 % band of
  χ²(7), [1.69, 16.01]. The steps of one run are strongly correlated, so the band is for the
  share of steps, not for the mean (the band of a mean of N independent samples, ever narrower
  with N, would need N independent runs).

The summary a replay adds (``pidrone replay --estimators ukf7d --summary S``), one entry per
7-D estimator, only when one published a 7-D state (a 2-D run's summary has no such key)::

    "states_7d": {"ukf7d": {
        "count": n,                      estimates with truth at their time
        "rmse": {"x": m, "y": m, "z": m, "x_dot": m/s, "y_dot": m/s, "z_dot": m/s, "yaw": rad},
        "coverage_1sigma": {"x": share, ...},        null for a state whose σ is ever 0
        "nees": {"mean": f, "dof": 7, "band_95": [lo, hi], "inside_band": share, "count": n}}}

The NEES skips an estimate whose covariance cannot be inverted (its ``count`` says how many it
took); every figure is null when there is nothing to take it over.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from typing import Any

import numpy as np
from scipy.stats import chi2

from pidrone.interfaces import DecodeError, decode, ground_truth_7d_t, state_t
from pidrone.interfaces.frames import wrap_angle
from pidrone.interfaces.keys import Kind, parse
from pidrone.interfaces.states import STATE_7D, YAW, truth_7d_vector

DOF = len(STATE_7D)
BAND_PROBABILITY = 0.95


def nees_band(dof: int = DOF, probability: float = BAND_PROBABILITY) -> tuple[float, float]:
    """The two-sided ``probability`` band of χ²(``dof``): where that share of a consistent
    filter's NEES lies. ``nees_band()`` is (1.690, 16.013).

    >>> [round(v, 3) for v in nees_band()]
    [1.69, 16.013]
    """
    tail = (1.0 - probability) / 2
    return float(chi2.ppf(tail, dof)), float(chi2.ppf(1.0 - tail, dof))


def _wrapped(angles: np.ndarray) -> np.ndarray:
    return np.array([wrap_angle(float(a)) for a in angles])


class Truth7dTrack:
    """The 7-D truth over time, looked up at any estimate's header time."""

    def __init__(self) -> None:
        self._samples: dict[int, np.ndarray] = {}

    def add(self, utime: int, state: np.ndarray) -> None:
        self._samples.setdefault(utime, state)

    def __len__(self) -> int:
        return len(self._samples)

    def at(self, utimes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(truth (k, 7), mask (len(utimes),)): the truth at those of ``utimes`` inside the
        track (``mask`` true), exact at a sample's time, else linear between its neighbours."""
        if not self._samples:
            return np.zeros((0, DOF)), np.zeros(len(utimes), dtype=bool)
        times = np.array(sorted(self._samples), dtype=np.int64)
        states = np.array([self._samples[int(t)] for t in times])
        i = np.searchsorted(times, utimes)
        exact = (i < len(times)) & (times[np.minimum(i, len(times) - 1)] == utimes)
        inside = exact | ((i > 0) & (i < len(times)))
        i, u = i[inside], utimes[inside]
        hit = exact[inside]
        after = np.minimum(i, len(times) - 1)
        before = np.where(hit, after, i - 1)
        t0, t1 = times[before], times[after]
        span = np.where(t1 > t0, t1 - t0, 1)
        w = np.where(hit, 0.0, (u - t0) / span)[:, None]
        s0, s1 = states[before], states[after]
        step = s1 - s0
        step[:, YAW] = _wrapped(step[:, YAW])  # the yaw the short way round
        truth = s0 + w * step
        truth[:, YAW] = _wrapped(truth[:, YAW])
        return truth, inside


class Track7d:
    """One 7-D estimator's estimates: header times (µs), means (7,) and covariances (7, 7)."""

    def __init__(self) -> None:
        self.utime: list[int] = []
        self.mean: list[list[float]] = []
        self.cov: list[list[list[float]]] = []

    def add(self, msg: state_t) -> None:
        mean, cov = list(msg.mean), [list(row) for row in msg.covariance]
        if len(mean) != DOF or len(cov) != DOF or any(len(row) != DOF for row in cov):
            return  # n says 7, the arrays disagree: no estimate to score
        self.utime.append(int(msg.header.utime))
        self.mean.append(mean)
        self.cov.append(cov)


def _share(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if values.size else None


def score_7d(track: Track7d, truth: Truth7dTrack) -> dict[str, Any]:
    """RMSE and ±1σ coverage per state, and the NEES, of ``track`` against ``truth``."""
    band = nees_band()
    empty = {
        "count": 0,
        "rmse": dict.fromkeys(STATE_7D),
        "coverage_1sigma": dict.fromkeys(STATE_7D),
        "nees": {"mean": None, "dof": DOF, "band_95": list(band), "inside_band": None, "count": 0},
    }
    if not track.utime:
        return empty
    utimes = np.array(track.utime, dtype=np.int64)
    true, inside = truth.at(utimes)
    means = np.array(track.mean)[inside]
    covs = np.array(track.cov)[inside]
    finite = np.all(np.isfinite(means), axis=1) & np.all(np.isfinite(covs), axis=(1, 2))
    means, covs, true = means[finite], covs[finite], true[finite]
    if not len(means):
        return empty
    err = means - true
    err[:, YAW] = _wrapped(err[:, YAW])
    var = np.diagonal(covs, axis1=1, axis2=2)
    sigma = np.sqrt(np.clip(var, 0.0, None))
    rmse = np.sqrt(np.mean(err**2, axis=0))
    inside_1sigma = np.abs(err) <= sigma
    coverage = {
        name: (float(np.mean(inside_1sigma[:, i])) if np.all(sigma[:, i] > 0) else None)
        for i, name in enumerate(STATE_7D)
    }
    nees = _nees(err, covs)
    return {
        "count": len(err),
        "rmse": {name: float(rmse[i]) for i, name in enumerate(STATE_7D)},
        "coverage_1sigma": coverage,
        "nees": {
            "mean": float(np.mean(nees)) if nees.size else None,
            "dof": DOF,
            "band_95": list(band),
            "inside_band": _share((nees >= band[0]) & (nees <= band[1])),
            "count": int(nees.size),
        },
    }


def _nees(err: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """eᵀ P⁻¹ e of each row of ``err``, skipping a P that cannot be inverted."""
    try:
        solved = np.linalg.solve(covs, err[:, :, None])[:, :, 0]
        values = np.einsum("ij,ij->i", err, solved)
    except np.linalg.LinAlgError:  # one singular P: each on its own
        values = np.array([_one_nees(e, p) for e, p in zip(err, covs, strict=True)])
    return values[np.isfinite(values)]


def _one_nees(err: np.ndarray, cov: np.ndarray) -> float:
    try:
        return float(err @ np.linalg.solve(cov, err))
    except np.linalg.LinAlgError:
        return math.nan


class Collector7d:
    """The 7-D truth and the 7-D estimates of a run, from its raw messages."""

    def __init__(self) -> None:
        self.truth = Truth7dTrack()
        self.estimators: dict[str, Track7d] = defaultdict(Track7d)
        self.rejected = 0

    def add(self, key: str, payload: bytes) -> None:
        parsed = parse(key)
        if parsed is None or parsed.kind not in (Kind.TRUTH_7D, Kind.STATE):
            return
        try:
            if parsed.kind == Kind.TRUTH_7D:
                truth = decode(payload, ground_truth_7d_t, key)
                vector = truth_7d_vector(truth)
                if np.all(np.isfinite(vector)):
                    self.truth.add(int(truth.header.utime), vector)
                return
            msg = decode(payload, state_t, key)
        except DecodeError:
            self.rejected += 1
            return
        if msg.n == DOF:
            self.estimators[parsed.name].add(msg)

    def summary(self) -> dict[str, dict[str, Any]]:
        """Each 7-D estimator's scores (``score_7d``), by name."""
        return {name: score_7d(t, self.truth) for name, t in sorted(self.estimators.items())}


def replay_summary(
    inputs: Iterable[tuple[int, str, bytes]], outputs: Iterable[tuple[int, str, bytes]]
) -> dict[str, Any]:
    """``{"states_7d": ...}`` of a replay: the 7-D truth of its ``inputs`` against the 7-D
    states among its ``outputs`` (what the estimators it ran published); ``{}`` when none
    published one, so that the summary of a 2-D replay stays what it was."""
    collector = Collector7d()
    for _, key, payload in outputs:
        collector.add(key, payload)
    if not collector.estimators:
        return {}
    for _, key, payload in inputs:
        if key.endswith(Kind.TRUTH_7D):
            collector.add(key, payload)
    return {"states_7d": collector.summary()}
