"""The `hetslam` command line. Each topic module contributes its subcommands through add_commands()."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from hetslam.errors import HetslamError

# Modules that contribute subcommands: each has add_commands(subparsers) that adds parsers whose
# handler (set_defaults(func=...)) takes the parsed args and returns an exit code.
COMMAND_MODULES = [
    "hetslam.system.cli",  # run, demo
    "hetslam.sim.cli",  # sim
    "hetslam.eval.cli",  # eval
    "hetslam.accel.cli",  # accel
    "hetslam.bench.cli",  # bench
    "hetslam.vocab.cli",  # vocab
    "hetslam.services.cli",  # up, feed, services
    "hetslam.viewer.cli",  # view
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hetslam", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and (exc.name == name or name.startswith(exc.name + ".")):
                continue  # that topic is not built into this installation
            raise
        module.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except HetslamError as exc:
        print(f"hetslam: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hetslam: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
