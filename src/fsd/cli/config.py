"""``fsd config show NAME [--json] [--set k=v ...]``: a preset's (or YAML file's) resolved run config.

Every field is printed, defaults included, so what ``fsd train NAME`` would build can be read without
opening the dataclasses.
"""

from __future__ import annotations

import argparse
import json

import yaml

from fsd.config import to_dict
from fsd.engine.config import load_run_config


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "config",
        help="show a preset's resolved config",
        description="Print a packaged preset's (small, waymo, av2, waymo_fsdpp, av2_fsdpp, waymo_sst, ...) "
        "or a YAML file's run config with every default filled in.",
    )
    sub = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = sub.add_parser("show", help="print the resolved config (YAML, or JSON with --json)")
    show.add_argument("name", help="a packaged preset name or a YAML file")
    show.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    show.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a field (e.g. model.head.cls_norm=positives); repeatable",
    )  # fmt: skip
    show.set_defaults(func=run_show)


def run_show(args: argparse.Namespace) -> int:
    data = to_dict(load_run_config(args.name, args.overrides))
    print(json.dumps(data, indent=2) if args.json else yaml.safe_dump(data, sort_keys=False), end="")
    if args.json:
        print()
    return 0
