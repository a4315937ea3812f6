"""The ``gideon-cd`` command line: one subcommand per module in :mod:`gideon_cd.commands`.

Each command module defines ``add_parser(subparsers)`` and ``run(args) -> int``
and imports its heavy dependencies (torch, transformers) inside ``run``, so
``gideon-cd --help`` stays fast. Every :class:`GideonError` is printed on one
line and exits 2; nothing a user types produces a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from gideon_cd.errors import GideonError

COMMANDS = ["validate", "generate", "solve", "pipeline", "plan", "train", "bench", "serve"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gideon-cd",
        description="Neurosymbolic PDDL planning: data generation, planners, fine-tuning and constrained decoding.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"gideon_cd.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"gideon_cd.commands.{name}":
                raise
            continue
        command = module.add_parser(sub)
        command.set_defaults(handler=module.run)
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    warnings.showwarning = _one_line_warning
    try:
        return int(args.handler(args) or 0)
    except GideonError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
