"""Commands of the grader that need the project's source checkout, not only the installed
package: ``pidrone grade redteam`` builds its hostile submissions from ``solutions/``, so its
code lives with the checkout's benchmarks (``bench/redteam.py``) and no wheel carries it. The
command table names this module; this module finds the tool in the checkout it runs from."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

# The checkout this package runs from, when it is one (an editable install): grader/ is in it.
CHECKOUT = Path(__file__).resolve().parents[1]
TOOLS = {"redteam": CHECKOUT / "bench" / "redteam.py"}


def in_checkout() -> bool:
    return (CHECKOUT / "solutions").is_dir() and all(path.is_file() for path in TOOLS.values())


def load_tool(name: str) -> ModuleType:
    """The checkout's tool ``name`` as a module (registered, so its dataclasses resolve)."""
    module_name = f"pidrone_checkout_{name}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    spec = importlib.util.spec_from_file_location(module_name, TOOLS[name])
    if spec is None or spec.loader is None or not in_checkout():
        raise FileNotFoundError(f"{TOOLS[name]}: not in a source checkout of the project")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def redteam_arguments(parser: argparse.ArgumentParser) -> None:
    if in_checkout():
        tool = load_tool("redteam")
        parser.description = tool.__doc__  # the tool's own help, not this module's
        tool.add_arguments(parser)


def redteam_main(args: argparse.Namespace) -> int:
    if not in_checkout():
        print(
            "error: pidrone grade redteam runs from the project's source checkout (it makes its "
            "hostile submissions from solutions/): run ./pidrone grade redteam there",
            file=sys.stderr,
        )
        return 2
    return int(load_tool("redteam").redteam_main(args))
