"""The ``pidrone`` command: the parsers of the commands in ``command_table``, and running one.

A command's module is imported only when that command runs or shows its own --help, so
``pidrone --help`` imports none of them (nor filterpy, matplotlib, ...). Other packages add
commands through the entry-point group ``pidrone.commands`` (the grader adds ``pidrone grade
...``): one entry point per command name, whose object returns that package's ``Command`` rows.
``pidrone --help`` reads their names (``importlib.metadata``), and each one's help line from the
source of the module its entry point names (the first two strings of its ``Command(...)``
rows); an entry point is loaded when its command is asked for, so nothing here imports the
packages that add them. A mistyped command, service or flag gets one line and a suggestion.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn

from pidrone.services.tools.command_table import (
    COMMANDS,
    DESCRIPTION,
    EXAMPLES,
    RUN,
    RUN_HELP,
    Command,
)

if TYPE_CHECKING:
    from importlib.metadata import EntryPoint

ENTRY_POINT_GROUP = "pidrone.commands"
DISTRIBUTION = "pidrone-ukf"
# argparse suggests a close command name by itself from Python 3.14 on; before, difflib does.
ARGPARSE_SUGGESTS = sys.version_info >= (3, 14)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def _suggesting() -> dict[str, Any]:
    return {"suggest_on_error": True} if ARGPARSE_SUGGESTS else {}


class _Parser(argparse.ArgumentParser):
    """argparse's parser with one-line errors that say where the help is."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


class _Version(argparse.Action):
    """``--version``: the installed distribution's version, looked up only when asked for."""

    def __init__(self, option_strings: list[str], dest: str, **_: Any) -> None:
        super().__init__(
            option_strings,
            argparse.SUPPRESS,
            nargs=0,
            default=argparse.SUPPRESS,
            help="print the version and exit",
        )

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> NoReturn:
        import importlib.metadata  # see _entry_points

        try:
            text = f"{DISTRIBUTION} {importlib.metadata.version(DISTRIBUTION)}"
        except importlib.metadata.PackageNotFoundError:
            text = f"{DISTRIBUTION}: not installed (pip install -e . in the repository)"
        print(text)  # on stdout, as argparse's own version action prints
        parser.exit()


def _add(
    sub: argparse._SubParsersAction,
    name: str,
    help_text: str,
    description: str = "",
    epilog: str = "",
) -> argparse.ArgumentParser:
    return sub.add_parser(
        name,
        help=help_text,
        description=description or help_text,
        epilog=epilog,
        formatter_class=_formatter,
        **_suggesting(),
    )


def _service_runner(
    name: str, build: Callable, from_args: Callable[[argparse.Namespace], object]
) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        from pidrone.services.runner import run_service  # logging and signals: not for --help

        return run_service(name, build, from_args, args)

    return run


def _register(sub: argparse._SubParsersAction, command: Command) -> argparse.ArgumentParser:
    """The command's parser, with its module imported and its options added."""
    module = importlib.import_module(command.module)
    # A module whose docstring is for its readers gives its users CLI_DESCRIPTION instead.
    description = getattr(module, "CLI_DESCRIPTION", None) or module.__doc__ or ""
    p = _add(sub, command.name, command.help, description, command.epilog)
    getattr(module, command.add_arguments)(p)
    if command.on_zenoh:
        # keys and transport options (zenoh, dataclasses): 12 ms that `pidrone --help` never needs
        from pidrone.services.arguments import add_common_arguments

        add_common_arguments(p)
    run = getattr(module, command.run)
    if command.service:
        config = getattr(module, command.config)
        run = _service_runner(command.service, run, config.from_args)
    p.set_defaults(func=run, **dict(command.defaults))
    return p


def _register_run(
    sub: argparse._SubParsersAction, only: str | None
) -> dict[str, argparse.ArgumentParser]:
    """``pidrone run SERVICE`` from the runner's registry; with ``only``, the other services
    are names and help lines (their modules are not imported)."""
    from pidrone.services import runner  # logging and signals: only `pidrone run` needs them

    p = _add(sub, RUN, RUN_HELP, runner.__doc__ or "")
    services = p.add_subparsers(dest="service", metavar="SERVICE", required=True)
    parsers = {RUN: p}
    for name, entry in runner.SERVICES.items():
        if only is None or name == only:
            command = Command(
                name,
                entry.help,
                entry.module,
                "add_arguments",
                "build",
                service=name,
                config=entry.config,
            )
            parsers[f"{RUN} {name}"] = _register(services, command)
        else:
            _add(services, name, entry.help)
    return parsers


def _entry_points() -> dict[str, EntryPoint]:
    """The commands other packages add, by name (ours win a clash); imports none of them."""
    import importlib.metadata  # about 20 ms to import: only when other packages' commands count

    ours = {c.name for c in COMMANDS} | {RUN}
    found: dict[str, EntryPoint] = {}
    for entry_point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if entry_point.name not in ours:
            found.setdefault(entry_point.name, entry_point)
    return found


def _load(entry_point: EntryPoint) -> Command:
    """The command an entry point names: its object returns its package's commands. One that
    cannot load (an image without the grader's code) ends in one line, exit code 2."""
    try:
        found = {command.name: command for command in entry_point.load()()}
    except ImportError as exc:
        found, why = {}, f"cannot import {entry_point.value}: {exc}"
    else:
        why = f"{entry_point.value} returns no command of that name"
    if entry_point.name not in found:
        print(f"pidrone {entry_point.name}: not available here ({why})", file=sys.stderr)
        raise SystemExit(2)
    return found[entry_point.name]


def _module_file(module: str) -> str | None:
    """The source file of ``module``, found without importing it or its package."""
    parent, _, leaf = module.rpartition(".")
    try:
        spec = importlib.util.find_spec(parent) if parent else None
    except (ImportError, ValueError):
        return None
    folders = (spec.submodule_search_locations or []) if spec is not None else sys.path
    for folder in folders:
        path = os.path.join(folder, leaf + ".py")
        if os.path.isfile(path):
            return path
    return None


def _help_lines(module: str) -> dict[str, str]:
    """Command name -> help line of the ``Command("name", "help", ...)`` rows in a module's
    source, read (not imported): empty when there is none or it cannot be read. Read, since
    importing the grader's (its ``rich``) would double what ``pidrone --help`` costs."""
    path = _module_file(module)
    if path is None:
        return {}
    try:
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read(), path)
    except (OSError, SyntaxError, UnicodeDecodeError, ValueError):
        return {}
    found: dict[str, str] = {}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call) or len(node.args) < 2:
            continue
        callee = node.func.id if isinstance(node.func, ast.Name) else ""
        callee = node.func.attr if isinstance(node.func, ast.Attribute) else callee
        name, text = node.args[0], node.args[1]
        if (
            callee == "Command"
            and isinstance(name, ast.Constant)
            and isinstance(name.value, str)
            and isinstance(text, ast.Constant)
            and isinstance(text.value, str)
        ):
            found.setdefault(name.value, text.value)
    return found


def plugin_help(plugins: dict[str, EntryPoint]) -> dict[str, str]:
    """Each added command's help line, as its module's source spells it; where it cannot be
    read, where to look."""
    by_module: dict[str, dict[str, str]] = {}
    lines = {}
    for name, entry_point in plugins.items():
        if entry_point.module not in by_module:
            by_module[entry_point.module] = _help_lines(entry_point.module)
        lines[name] = by_module[entry_point.module].get(
            name, f"from {entry_point.module}: see pidrone {name} --help"
        )
    return lines


def commands() -> list[Command]:
    """Every command, those other packages add included (their modules are imported)."""
    return [*COMMANDS, *map(_load, _entry_points().values())]


def _build(
    word: str | None, service: str | None, plugins: dict[str, EntryPoint]
) -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The ``pidrone`` parser and each fully built command's parser by name: every command
    when ``word`` is None, else ``word`` alone (under ``run``, ``service`` alone), the others
    being names and help lines."""
    parser = _Parser(
        prog="pidrone",
        description=DESCRIPTION,
        epilog=EXAMPLES,
        formatter_class=_formatter,
        **_suggesting(),
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    built: dict[str, argparse.ArgumentParser] = {}
    for command in COMMANDS:
        if word is None or command.name == word:
            built[command.name] = _register(sub, command)
        else:
            _add(sub, command.name, command.help)
    if word is None or word == RUN:
        built.update(_register_run(sub, service))
    else:
        _add(sub, RUN, RUN_HELP)
    summaries = plugin_help(plugins) if word is None or word not in plugins else {}
    for name, entry_point in plugins.items():
        if word is None or name == word:
            built[name] = _register(sub, _load(entry_point))
        else:
            _add(sub, name, summaries.get(name, ""))
    return parser, built


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command, each module imported: for tools that check many command
    lines at once (the docs' and the compose files' tests). ``main`` builds only what it runs."""
    return _build(None, None, _entry_points())[0]


def _join_compound(argv: list[str], names: set[str]) -> list[str]:
    """``grade batch ...`` as the one word ``"grade batch"``: a command whose name is two
    words (``pidrone grade batch``) shares its first word with a command that takes a
    positional argument (``pidrone grade SUBMISSION_DIR``), which argparse cannot tell apart
    by itself. A submission folder named like such a word is given as ``./batch``."""
    if len(argv) >= 2 and f"{argv[0]} {argv[1]}" in names:
        return [f"{argv[0]} {argv[1]}", *argv[2:]]
    return argv


def _close(word: str, candidates: list[str], n: int) -> list[str]:
    return difflib.get_close_matches(word, candidates, n=n)


def _did_you_mean(word: str, candidates: list[str], prefix: str = "") -> str:
    matches = _close(word, candidates, 2)
    return f"; did you mean {' or '.join(repr(prefix + m) for m in matches)}?" if matches else ""


def _unknown_word(argv: list[str], names: list[str]) -> int | None:
    """Exit code 2 and one line for a first word that names no command; None when argparse
    will say so itself, with its own suggestion."""
    word = argv[0]
    family = sorted(n for n in names if n.startswith(word + " "))
    if family:  # `pidrone log`: say which commands begin with that word
        second = [n.split(" ", 1)[1] for n in family]
        hint = _did_you_mean(argv[1], second, f"pidrone {word} ") if len(argv) > 1 else ""
        listed = ", ".join(f"pidrone {c}" for c in family)
        print(f"pidrone {word}: give one of: {listed} (each has --help){hint}", file=sys.stderr)
        return 2
    if ARGPARSE_SUGGESTS:
        return None
    hint = _did_you_mean(word, names)
    print(f"pidrone: error: no command {word!r}{hint} (see: pidrone --help)", file=sys.stderr)
    return 2


def _unknown_service(name: str) -> int | None:
    from pidrone.services.runner import SERVICES  # logging and signals: not for --help

    if name in SERVICES or ARGPARSE_SUGGESTS:
        return None
    hint = _did_you_mean(name, list(SERVICES))
    print(
        f"pidrone run: error: no service {name!r}{hint} (choose from {', '.join(SERVICES)})",
        file=sys.stderr,
    )
    return 2


def _flag_hint(extras: list[str], parser: argparse.ArgumentParser) -> str:
    # argparse has no public list of a parser's options, nor suggests flags in any version
    flags = [s for action in parser._actions for s in action.option_strings]
    unknown = [e.split("=", 1)[0] for e in extras if e.startswith("-") and e != "-"]
    matches = dict.fromkeys(m for u in unknown for m in _close(u, flags, 1))
    return f"; did you mean {' or '.join(matches)}?" if matches else ""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ours = [c.name for c in COMMANDS] + [RUN]
    first = argv[0] if argv else ""
    # Other packages' command names are read only when the first word is none of ours.
    plugins = {} if any(first == name.split()[0] for name in ours) else _entry_points()
    names = [*ours, *plugins]
    argv = _join_compound(argv, {name for name in names if " " in name})
    word = argv[0] if argv else ""
    if word and not word.startswith("-") and word not in names:
        code = _unknown_word(argv, names)
        if code is not None:
            return code
    service = argv[1] if word == RUN and len(argv) > 1 and not argv[1].startswith("-") else ""
    if service and (code := _unknown_service(service)) is not None:
        return code
    parser, built = _build(word, service, plugins)
    args, extras = parser.parse_known_args(argv)
    if extras:
        leaf = built.get(f"{RUN} {args.service}" if args.command == RUN else args.command, parser)
        leaf.error(f"unrecognized arguments: {' '.join(extras)}{_flag_hint(extras, leaf)}")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        if not _is_session_failure(exc):
            raise
        # a tool (doctor, watch, topic list, ...) that could not open its session: one line,
        # with the code a service gives, never a traceback
        from pidrone.services.runner import session_failure_code  # not for --help (as above)

        said = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", str(exc))  # zenoh's own source line
        print(f"pidrone {args.command}: cannot open a Zenoh session: {said}", file=sys.stderr)
        return session_failure_code(exc)


def _is_session_failure(exc: Exception) -> bool:
    """A refusal by the router, or zenoh's own error (its module, so that zenoh need not be
    imported to name it)."""
    from pidrone.interfaces.transport import RouterRefused  # zenoh and json5: not for --help

    return isinstance(exc, RouterRefused) or type(exc).__module__.split(".")[0] == "zenoh"


if __name__ == "__main__":
    sys.exit(main())
