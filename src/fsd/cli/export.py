"""``fsd export CKPT --out DIR``: the checkpoint's FSD as ONNX graphs (opset 18) plus host code.

Run the export with ``fsd detect --backend onnxruntime --ckpt DIR SWEEP`` or ``fsd.load(DIR)``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="export a checkpoint's FSD as ONNX graphs (run by onnxruntime; docs/deploy.md)",
        description="Writes one ONNX graph per network stage (opset 18, dynamic point / voxel / group "
        "counts, standard ops only) and manifest.json; the data-dependent steps run as host code "
        "between them.",
    )
    p.add_argument("ckpt", help="checkpoint written by fsd train")
    p.add_argument("--out", required=True, help="output folder (must not exist unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.export.exporter import export_fsd
    from fsd.models.fsd import FSD

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"--out {out}: exists; pass --overwrite to replace it")
    model, cfg = model_from_checkpoint(args.ckpt, "cpu")
    if not isinstance(model, FSD):
        raise ValueError(f"{args.ckpt}: architecture {cfg.architecture!r}; fsd export covers FSD only")
    export_fsd(model, cfg, out, overwrite=args.overwrite)
    print(f"wrote {out} ({len(list(out.glob('*.onnx')))} ONNX graphs + manifest.json)")
    return 0
