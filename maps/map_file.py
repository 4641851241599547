"""``auvgp import-map``: convert a GPyTorch SVGP checkpoint (paper code layout) into a map file.

The work is done by ``maps.svgp_map.SVGPMap.from_checkpoint`` and ``SVGPMap.save``; this module
only holds the command-line entry points.
"""

from __future__ import annotations

import argparse
import json

from auvgp_env.fileio import add_force_argument, check_output
from maps.svgp_map import SVGPMap

__all__ = ["add_cli_arguments", "cli_main"]


def add_cli_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auvgp import-map``."""
    parser.add_argument("checkpoint", metavar="CHECKPOINT", help="GPyTorch SVGP state dict (.pt/.pth) in the paper code's layout")
    parser.add_argument(
        "--nu",
        type=float,
        default=2.5,
        choices=(0.5, 1.5, 2.5),
        help="Matérn smoothness ν of the checkpoint's kernel (dimensionless; the paper code uses 2.5)",
    )
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="map file to write (one file, auvgp map schema); its folder must exist")
    add_force_argument(parser)
    parser.add_argument(
        "--input-mode",
        choices=("di", "ui"),
        default=None,
        help="record whether the map was trained on deterministic (di) or uncertain (ui) inputs (metadata only)",
    )
    parser.add_argument(
        "--extent",
        type=float,
        nargs=4,
        default=None,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
        help="map extent in the map frame (m); default: the bounding box of the inducing points",
    )


def cli_main(args: argparse.Namespace) -> int:
    """Import ``args.checkpoint`` and write ``args.out``; prints a one-line JSON summary."""
    md: dict = {}
    if args.input_mode is not None:
        md["input_mode"] = args.input_mode
    if args.extent is not None:
        md["extent"] = list(args.extent)
    check_output(args.out, inputs=[args.checkpoint], force=args.force, what="map file")
    m = SVGPMap.from_checkpoint(args.checkpoint, nu=args.nu, metadata=md)
    m.save(args.out, force=args.force, inputs=[args.checkpoint])
    summary = {
        "out": args.out,
        "num_inducing": m.num_inducing,
        "nu": m.nu,
        "ard": bool(m.model.ard),
        "extent": list(m.extent),
        "lengthscale_m": [float(v) for v in m.lengthscale],
        "outputscale_m2": m.outputscale,
        "noise_m2": m.noise,
    }
    print(json.dumps(summary))
    return 0
