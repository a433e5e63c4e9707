"""``pidrone grade gradescope-bundle OUT.zip``: the autograder zip to upload to Gradescope.

    pidrone grade gradescope-bundle OUT.zip

The zip holds three things:

``setup.sh``
    Run once by Gradescope, as root, when it builds the autograder image (the zip unpacked in
    ``/autograder/source``). It installs bubblewrap, a Python of 3.11 or later when the image
    has none (the distribution's ``python3.11``, else the deadsnakes PPA), makes a virtualenv
    in ``/autograder/venv`` and installs this project into it from the wheel in the zip; the
    dependencies come from PyPI as binary wheels (lcm's need glibc 2.28: choose Gradescope's
    Ubuntu 22.04 base image). Then ``pidrone grade prepare`` fills ``/autograder/cache`` with
    the canned flights and the reference filters' runs on them, which every grade needs.
``run_autograder``
    Run for every submission (Gradescope copies it to ``/autograder/run_autograder``). It
    grades ``/autograder/submission`` with ``pidrone grade`` into
    ``/autograder/results/results.json``, with the cache ``setup.sh`` filled; the grader
    finds the student's file in a repository, a zip uploaded with its top folder, or the file
    uploaded alone. If grading
    cannot run at all, it still writes a results.json that says so, so the student sees a
    message instead of a bare failure. The root ``/autograder`` can be moved with
    ``AUTOGRADER_ROOT``; the ``pidrone`` used is ``$AUTOGRADER_ROOT/venv/bin/pidrone``, else
    the one on ``PATH``.
``wheels/pidrone_ukf-*.whl``
    This project, built with ``pip wheel . --no-deps`` from a copy of the checkout (so the
    build leaves nothing in the tree). The wheel holds the packages only: ``solutions/`` is
    never in it.

What the tests here cannot check: ``setup.sh`` on Gradescope's real image (only its syntax is
checked, with ``bash -n``), and which sandbox that image allows. Gradescope runs the
autograder as root in a Docker container; where the container forbids the namespaces that
bubblewrap needs, the sandbox falls back to ``unshare`` or ``plain`` with a fresh uid per run
(root, and an interpreter other users can read: ``setup.sh`` makes the virtualenv readable),
and refuses to grade, with a message in results.json, if neither is safe there.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import zipfile
from pathlib import Path

from pidrone.grader.assignments import add_assignment_argument
from pidrone.services.tools.classroom import REPO_ROOT
from pidrone.services.tools.wheel import WheelError, build_wheel

EXECUTABLE = 0o755
REGULAR = 0o644
# A fixed time stamp: the same checkout gives the same members (the wheel's own bytes aside).
_ZIP_TIME = (2020, 1, 1, 0, 0, 0)

SETUP_SH = r"""#!/usr/bin/env bash
# Gradescope runs this once, as root, when it builds the autograder image. It installs
# bubblewrap (the grader's sandbox), a Python >= 3.11 if the image has none, and the pidrone
# grader from the wheel beside this script into $ROOT/venv.
set -euo pipefail
ROOT="${AUTOGRADER_ROOT:-/autograder}"
SOURCE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
export DEBIAN_FRONTEND=noninteractive

find_python() {
    local candidate
    for candidate in python3.13 python3.12 python3.11 python3; do
        if command -v "$candidate" >/dev/null 2>&1 &&
            "$candidate" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
            command -v "$candidate"
            return 0
        fi
    done
    return 1
}

PYTHON="$(find_python || true)"
if [ -z "$PYTHON" ] || ! command -v bwrap >/dev/null 2>&1; then
    apt-get update
    apt-get install -y --no-install-recommends bubblewrap ca-certificates
fi
if [ -z "$PYTHON" ]; then
    if ! apt-get install -y --no-install-recommends python3.11 python3.11-venv; then
        apt-get install -y --no-install-recommends software-properties-common gpg-agent
        add-apt-repository -y ppa:deadsnakes/ppa
        apt-get update
        apt-get install -y --no-install-recommends python3.11 python3.11-venv
    fi
    PYTHON="$(find_python)"
fi
VERSION="$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
echo "using $PYTHON (Python $VERSION)"
if ! "$PYTHON" -m venv "$ROOT/venv"; then
    # Debian and Ubuntu ship ensurepip, which venv needs, separately.
    rm -rf "$ROOT/venv"
    apt-get install -y --no-install-recommends "python$VERSION-venv"
    "$PYTHON" -m venv "$ROOT/venv"
fi
"$ROOT/venv/bin/python" -m pip install --upgrade pip
"$ROOT/venv/bin/python" -m pip install "$SOURCE"/wheels/*.whl
# The sandbox runs each submission as a fresh uid, which must be able to read the interpreter.
chmod -R a+rX "$ROOT/venv"
"$ROOT/venv/bin/pidrone" grade --help >/dev/null
# The canned flights and the reference filters' runs on them, made once here instead of in
# every submission's grade (run_autograder grades with this cache).
PIDRONE_CACHE="$ROOT/cache" "$ROOT/venv/bin/pidrone" grade prepare
echo "pidrone grader installed in $ROOT/venv"
"""

RUN_AUTOGRADER = r"""#!/usr/bin/env bash
# Gradescope runs this for every submission: grade $ROOT/submission into
# $ROOT/results/results.json. Whatever happens, a results.json is written.
set -u
ROOT="${AUTOGRADER_ROOT:-/autograder}"
RESULTS="$ROOT/results/results.json"
SUBMISSION="$ROOT/submission"
mkdir -p "$ROOT/results"
rm -f "$RESULTS"
# Filled by setup.sh (`pidrone grade prepare`); a grade without it makes the same files itself.
export PIDRONE_CACHE="${PIDRONE_CACHE:-$ROOT/cache}"
# The grader finds the file itself: a repository, a zip with its top folder, or the file alone.

if [ -x "$ROOT/venv/bin/pidrone" ]; then
    PIDRONE="$ROOT/venv/bin/pidrone"
else
    PIDRONE="$(command -v pidrone || true)"
fi

status=127
if [ -n "$PIDRONE" ]; then
    # Every sandbox run is bounded; this bounds the whole, should the grader itself hang.
    timeout --kill-after=30 1200 "$PIDRONE" grade "$SUBMISSION" --assignment @ASSIGNMENT@ \
        --results "$RESULTS"
    status=$?
fi

if [ ! -s "$RESULTS" ]; then
    message="The autograder could not grade this submission (exit status $status)."
    message="$message Please tell the course staff: this is not a verdict on your code."
    cat >"$RESULTS" <<EOF
{"score": 0, "visibility": "visible", "stdout_visibility": "visible", "tests": [],
 "output": "$message"}
EOF
fi
exit 0
"""


def _add(archive: zipfile.ZipFile, name: str, data: bytes, mode: int) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
    info.create_system = 3  # Unix, so that unzip applies the mode below
    info.external_attr = (0o100000 | mode) << 16
    info.compress_type = zipfile.ZIP_DEFLATED
    archive.writestr(info, data)


def build_bundle(
    out_zip: Path, root: Path = REPO_ROOT, wheel: Path | None = None, assignment: str = "ukf2d"
) -> list[str]:
    """Write the autograder zip of ``assignment`` (with ``wheel``, else one built from
    ``root``); return its member names. The zip is written beside its final name and moved
    there at the end, so a failed build never leaves half a zip. One Gradescope assignment
    grades one part: a student's repository holds both parts' files (the template carries
    both), and each part has its own deadline and total there."""
    with tempfile.TemporaryDirectory(prefix="pidrone-bundle-") as scratch:
        wheel = wheel or build_wheel(root, Path(scratch) / "wheels")
        out_zip.parent.mkdir(parents=True, exist_ok=True)
        partial = out_zip.with_name(out_zip.name + ".partial")
        with zipfile.ZipFile(partial, "w") as archive:
            _add(archive, "setup.sh", SETUP_SH.encode(), EXECUTABLE)
            run = RUN_AUTOGRADER.replace("@ASSIGNMENT@", assignment)
            _add(archive, "run_autograder", run.encode(), EXECUTABLE)
            _add(archive, f"wheels/{wheel.name}", wheel.read_bytes(), REGULAR)
            names = archive.namelist()
        partial.replace(out_zip)
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out_zip", type=Path, metavar="OUT.zip", help="the zip to write")
    add_assignment_argument(
        parser,
        "the part this Gradescope assignment grades (default ukf2d; a zip for each part, "
        "each part its own Gradescope assignment)",
    )


def bundle_main(args: argparse.Namespace) -> int:
    try:
        names = build_bundle(args.out_zip, assignment=args.assignment)
    except (WheelError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out_zip}: {', '.join(names)}")
    print("upload it on the assignment's Configure Autograder page (base image Ubuntu 22.04)")
    return 0
