"""Choose a checkpoint's albedo de-lighting blur and photo detail: `mate eval`'s albedo measures at each setting.

    .venv/bin/python scripts/albedo_shading_sweep.py --checkpoint runs/pred512/checkpoint --data data/eval512 \\
        --start 24 --count 24 [--geometry exact|default] [--sigmas none,0.125,0.06] \\
        [--detail-sigmas 1,2,4,8,16 --detail-shading-sigma 0.06] [--correction-weights 0,0.5,0.75]

Each held-out photo runs through the pipeline once (strength 0, seed 0, the default options) with both settings
off; then the pipeline's own post-processing (`pipeline.finished_albedo`) runs on that one result at each setting:
`--sigmas` de-lights at each blur (a fraction of the output's edge; `none`: off), with no photo detail; each of
`--detail-sigmas` keeps the photo's detail below that blur (pixels), then de-lights at `--detail-shading-sigma`;
each of `--correction-weights` scales the model's change of the photo by that weight (0: the photo itself) after
the photo detail at `--correction-detail-px` (default: the checkpoint's own), then de-lights at
`--detail-shading-sigma` (does trusting the model less help?).
Each variant then gets the band outside an irregular region filled with the region's mean, as the pipeline
does after its post-processing (`maps.region_mean_fill`). Every variant, and the classical and identity
baselines, is scored by `mate eval`'s `evaluate` (on the default
geometry path: registered into the truth's frame). Choose on photos the reported tables do not use
(docs/TRAINING.md, "Albedo de-lighting" and "Photo detail"), then ship with `scripts/ship_weights.py
--albedo-shading-sigma` and `--albedo-detail-sigma-px`.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import numpy as np

from mate_engine.evaluation.baselines import classical_maps, identity_maps
from mate_engine.evaluation.report import Engine, EvalSample, baseline_engine, evaluate, load_eval_samples
from mate_engine.extraction import ExtractOptions
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.geometry.rectify import Rectified
from mate_engine.maps import MaterialMaps, region_mean_fill
from mate_engine.models.depth_net import load_depth_provider
from mate_engine.pipeline import ExtractionPipeline, OutputFrame, finished_albedo

CachedRun = Callable[[EvalSample, RectifyRequest], tuple[MaterialMaps, OutputFrame]]


def _sigma(text: str) -> float | None:
    return None if text == "none" else float(text)


def cached_runs(pipeline: ExtractionPipeline, options: ExtractOptions) -> CachedRun:
    """(sample, request) -> the pipeline's maps with both settings off and its output frame, run once per sample."""
    runs: dict[str, tuple[MaterialMaps, OutputFrame]] = {}

    def get(sample: EvalSample, request: RectifyRequest) -> tuple[MaterialMaps, OutputFrame]:
        if sample.name not in runs:
            runs.clear()  # every variant of a sample runs before the next sample: keep one
            result = pipeline.run(request, options)
            runs[sample.name] = (result.maps, pipeline.output_frame(result.rectified, options))
        return runs[sample.name]

    return get


def post_processed(options: ExtractOptions, run: CachedRun, shading: float | None, detail: float | None) -> Engine:
    """An engine: the cached result's albedo post-processed as the pipeline does at (shading sigma, detail px)."""

    def engine(sample: EvalSample, request: RectifyRequest, rect: Rectified) -> MaterialMaps:
        maps, frame = run(sample, request)
        albedo = finished_albedo(maps.albedo, frame, options.tileable, shading, detail)
        return region_mean_fill(dataclasses.replace(maps, albedo=albedo), frame.region)

    return engine


def shrunk(options: ExtractOptions, run: CachedRun, weight: float, detail: float, shading: float | None) -> Engine:
    """An engine: the photo plus `weight` times the model's change of it (photo detail at `detail` px), then
    de-lit at `shading`."""

    def engine(sample: EvalSample, request: RectifyRequest, rect: Rectified) -> MaterialMaps:
        maps, frame = run(sample, request)
        albedo = finished_albedo(maps.albedo, frame, options.tileable, None, detail)
        inside = frame.region[..., None]
        albedo = np.where(inside, np.clip(frame.photo + weight * (albedo - frame.photo), 0.0, 1.0), albedo)
        albedo = finished_albedo(albedo.astype(np.float32), frame, options.tileable, shading, None)
        return region_mean_fill(dataclasses.replace(maps, albedo=albedo), frame.region)

    return engine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", default="data/eval512")
    parser.add_argument("--start", type=int, default=24, help="first held-out photo used")
    parser.add_argument("--count", type=int, default=24)
    parser.add_argument("--geometry", choices=("exact", "default"), default="exact")
    parser.add_argument("--sigmas", default="none,0.125,0.09,0.06,0.04,0.03", help="de-lighting blurs, or none")
    parser.add_argument("--detail-sigmas", default="", help="photo detail blurs (pixels) to try, comma-separated")
    parser.add_argument("--detail-shading-sigma", type=_sigma, default=0.06, help="the de-lighting after them")
    parser.add_argument("--correction-weights", default="", help="weights of the model's change of the photo")
    parser.add_argument("--correction-detail-px", type=float, default=None, help="their photo detail blur")
    args = parser.parse_args()
    samples = load_eval_samples(args.data, limit=args.start + args.count)[args.start :]
    if not samples:
        parser.error(f"no held-out samples from {args.start} in {args.data}")
    provider = load_depth_provider("builtin")
    pipeline = ExtractionPipeline.load(args.checkpoint, depth_provider=provider)
    correction_detail = args.correction_detail_px or pipeline.albedo_detail_sigma_px
    if args.correction_weights and correction_detail is None:
        parser.error("--correction-weights: the checkpoint keeps no photo detail; give --correction-detail-px")
    pipeline.albedo_shading_sigma, pipeline.albedo_detail_sigma_px = None, None
    options = ExtractOptions(seed=0)
    run = cached_runs(pipeline, options)
    engines: dict[str, Engine] = {}
    for text in args.sigmas.split(","):
        sigma = _sigma(text)
        name = "as made" if sigma is None else f"sigma {sigma:g}"
        engines[name] = post_processed(options, run, sigma, None)
    for text in filter(None, args.detail_sigmas.split(",")):
        detail, shading = float(text), args.detail_shading_sigma
        engines[f"detail {detail:g} px, sigma {shading}"] = post_processed(options, run, shading, detail)
    for text in filter(None, args.correction_weights.split(",")):
        weight, shading = float(text), args.detail_shading_sigma
        assert correction_detail is not None
        name = f"weight {weight:g}, detail {correction_detail:g} px, sigma {shading}"
        engines[name] = shrunk(options, run, weight, correction_detail, shading)
    engines["classical"] = baseline_engine(classical_maps)
    engines["identity"] = baseline_engine(identity_maps)
    report = evaluate(samples, engines, provider, geometry=args.geometry).to_json()
    print(f"{len(samples)} photos from {args.start} of {args.data}, geometry {args.geometry}, "
          f"checkpoint {args.checkpoint}\n")  # fmt: skip
    materials = list(report["per_material_ncc"])
    print("| albedo | NCC | SSIM | " + " | ".join(f"NCC {m}" for m in materials) + " |")
    print("|---" * (3 + len(materials)) + "|")
    for name, maps in report["engines"].items():
        per = " | ".join(f"{report['per_material_ncc'][m][name]['albedo']:.3f}" for m in materials)
        print(f"| {name} | {maps['albedo']['ncc']:.3f} | {maps['albedo']['ssim']:.3f} | {per} |")


if __name__ == "__main__":
    main()
