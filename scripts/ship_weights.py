"""Copy a trained checkpoint into the package's shipped weights, optionally in half precision.

    .venv/bin/python scripts/ship_weights.py runs/refine512/checkpoint mate_engine/weights/diffusion --half \\
        --card docs/cards/diffusion.md

Half precision halves the file (the shipped weights must stay under 40 MB together); the models load it into their
own dtype, so inference is unchanged apart from rounding of the weights (about 1e-3 relative). `--card` appends a
Markdown file (how it was trained and evaluated, with the commands) to the generated model card.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from mate_engine.checkpoint import read_checkpoint, read_checkpoint_config, write_checkpoint
from mate_engine.errors import InputError


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("destination", type=Path)
    parser.add_argument("--half", action="store_true", help="store floating-point weights as float16")
    parser.add_argument("--card", type=Path, default=None, help="Markdown appended to the model card")
    parser.add_argument("--version", default=None, help="the shipped version (default: the checkpoint's)")
    parser.add_argument(
        "--albedo-shading-sigma", type=float, default=None,
        help="diffusion: the blur (a fraction of the output edge) of the shading the pipeline divides out of the "
        "albedo, recorded as inference.albedo_shading_sigma (docs/TRAINING.md, 'Albedo de-lighting')",
    )  # fmt: skip
    parser.add_argument(
        "--albedo-detail-sigma-px", type=float, default=None,
        help="diffusion: the blur (pixels) of the albedo's change of the photo, so finer detail is the photo's, "
        "recorded as inference.albedo_detail_sigma_px (docs/TRAINING.md, 'Photo detail')",
    )  # fmt: skip
    parser.add_argument(
        "--normal-photo-weight", type=float, default=None,
        help="diffusion: the share of the normals' slopes taken from the photo's own relief, recorded as "
        "inference.normal_photo_weight (docs/TRAINING.md, 'Normals from the photo's shading')",
    )  # fmt: skip
    parser.add_argument(
        "--inference-from", type=Path, default=None,
        help="diffusion: start from the inference settings of this checkpoint folder (e.g. the shipped one), "
        "so a retrained model is evaluated as the shipped one runs; the flags above override them",
    )  # fmt: skip
    args = parser.parse_args()
    info, weights = read_checkpoint(args.source)
    if args.half:
        weights = {k: v.half() if v.is_floating_point() else v for k, v in weights.items()}
    config = dict(info.config)
    extra = {k: v for k, v in config.items() if k not in {"format", "kind", "name", "version", "weights", "sha256",
                                                           "created", "model"}}  # fmt: skip
    extra["weights_dtype"] = "float16" if args.half else "float32"
    if args.inference_from is not None:
        try:
            settings = read_checkpoint_config(args.inference_from, kind="diffusion").get("inference")
        except InputError as err:
            parser.error(f"--inference-from: {err}")
        if info.kind != "diffusion" or not settings:
            parser.error("--inference-from needs a diffusion checkpoint and a folder with inference settings")
        extra["inference"] = {**extra.get("inference", {}), **settings}
    if args.albedo_shading_sigma is not None:
        if info.kind != "diffusion" or not 0 < args.albedo_shading_sigma <= 1:
            parser.error("--albedo-shading-sigma needs a diffusion checkpoint and a value in (0, 1]")
        extra["inference"] = {**extra.get("inference", {}), "albedo_shading_sigma": args.albedo_shading_sigma}
    if args.albedo_detail_sigma_px is not None:
        if info.kind != "diffusion" or not 0 < args.albedo_detail_sigma_px <= 64:
            parser.error("--albedo-detail-sigma-px needs a diffusion checkpoint and a value in (0, 64]")
        extra["inference"] = {**extra.get("inference", {}), "albedo_detail_sigma_px": args.albedo_detail_sigma_px}
    if args.normal_photo_weight is not None:
        if info.kind != "diffusion" or not 0 <= args.normal_photo_weight <= 1:
            parser.error("--normal-photo-weight needs a diffusion checkpoint and a value in [0, 1]")
        extra["inference"] = {**extra.get("inference", {}), "normal_photo_weight": args.normal_photo_weight}
    card = args.card.read_text() if args.card else None
    tmp = args.destination.with_name(args.destination.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    write_checkpoint(
        tmp, kind=info.kind, name=info.name, version=args.version or info.version, weights=weights,
        model_config=config["model"], extra=extra, card=card,
    )  # fmt: skip
    for side_file in ("scheduler_config.json",):
        if (args.source / side_file).is_file():
            shutil.copy2(args.source / side_file, tmp / side_file)
    shutil.rmtree(args.destination, ignore_errors=True)
    tmp.rename(args.destination)
    print(f"{args.destination}: {sum(p.stat().st_size for p in args.destination.iterdir()) / 2**20:.1f} MB")


if __name__ == "__main__":
    main()
