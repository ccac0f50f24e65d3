"""The ``jaxstruct`` command. Each subcommand lives in its own module with a ``register``."""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules under jaxstruct.cli, each defining register(subparsers) -> None; a subcommand's
# handler returns the exit status.
_COMMAND_MODULES = ("data", "moi", "render", "bench", "demo", "train", "sample", "eval")


class UsageError(Exception):
    """A user mistake detected by a command; printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxstruct", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(f"jaxstruct.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except UsageError as e:
        print(f"jaxstruct {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
