"""The ``jaxstruct`` command. Each subcommand lives in its own module with a ``register``."""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules under jaxstruct.cli, each defining register(subparsers) -> None; a subcommand's
# handler returns the exit status.
_COMMAND_MODULES = ("data", "moi", "repair", "render", "gallery", "bench", "demo", "train", "sample", "eval",
                    "experiment")


# Subcommands that never compile with JAX: the persistent compilation cache is not set up for
# them (setting it up imports JAX, about a second).
_NO_JAX_COMMANDS = ("data",)


class UsageError(Exception):
    """A user mistake detected by a command; printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """Every (sub)command parser takes ``--no-compile-cache``, so it may come before the
    subcommand (``jaxstruct --no-compile-cache train ...``) or after it (``jaxstruct train
    --no-compile-cache ...``). Subparsers are made with the class of their parent, so this
    reaches the nested ones (``bench train``, ``eval recon``) too."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.add_argument("--no-compile-cache", action="store_true", default=argparse.SUPPRESS,
                          help="do not use JAX's persistent compilation cache (on by default, in "
                               "$JAXSTRUCT_CACHE_DIR or ~/.cache/jaxstruct/jax; also off when "
                               "JAXSTRUCT_NO_COMPILE_CACHE=1)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxstruct", description=__doc__)
    parser.set_defaults(no_compile_cache=False)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(f"jaxstruct.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command not in _NO_JAX_COMMANDS:
        # before the handler's first jit compile, so that every compile is cached
        from jaxstruct.compile_cache import disable_compile_cache, enable_compile_cache

        if args.no_compile_cache:
            disable_compile_cache()
        else:
            enable_compile_cache()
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
