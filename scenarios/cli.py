"""The `mmppi` command line (see ../shared/DESIGN.md for the contract)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_info(args: argparse.Namespace) -> int:
    from scenarios.openloop import model_summary

    print(model_summary())
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from scenarios.openloop import openloop_demo

    openloop_demo(Path(args.out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mmppi", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="print a summary of the prediction model and its parameter layout")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("demo", help="the main demo (currently: model summary and open-loop manoeuvres)")
    p.add_argument("--out", default="results", help="output directory (default: results)")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
