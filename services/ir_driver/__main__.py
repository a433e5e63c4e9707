"""``python -m pidrone.services.ir_driver``: the same as ``pidrone run ir_driver``."""

from __future__ import annotations

import sys

from pidrone.services.ir_driver import main

if __name__ == "__main__":
    sys.exit(main())
