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
from mate_engine.pipeline import whole_frame_maps

# The pipeline's inference settings a shipped diffusion checkpoint can record: (lowest, highest, lowest allowed, what
# it is; docs/TRAINING.md: "Albedo de-lighting", "Photo detail", "Normals from the photo's shading", "Albedo mixed
# with the de-lit photo", "The photo's structure at the model's level").
INFERENCE_SETTINGS: dict[str, tuple[float, float, bool, str]] = {
    "albedo_shading_sigma": (0.0, 1.0, False, "the blur (a fraction of the output edge) of the shading the pipeline "
                             "divides out of the albedo"),
    "albedo_detail_sigma_px": (0.0, 64.0, False, "the blur (pixels) of the albedo's change of the photo, so finer "
                               "detail is the photo's"),
    "normal_photo_weight": (0.0, 1.0, True, "the share of the normals' slopes taken from the photo's own relief"),
    "albedo_photo_weight": (0.0, 1.0, True, "the share of the albedo taken from the photo, de-lit as the classical "
                            "baseline de-lights it"),
    "albedo_structure_sigma": (0.0, 1.0, False, "the blur (a fraction of the output edge) below which the albedo's "
                               "structure is the photo's, at the model's typical level and contrast"),
    "albedo_structure_weight": (0.0, 1.0, False, "the share of the albedo so structured (the rest: the model's "
                                "albedo as it was)"),
}  # fmt: skip


def _interval(low: float, high: float, closed_low: bool) -> str:
    return f"{'[' if closed_low else '('}{low:g}, {high:g}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("destination", type=Path)
    parser.add_argument("--half", action="store_true", help="store floating-point weights as float16")
    parser.add_argument("--card", type=Path, default=None, help="Markdown appended to the model card")
    parser.add_argument("--version", default=None, help="the shipped version (default: the checkpoint's)")
    for key, (low, high, closed_low, what) in INFERENCE_SETTINGS.items():
        parser.add_argument(
            "--" + key.replace("_", "-"), type=float, default=None,
            help=f"diffusion: {what}, recorded as inference.{key}, in {_interval(low, high, closed_low)}",
        )  # fmt: skip
    parser.add_argument(
        "--predictor-whole-frame", default=None, metavar="MAPS",
        help="diffusion: comma-separated maps (of albedo, normal, roughness, height) a windowed predictor takes from "
        "one pass over the whole frame, recorded as inference.predictor_whole_frame; '' for none",
    )  # fmt: skip
    parser.add_argument(
        "--clear", action="append", default=[], choices=sorted(INFERENCE_SETTINGS), metavar="SETTING",
        help="diffusion: drop this inference setting (repeatable), e.g. one a newer setting replaces",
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
    for key, (low, high, closed_low, _) in INFERENCE_SETTINGS.items():
        value = getattr(args, key)
        if value is None:
            continue
        flag = "--" + key.replace("_", "-")
        if info.kind != "diffusion" or not (low <= value if closed_low else low < value) or value > high:
            parser.error(
                f"{flag} needs a diffusion checkpoint and a value in {'[' if closed_low else '('}{low:g}, {high:g}]"
            )
        extra["inference"] = {**extra.get("inference", {}), key: value}
    if args.predictor_whole_frame is not None:
        names = [n for n in args.predictor_whole_frame.split(",") if n]
        try:
            whole_frame_maps(names)
        except InputError as err:
            parser.error(f"--predictor-whole-frame: {err.message}")
        if info.kind != "diffusion":
            parser.error("--predictor-whole-frame needs a diffusion checkpoint")
        extra["inference"] = {**extra.get("inference", {}), "predictor_whole_frame": names}
    for key in args.clear:
        if info.kind != "diffusion":
            parser.error("--clear needs a diffusion checkpoint")
        extra["inference"] = {k: v for k, v in extra.get("inference", {}).items() if k != key}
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
