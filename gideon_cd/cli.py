"""The ``gideon-cd`` command line: one subcommand per module in :mod:`gideon_cd.commands`.

Each command module defines ``add_parser(subparsers)`` and ``run(args) -> int``
and imports its heavy dependencies (torch, transformers) inside ``run``, so
``gideon-cd --help`` stays fast; a command named first on the line builds only its own
parser, so ``gideon-cd plan`` imports no other command's modules. Exit codes: 0 success, 1 a negative answer
(plan not solved, plan invalid), 2 bad input (every :class:`GideonError`, printed
on one line: nothing a user types produces a traceback), 3 an internal error (an
:class:`InternalError` on one line; any other exception with its traceback, since
it is a bug), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
import warnings

from gideon_cd.errors import GideonError, InternalError

EXIT_BAD_INPUT = 2
EXIT_INTERNAL_ERROR = 3
COMMANDS = ["validate", "generate", "solve", "pipeline", "plan", "train", "bench", "serve", "learn"]


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or of command ``only`` (so ``gideon-cd plan`` imports no other command)."""
    parser = argparse.ArgumentParser(
        prog="gideon-cd",
        description="Neurosymbolic PDDL planning: data generation, planners, fine-tuning and constrained decoding.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS if only is None else [only]:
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
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    warnings.showwarning = _one_line_warning
    try:
        return int(args.handler(args) or 0)
    except InternalError as exc:  # before GideonError, its base: not the user's fault
        print(f"internal error: {exc}", file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    except GideonError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug: keep the traceback for the report, and never exit 1 ("not solved")
        traceback.print_exc()
        print(f"internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
