"""The ``fsd`` command: one module per subcommand, listed explicitly below (no plugin discovery)."""

from __future__ import annotations

import argparse
import logging
import sys

from fsd.cli import (
    demo,
    demo_temporal,
    detect,
    evaluate,
    export,
    info,
    metrics,
    predict,
    stream,
    synth,
    train,
    viz,
)

# The subcommands, in the order ``fsd --help`` lists them; each module's ``add_parser(subparsers)`` registers
# its command and sets ``func``.
COMMANDS = (synth, info, viz, metrics, train, evaluate, predict, detect, export, stream, demo, demo_temporal)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fsd", description="Fully sparse LiDAR 3D object detection (FSD, FSD++)"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # `fsd info ... | head`: the reader went away; not an error of ours.
        sys.stderr.close()
        return 0
    except (FileNotFoundError, FileExistsError, ValueError, KeyError) as e:
        # Bad input is reported in one line naming the file/field; the traceback is for --verbose.
        if args.verbose:
            raise
        print(f"fsd {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
