"""The one ``nutsedge`` command.

Subcommands are found through the ``nutsedge.commands`` entry points (``importlib.metadata``);
a package is imported only when its subcommand runs, so a cart without torch still runs the
edge commands, and a training command there says which extra to install.
Each entry point names a ``main(argv: list[str]) -> int`` function.
"""

from __future__ import annotations

import importlib.metadata
import sys
from collections.abc import Callable, Sequence

ENTRY_POINT_GROUP = "nutsedge.commands"

# Which extra brings what each top-level package needs, for the "install it" message.
EXTRA_FOR_PACKAGE = {"calib": "edge", "edge": "edge", "train": "train", "export": "train"}


def _commands() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _usage(commands: Sequence[str]) -> str:
    names = "\n".join(f"  {name}" for name in sorted(commands))
    return (
        "usage: nutsedge COMMAND [ARGS...]\n\n"
        f"commands:\n{names}\n\n"
        "`nutsedge COMMAND --help` describes one command."
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``nutsedge COMMAND ARGS...`` to the package that owns COMMAND."""
    args = list(sys.argv[1:] if argv is None else argv)
    commands = _commands()
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage(list(commands)))
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in commands:
        print(f"nutsedge: unknown command {name!r}.\n\n{_usage(list(commands))}", file=sys.stderr)
        return 2
    entry = commands[name]
    try:
        run: Callable[[list[str]], int] = entry.load()
    except ModuleNotFoundError as exc:
        package = entry.value.split(".", 1)[0]
        extra = EXTRA_FOR_PACKAGE.get(package, package)
        print(
            f"nutsedge {name}: needs the Python package {exc.name!r}, which is not installed.\n"
            f"Install the '{extra}' extra: pip install 'nutsedge[{extra}]' (or `make setup`).",
            file=sys.stderr,
        )
        return 3
    return int(run(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
