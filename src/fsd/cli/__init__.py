"""The ``fsd`` command: one module per subcommand, listed explicitly below (no plugin discovery)."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# name -> module; each module's ``add_parser(subparsers)`` registers the command and sets ``func``.
COMMANDS: dict[str, str] = {
    "synth": "fsd.cli.synth",
    "info": "fsd.cli.info",
    "config": "fsd.cli.config",
    "viz": "fsd.cli.viz",
    "metrics": "fsd.cli.metrics",
    "train": "fsd.cli.train",
    "eval": "fsd.cli.evaluate",
    "predict": "fsd.cli.predict",
    "detect": "fsd.cli.detect",
    "stream": "fsd.cli.stream",
    "demo": "fsd.cli.demo",
    "demo-temporal": "fsd.cli.demo_temporal",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fsd", description="Fully sparse LiDAR 3D object detection (FSD, FSD++)"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMANDS.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            continue  # a command not built in this checkout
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
    except (FileNotFoundError, ValueError, KeyError) as e:
        # Bad input is reported in one line naming the file/field; the traceback is for --verbose.
        if args.verbose:
            raise
        print(f"fsd {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
