"""A flight's readings as a scenario: the IMU paired with the attitude, the range (the
downward rangefinder or the barometric altitude) and the flight controller's estimate moved
to the range's zero, as the time-ordered events of an LCM log that ``pidrone replay`` and
the grader run estimators on; and that log written whole or not at all."""

from __future__ import annotations

import bisect
import math
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pidrone.interfaces import Keys, encode, ground_truth_t, range_t
from pidrone.interfaces.eventlog import Event, EventLogWriter
from pidrone.interfaces.keys import sanitize_chunk
from pidrone.services.estimator_base import MAX_RANGE_M
from pidrone.services.hardware.mavlink_imu import (
    ATTITUDE,
    ATTITUDE_MAX_AGE_US,
    IMU_TYPES,
    NO_CALIBRATION,
    BadSample,
    BodySample,
    ImuCalibration,
    imu_from_sample,
)
from pidrone.services.tools.flightlog.dataflash import read_dataflash
from pidrone.services.tools.flightlog.series import (
    DATAFLASH,
    FORMAT_NAMES,
    REFERENCE_FIELDS,
    TLOG,
    FlightSeries,
    LogImportError,
    RangeReading,
    detect_format,
)
from pidrone.services.tools.flightlog.tlog import read_tlog

RANGEFINDER, BARO = "rangefinder", "baro"
RANGE_SOURCES = ("auto", RANGEFINDER, BARO)
FRAME_RANGEFINDER = "range_sensor"  # the sensor's own (slant) range, as ir_driver calls it
FRAME_BARO = "baro_relative"
FRAME_REFERENCE = "fc_estimate"
# A barometric "range" may go below its zero; the band is what the estimators accept at all.
BARO_BAND_M = (-MAX_RANGE_M, MAX_RANGE_M)

ALIGN_WINDOW_US = 2_000_000  # the reference's zero is matched to the range's over 2 s


# -- reading either kind of log -------------------------------------------------------------
def read_log(path: Path) -> FlightSeries:
    """Everything ``build_scenario`` needs from the log at ``path``."""
    path = Path(path)
    return read_tlog(path) if detect_format(path) == TLOG else read_dataflash(path)


# -- from readings to a scenario -------------------------------------------------------------
@dataclass(frozen=True)
class ImportOptions:
    """How to turn a log into a scenario (the command's flags)."""

    drone: str
    range_source: str = "auto"  # auto, rangefinder, baro
    start_s: float | None = None  # seconds after the log's start
    end_s: float | None = None
    calibration: ImuCalibration = NO_CALIBRATION


@dataclass(frozen=True)
class StreamSummary:
    key: str
    type_name: str
    count: int
    rate_hz: float
    source: str


@dataclass
class ImportResult:
    """A scenario's events, and what went into them."""

    events: list[Event]
    log: Path
    log_format: str
    drone: str
    streams: list[StreamSummary]
    range_kind: str  # RANGEFINDER or BARO
    reference_offset_m: float | None  # added to the FC's estimate to share the range's zero
    residual_m: tuple[float, float] | None  # mean, std of range − reference
    messages: Counter[str]
    skipped: dict[str, int]
    reboots: int
    notes: list[str]

    @property
    def duration_s(self) -> float:
        return (self.events[-1][0] - self.events[0][0]) / 1e6 if self.events else 0.0

    def summary_lines(self, out: Path | None = None) -> list[str]:
        """What the command prints: sources, counts, rates, what was skipped."""
        where = f" into {out}" if out is not None else ""
        lines = [
            f"imported {self.log} ({FORMAT_NAMES[self.log_format]}){where}: "
            f"{self.duration_s:.1f} s of flight as drone {self.drone!r}"
        ]
        width = max(len(s.key) for s in self.streams)
        for s in self.streams:
            lines.append(
                f"  {s.key:<{width}}  {s.type_name:<14} {s.count:>7}  {s.rate_hz:6.1f} Hz  "
                f"{s.source}"
            )
        if self.residual_m is not None:
            mean, std = self.residual_m
            lines.append(f"  range − reference: mean {mean:+.3f} m, σ {std:.3f} m")
        read = ", ".join(f"{kind} {n}" for kind, n in sorted(self.messages.items()))
        lines.append(f"  messages read: {read}")
        skipped = [f"{n} {what}" for what, n in self.skipped.items() if n]
        if skipped:
            lines.append(f"  skipped: {'; '.join(skipped)}")
        if self.reboots:
            lines.append(
                f"  the flight controller's clock restarted {self.reboots} time(s) (a reboot): "
                "its times continue after the gap"
            )
        lines.extend(f"  note: {note}" for note in self.notes)
        return lines


@dataclass
class _RangeTrack:
    kind: str
    source: str
    frame_id: str
    rows: list[RangeReading]
    invalid: int = 0


def _choose_imu(series: FlightSeries) -> tuple[str, list[tuple[int, BodySample]]]:
    """The IMU message with the most samples (the preferred one on a tie)."""
    preference = (*IMU_TYPES, "IMU")
    present = [(len(rows), -preference.index(kind), kind) for kind, rows in series.imu.items()]
    if not present:
        looked_for = "IMU with ATT" if series.log_format == DATAFLASH else ", ".join(IMU_TYPES)
        raise LogImportError(f"no IMU data (looked for {looked_for})")
    kind = max(present)[2]
    return kind, sorted(series.imu[kind], key=lambda row: row[0])


def _pair_with_attitude(
    imu_rows: list[tuple[int, BodySample]], attitude: list[tuple[int, tuple[float, float, float]]]
) -> tuple[list[tuple[int, BodySample, tuple[float, float, float]]], int]:
    """Each IMU sample with the attitude nearest in time, at most 0.5 s away (the live bridge
    takes the latest one received; a whole log can look both ways)."""
    attitude = sorted(attitude, key=lambda row: row[0])
    times = [t for t, _ in attitude]
    paired, lonely = [], 0
    for utime, sample in imu_rows:
        i = bisect.bisect_left(times, utime)
        near = [j for j in (i - 1, i) if 0 <= j < len(times)]
        best = min(near, key=lambda j: abs(times[j] - utime), default=None)
        if best is None or abs(times[best] - utime) > ATTITUDE_MAX_AGE_US:
            lonely += 1
            continue
        paired.append((utime, sample, attitude[best][1]))
    return paired, lonely


def _choose_range(series: FlightSeries, wanted: str) -> _RangeTrack:
    downward = {
        sensor: rows
        for sensor, rows in sorted(series.rangefinders.items())
        if any(r.valid for r in rows)
    }
    if wanted in ("auto", RANGEFINDER) and downward:
        sensor, rows = next(iter(downward.items()))
        valid = sorted((r for r in rows if r.valid), key=lambda r: r.utime)
        name = "id" if series.log_format == TLOG else "instance"
        return _RangeTrack(
            RANGEFINDER,
            f"rangefinder: {series.rangefinder_message} {name} {sensor}, downward",
            FRAME_RANGEFINDER,
            valid,
            invalid=len(rows) - len(valid),
        )
    if wanted == RANGEFINDER:
        message = "RFND" if series.log_format == DATAFLASH else "DISTANCE_SENSOR"
        raise LogImportError(
            f"no downward rangefinder readings ({message} facing down with a valid return); "
            "use --range-source baro or auto"
        )
    if not series.baro:
        message = "BARO" if series.log_format == DATAFLASH else "SCALED_PRESSURE"
        if wanted == BARO:
            raise LogImportError(
                f"no barometer ({message}); use --range-source rangefinder or auto"
            )
        raise LogImportError(
            f"neither a downward rangefinder nor a barometer ({message}): nothing to use as "
            "the range"
        )
    baro = sorted(series.baro, key=lambda row: row[0])
    zero = baro[0][1]
    low, high = BARO_BAND_M
    rows = [RangeReading(t, altitude - zero, low, high, True) for t, altitude in baro]
    return _RangeTrack(
        BARO,
        f"barometric altitude relative to the first sample: {series.baro_message}",
        FRAME_BARO,
        rows,
    )


def _derivative(utimes: np.ndarray, values: np.ndarray) -> np.ndarray:
    """d values / dt (per second) by finite differences; 0 where it cannot be formed."""
    if len(values) < 2:
        return np.zeros(len(values))
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.gradient(values, utimes / 1e6)
    return np.where(np.isfinite(slope), slope, 0.0)


def _choose_reference(series: FlightSeries) -> tuple[str, np.ndarray] | None:
    """The FC's estimate as an (n, 4) array of utime, z, ż, z̈ (z up), from the first message in
    ``reference_order`` the log holds; ż is derived from z where the message has none."""
    for name in series.reference_order:
        rows = series.references.get(name, [])
        rows = _strictly_increasing(sorted(rows, key=lambda r: r.utime))[0]
        if len(rows) < 2:
            continue
        utimes = np.array([r.utime for r in rows], dtype=float)
        z = np.array([r.z for r in rows])
        if any(r.z_dot is None for r in rows):
            z_dot = _derivative(utimes, z)
        else:
            z_dot = np.array([r.z_dot for r in rows], dtype=float)
        track = np.column_stack([utimes, z, z_dot, _derivative(utimes, z_dot)])
        return f"FC estimate: {name} ({REFERENCE_FIELDS[name]})", track
    return None


def _reference_at(track: np.ndarray, utimes: np.ndarray) -> np.ndarray:
    """The reference's z at ``utimes``, linear between samples; NaN outside its span."""
    return np.interp(utimes, track[:, 0], track[:, 1], left=math.nan, right=math.nan)


def _zero_offset(ranges: list[RangeReading], track: np.ndarray) -> float | None:
    """What to add to the reference so that it reads as the range does over the first
    ``ALIGN_WINDOW_US`` they share (the median difference: a few bad readings do not move it)."""
    utimes = np.array([r.utime for r in ranges], dtype=float)
    values = np.array([r.range for r in ranges])
    reference = _reference_at(track, utimes)
    shared = np.isfinite(reference)
    if not shared.any():
        return None
    first = utimes[shared][0]
    window = shared & (utimes <= first + ALIGN_WINDOW_US)
    return float(np.median(values[window] - reference[window]))


def _residual(ranges: list[RangeReading], track: np.ndarray) -> tuple[float, float] | None:
    utimes = np.array([r.utime for r in ranges], dtype=float)
    diff = np.array([r.range for r in ranges]) - _reference_at(track, utimes)
    diff = diff[np.isfinite(diff)]
    return (float(diff.mean()), float(diff.std())) if len(diff) > 1 else None


Row = Any  # a tuple whose first item is the header time (µs)


def _strictly_increasing(rows: list[Row]) -> tuple[list[Row], int]:
    """``rows`` (sorted by time) without the repeats of a time already seen, and their count:
    a log can hold a frame twice (two links, two recorders), and dt = 0 carries nothing."""
    kept: list[Row] = []
    for row in rows:
        if kept and row[0] <= kept[-1][0]:
            continue
        kept.append(row)
    return kept, len(rows) - len(kept)


def _in_window(rows: list[Row], low: float, high: float) -> list[Row]:
    return [row for row in rows if low <= row[0] <= high]


def _range_msg(reading: RangeReading, seq: int, frame_id: str) -> range_t:
    msg = range_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = reading.utime, seq, frame_id
    msg.range, msg.min_range, msg.max_range = reading.range, reading.min_range, reading.max_range
    return msg


def _truth_msg(row: np.ndarray, seq: int) -> ground_truth_t:
    msg = ground_truth_t()
    msg.header.utime, msg.header.seq, msg.header.frame_id = int(row[0]), seq, FRAME_REFERENCE
    msg.z, msg.z_dot, msg.z_ddot = float(row[1]), float(row[2]), float(row[3])
    return msg


def _rate(utimes: list[int]) -> float:
    span = (utimes[-1] - utimes[0]) / 1e6 if len(utimes) > 1 else 0.0
    return (len(utimes) - 1) / span if span > 0 else 0.0


def build_scenario(series: FlightSeries, options: ImportOptions, log: Path) -> ImportResult:
    """The events of the scenario (sorted by time; truth first on a tie, as the simulator
    writes them) and a summary. ``LogImportError``, naming ``log``, when it cannot make one."""
    try:
        return _build(series, options, log)
    except LogImportError as exc:
        raise LogImportError(f"{log}: {exc}") from None


def _build(series: FlightSeries, options: ImportOptions, log: Path) -> ImportResult:
    keys = Keys(options.drone)
    imu_kind, imu_rows = _choose_imu(series)
    attitude_kind = "ATT" if series.log_format == DATAFLASH else ATTITUDE
    paired, lonely = _pair_with_attitude(imu_rows, series.attitude)
    if not paired:
        raise LogImportError(
            f"no {imu_kind} sample has an attitude ({attitude_kind}) within "
            f"{ATTITUDE_MAX_AGE_US / 1e6:g} s: cannot turn the IMU into the world frame"
        )
    ranges = _choose_range(series, options.range_source)
    reference = _choose_reference(series)
    offset = residual = None
    notes = list(series.notes)
    truth_rows: list[np.ndarray] = []
    if reference is None:
        notes.append("the log holds no altitude estimate of the flight controller: no reference")
    else:
        track = reference[1].copy()
        offset = _zero_offset(ranges.rows, track)
        if offset is None:
            notes.append("the reference and the range never overlap: the reference is not moved")
        track[:, 1] += offset or 0.0
        residual = _residual(ranges.rows, track)
        truth_rows = list(track)

    imu_rows_kept, imu_repeats = _strictly_increasing(paired)
    range_rows, range_repeats = _strictly_increasing(ranges.rows)
    truth_rows, truth_repeats = _strictly_increasing(truth_rows)
    start = min(rows[0][0] for rows in (imu_rows_kept, range_rows, truth_rows) if rows)
    max_time = max(rows[-1][0] for rows in (imu_rows_kept, range_rows, truth_rows) if rows)
    low = start + (options.start_s or 0.0) * 1e6
    high = math.inf if options.end_s is None else start + options.end_s * 1e6
    imu_rows_kept = _in_window(imu_rows_kept, low, high)
    range_rows = _in_window(range_rows, low, high)
    truth_rows = _in_window(truth_rows, low, high)
    if not imu_rows_kept:
        raise LogImportError(
            f"no IMU data between --start and --end (the log starts at FC time "
            f"{start / 1e6:.1f} s and lasts {(max_time - start) / 1e6:.1f} s)"
        )

    calibration = options.calibration
    # (utime, order on a tie, key, payload): encoded at once, a long log holds many
    streams: list[tuple[int, int, str, bytes]] = []
    for seq, row in enumerate(truth_rows):
        streams.append((int(row[0]), 0, keys.truth, encode(_truth_msg(row, seq))))
    bad_imu = 0
    for seq, (utime, sample, attitude) in enumerate(imu_rows_kept):
        try:
            msg = imu_from_sample(sample, attitude, calibration, utime, seq)
        except BadSample:
            bad_imu += 1
            continue
        streams.append((utime, 1, keys.imu, encode(msg)))
    for seq, reading in enumerate(range_rows):
        ranged = _range_msg(reading, seq, ranges.frame_id)
        streams.append((reading.utime, 2, keys.range, encode(ranged)))
    streams.sort(key=lambda item: (item[0], item[1]))
    events = [(utime, key, payload) for utime, _, key, payload in streams]
    del streams

    times: dict[str, list[int]] = {keys.imu: [], keys.range: [], keys.truth: []}
    for utime, key, _ in events:
        times[key].append(utime)
    sources = [
        (keys.imu, "imu_t", f"{imu_kind} + {attitude_kind} (world ENU, z up, gravity removed)"),
        (keys.range, "range_t", ranges.source),
    ]
    if reference is not None:
        moved = f", moved {offset:+.3f} m to the range's zero" if offset is not None else ""
        sources.append((keys.truth, "ground_truth_t", reference[0] + moved))
    summaries = [
        StreamSummary(key, type_name, len(times[key]), _rate(times[key]), source)
        for key, type_name, source in sources
    ]
    stats = series.stats
    skipped = {
        "corrupt frames": stats.corrupt_frames,
        "corrupt bytes": stats.corrupt_bytes,
        "frames of an unknown message id": stats.unknown_frames,
        "bad samples (non-finite, saturated)": stats.bad_samples + bad_imu,
        "samples with a time stamp out of line with the others": stats.out_of_line,
        f"IMU samples with no attitude within {ATTITUDE_MAX_AGE_US / 1e6:g} s": lonely,
        "rangefinder readings without a valid return": ranges.invalid,
        "repeated samples": imu_repeats + range_repeats + truth_repeats,
        "messages of another MAVLink system or component": stats.other_sources,
    }
    return ImportResult(
        events=events,
        log=log,
        log_format=series.log_format,
        drone=options.drone,
        streams=summaries,
        range_kind=ranges.kind,
        reference_offset_m=offset,
        residual_m=residual,
        messages=series.used,
        skipped=skipped,
        reboots=series.reboots,
        notes=notes,
    )


def import_log(path: Path, options: ImportOptions) -> ImportResult:
    """Read the flight log at ``path`` and make it a scenario (nothing is written)."""
    path = Path(path)
    return build_scenario(read_log(path), options, path)


def log_events(path: Path, drone: str | None = None, **options: Any) -> Iterator[Event]:
    """The scenario of a flight log as ``(utime, key, payload)`` events, in time order; the
    drone defaults to the log's file name. ``options`` are ``ImportOptions`` fields::

        events = list(log_events("flight.tlog", range_source="baro"))
    """
    path = Path(path)
    name = drone if drone is not None else default_drone(path)
    yield from import_log(path, ImportOptions(drone=name, **options)).events


def default_drone(path: Path) -> str:
    """The drone name a log gets by default: its file name without the suffix, key-safe."""
    return sanitize_chunk(Path(path).stem)


# -- writing ---------------------------------------------------------------------------------
def check_out(out: Path, overwrite: bool) -> None:
    """``LogImportError`` when ``out`` may not be written."""
    if out.is_dir():
        raise LogImportError(f"{out} is a directory")
    if out.exists() and not overwrite:
        raise LogImportError(f"{out} exists (pass --force to overwrite)")


def write_scenario(events: list[Event], out: Path, overwrite: bool = False) -> None:
    """Write ``events`` to ``out`` through a temporary file beside it, renamed when complete,
    so that ``out`` is never half-written and a failure leaves nothing behind."""
    out = Path(out)
    check_out(out, overwrite)
    partial = out.with_name(f".{out.name}.{os.getpid()}.part")
    try:
        with EventLogWriter(partial, overwrite=True) as log:
            for utime, key, payload in events:
                log.write(utime, key, payload)
        os.replace(partial, out)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        raise LogImportError(f"cannot write {out}: {exc.strerror or exc}") from None
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
