"""The ``fsd`` command: one module per subcommand, listed explicitly below (no plugin discovery)."""

from __future__ import annotations

import argparse
import logging
import sys
import typing

from fsd.cli import (
    config,
    convert,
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
    view,
    viz,
)

# The subcommands, in the order ``fsd --help`` lists them; each module's ``add_parser(subparsers)`` registers
# its command and sets ``func``.
COMMANDS = (
    synth,
    info,
    config,
    viz,
    view,
    convert,
    metrics,
    train,
    evaluate,
    predict,
    detect,
    export,
    stream,
    demo,
    demo_temporal,
)


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line (``fsd train: error: ...``, exit status 2); ``--help`` shows the usage."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fsd", description="Fully sparse LiDAR 3D object detection (FSD, FSD++)")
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
    except (OSError, ValueError, KeyError) as e:
        # Bad input is reported in one line naming the file/field; the traceback is for --verbose.
        if args.verbose:
            raise
        print(f"fsd {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2


def _one_line(e: BaseException) -> str:
    """The message of ``e`` on one line (KeyError's repr quotes dropped; later lines joined)."""
    text = (
        e.args[0] if isinstance(e, KeyError) and len(e.args) == 1 and isinstance(e.args[0], str) else str(e)
    )
    if isinstance(e, OSError) and e.filename is not None and str(e.filename) not in text:
        text = f"{e.filename}: {text}"
    return " ".join(line.strip() for line in text.splitlines() if line.strip()) or type(e).__name__


if __name__ == "__main__":
    sys.exit(main())
