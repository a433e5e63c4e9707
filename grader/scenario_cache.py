"""The canned flights and the reference filters on them, kept on disk between grader processes.

Every ``pidrone grade`` process (each Gradescope submission is one) used to simulate the four
canned flights and replay the reference filters over them before grading anything: about 4 s
of CPU, with the same result every time, since both are deterministic. This keeps the result in
a JSON file per scenario under ``$PIDRONE_CACHE`` (default ``~/.cache/pidrone``), named by a
hash of the scenario and of the source of everything that makes it (the simulator, the
estimators, the replay, the message types), so a change to any of them is a new file. JSON,
never pickle: a file that is not what we wrote is ignored and made again. A cache that cannot
be written (a read-only home) only means the work is done again.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

from pidrone.services.analytics import RunCollector, Track, TruthTrack

CACHE_ENV = "PIDRONE_CACHE"
FORMAT = 1


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "pidrone")


def source_digest(modules: list[Any], extra: str = "") -> str:
    """A hash of the source files of ``modules``, the LCM definitions they decode, and
    ``extra`` (settings that shape the result)."""
    from pidrone.interfaces import lcm as lcm_sources

    digest = hashlib.sha256(f"{FORMAT}\n{extra}".encode())
    files = [Path(m.__file__) for m in modules]
    files += sorted(Path(next(iter(lcm_sources.__path__))).glob("*.lcm"))
    for path in files:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:20]


def _track(data: dict) -> Track:
    return Track(list(data["utime"]), list(data["z"]), list(data["var"]))


def _dump_collector(collector: RunCollector) -> dict:
    return {
        "truth": {"utimes": collector.truth.utimes, "z": collector.truth.z},
        "ir_raw": vars(collector.ir_raw),
        "estimators": {name: vars(track) for name, track in collector.estimators.items()},
        "first": collector._first,
        "last": collector._last,
        "count": dict(collector._count),
        "rejected": collector.rejected,
    }


def _load_collector(data: dict) -> RunCollector:
    collector = RunCollector()
    collector.truth = TruthTrack()
    collector.truth.utimes = list(data["truth"]["utimes"])
    collector.truth.z = list(data["truth"]["z"])
    collector.ir_raw = _track(data["ir_raw"])
    collector.estimators = defaultdict(
        Track, {name: _track(track) for name, track in data["estimators"].items()}
    )
    collector._first = dict(data["first"])
    collector._last = dict(data["last"])
    collector._count = defaultdict(int, data["count"])
    collector.rejected = int(data["rejected"])
    return collector


def load(name: str) -> tuple[list[list], RunCollector] | None:
    """The sensor events and the reference run stored under ``name``, or None."""
    data = load_json(name)
    try:
        return (data["sensors"], _load_collector(data["collector"])) if data else None
    except (KeyError, TypeError, ValueError):
        return None


def store(name: str, sensors: list[list], collector: RunCollector) -> None:
    """Keep them under ``name``, written whole or not at all."""
    store_json(name, {"sensors": sensors, "collector": _dump_collector(collector)})


def load_json(name: str) -> dict[str, Any] | None:
    """What :func:`store_json` kept under ``name``, or None (absent, unreadable, another
    format)."""
    try:
        data = json.loads((cache_dir() / f"{name}.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == FORMAT else None


def store_json(name: str, data: dict[str, Any]) -> None:
    """Keep ``data`` (JSON) under ``name``, written whole or not at all."""
    folder = cache_dir()
    with contextlib.suppress(OSError):
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        handle, partial = tempfile.mkstemp(prefix=f".{name}.", dir=folder)
        with os.fdopen(handle, "w") as f:
            json.dump({"format": FORMAT, **data}, f)
        os.replace(partial, folder / f"{name}.json")
