"""epimech: continuum epithelial mechanics (Ishihara, Marcq & Sugimura 2017) on DOLFINx.

Each command lives in its own module exposing ``add_parser(subparsers)`` (which registers the
command and sets ``func``); this file only lists them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Modules that provide a command (``add_parser``), in the order of ``epimech --help``.
COMMAND_MODULES: tuple[str, ...] = (
    "epimech.commands.run",
    "epimech.commands.stability",
    "epimech.commands.figures",
    "epimech.commands.mesh",
    "epimech.commands.sweep",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="epimech", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
