"""``python -m pidrone.services.dashboard``: the same as ``pidrone dashboard`` (``pidrone up
--dashboard`` starts it this way)."""

from __future__ import annotations

import argparse
import sys

from pidrone.services import dashboard
from pidrone.services.runner import add_common_arguments


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="pidrone dashboard",
        description=dashboard.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dashboard.add_arguments(parser)
    add_common_arguments(parser)
    try:
        return dashboard.dashboard_main(parser.parse_args(argv))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
