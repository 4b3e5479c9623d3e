"""Choose a checkpoint's albedo de-lighting blur and photo detail: albedo NCC and SSIM against the truth.

    .venv/bin/python scripts/albedo_shading_sweep.py --checkpoint runs/pred512/checkpoint --data data/eval512 \\
        --start 24 --count 24 [--detail-sigmas 1,2,4,8,16 --detail-shading-sigma 0.06]

Each held-out photo (geometry known, as `mate eval --geometry exact`, strength 0, seed 0) runs through the pipeline
once with the de-lighting off; then the pipeline's own `delit_albedo` divides the shading out at each sigma (a
fraction of the output's edge). With `--detail-sigmas`, also the pipeline's `photo_detail_albedo` at each blur
(pixels), then the de-lighting at `--detail-shading-sigma`. The classical and identity baselines are scored beside.
Choose on photos the reported tables do not use (docs/TRAINING.md, "Albedo de-lighting" and "Photo detail"), then
ship with `scripts/ship_weights.py --albedo-shading-sigma` and `--albedo-detail-sigma-px`.
"""

from __future__ import annotations

import argparse

import numpy as np

from mate_engine.evaluation.baselines import classical_maps, identity_maps
from mate_engine.evaluation.metrics import map_channels, resize_maps, ssim, structure_ncc
from mate_engine.evaluation.report import load_eval_samples, output_frame
from mate_engine.geometry.rectify import rectify_request
from mate_engine.maps import MaterialMaps
from mate_engine.pipeline import ExtractionPipeline, ExtractOptions


def albedo_scores(maps: MaterialMaps, truth: MaterialMaps) -> tuple[float, float]:
    """(NCC, SSIM) of the albedo of `maps`, resampled to the truth's size."""
    pred = map_channels(resize_maps(maps, truth.albedo.shape[:2]), "albedo")
    true = map_channels(truth, "albedo")
    return structure_ncc(pred, true), ssim(pred, true)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", default="data/eval512")
    parser.add_argument("--start", type=int, default=24, help="first held-out photo used")
    parser.add_argument("--count", type=int, default=24)
    parser.add_argument("--sigmas", default="0.125,0.09,0.06,0.04,0.03")
    parser.add_argument("--detail-sigmas", default="", help="photo detail blurs (pixels) to try, comma-separated")
    parser.add_argument("--detail-shading-sigma", type=float, default=0.06, help="the de-lighting after them")
    args = parser.parse_args()
    sigmas = [float(v) for v in args.sigmas.split(",")]
    details = [float(v) for v in args.detail_sigmas.split(",") if v]
    samples = load_eval_samples(args.data, limit=args.start + args.count)[args.start :]
    if not samples:
        parser.error(f"no held-out samples from {args.start} in {args.data}")
    pipeline = ExtractionPipeline.load(args.checkpoint)
    pipeline.albedo_shading_sigma = None
    pipeline.albedo_detail_sigma_px = None
    rows: dict[str, list[tuple[float, float]]] = {}
    for sample in samples:
        request = sample.user_request("exact")
        options = ExtractOptions(seed=0)
        result = pipeline.run(request, options)
        frame = pipeline.output_frame(result.rectified, options)
        rows.setdefault("as made", []).append(albedo_scores(result.maps, sample.truth))
        for sigma in sigmas:
            pipeline.albedo_shading_sigma = sigma
            albedo = pipeline.delit_albedo(result.maps.albedo, frame, options)
            pipeline.albedo_shading_sigma = None
            delit = MaterialMaps(
                albedo=albedo, normal=result.maps.normal, roughness=result.maps.roughness, height=result.maps.height
            )
            rows.setdefault(f"sigma {sigma:g}", []).append(albedo_scores(delit, sample.truth))
        for detail in details:
            pipeline.albedo_detail_sigma_px, pipeline.albedo_shading_sigma = detail, args.detail_shading_sigma
            albedo = pipeline.photo_detail_albedo(result.maps.albedo, frame, options)
            albedo = pipeline.delit_albedo(albedo, frame, options)
            pipeline.albedo_detail_sigma_px, pipeline.albedo_shading_sigma = None, None
            kept = MaterialMaps(
                albedo=albedo, normal=result.maps.normal, roughness=result.maps.roughness, height=result.maps.height
            )
            label = f"detail {detail:g} px, sigma {args.detail_shading_sigma:g}"
            rows.setdefault(label, []).append(albedo_scores(kept, sample.truth))
        image, mask = output_frame(rectify_request(request))
        rows.setdefault("classical", []).append(albedo_scores(classical_maps(image, mask), sample.truth))
        rows.setdefault("identity", []).append(albedo_scores(identity_maps(image, mask), sample.truth))
    print(f"{len(samples)} photos from {args.start} of {args.data}, checkpoint {args.checkpoint}\n")
    print("| albedo | NCC | SSIM |\n|---|---|---|")
    for name, scores in rows.items():
        ncc, sim = np.mean(scores, axis=0)
        print(f"| {name} | {ncc:.3f} | {sim:.3f} |")


if __name__ == "__main__":
    main()
