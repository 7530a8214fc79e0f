"""The `acoustic-slam` command line: parses, calls one library function, prints."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from frontend.errors import AcousticSlamError

NOT_BUILT = {
    "explore": "online exploration (slam/, issue 4)",
    "record": "dataset recording (evaluation/)",
    "evaluate": "offline evaluation (evaluation/)",
    "reproduce": "the thesis tables (evaluation/)",
    "sweep": "Dask sweeps (evaluation/)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="acoustic-slam",
        description="A robot that maps a room by listening to its own echoes.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, what in NOT_BUILT.items():
        commands.add_parser(name, help=f"{what} [not built yet]")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        print(
            f"acoustic-slam {args.command}: {NOT_BUILT[args.command]} is not built yet. "
            "README.md says what exists so far."
        )
        return 0
    except AcousticSlamError as exc:
        print(f"acoustic-slam: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
