"""`mate eval`: engines against ground truth on a synthetic data set, per map, beside the two baselines.

Every engine sees the same input as a user would give it: the photo, its material mask and the camera's field of
view (what EXIF would say), and with `geometry="exact"` also the render's metric depth. Every engine works on the one
coarse rectification that gives, letterboxed to a square. With the exact geometry that square is the truth's frame
(the ground truth covers the bounding square of the masked surface, see synth/render.py) and predictions are only
resized to it; on the default path (photo and region only) each output is first carried into the truth's frame
through the photo (registration.py), so zero-lag measures judge the maps rather than the frame. Then metrics.py
compares them. LPIPS and CLIP need pretrained weights that cannot be downloaded here: they are reported as
"n/a (no weights)".

A second table measures rectification itself: the rectified photo taken as an albedo guess, with no rectification,
with the built-in depth network, with the default path (the plane from the photo's straight edges, or none when it
is not trusted: geometry.rectify.rectify_default) and with the render's true depth (an upper bound), against the
true albedo.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mate_engine.evaluation.baselines import classical_maps, identity_maps
from mate_engine.evaluation.contact_sheet import SheetRow
from mate_engine.evaluation.metrics import (
    HIGHER_IS_BETTER,
    MEASURE_NAMES,
    compare_maps,
    spectrum_distance,
    ssim,
    stats_distance,
)
from mate_engine.evaluation.registration import Registration, register
from mate_engine.evaluation.targets import TargetCheck, check_targets
from mate_engine.evaluation.targets import markdown_lines as target_lines
from mate_engine.geometry.camera import Intrinsics
from mate_engine.geometry.depth import DepthProvider
from mate_engine.geometry.inputs import RectifyMode, RectifyRequest
from mate_engine.geometry.rectify import Rectified, rectify_default, rectify_request
from mate_engine.maps import MAP_NAMES, MaterialMaps
from mate_engine.models.codec import letterbox_square, output_square
from mate_engine.options import DepthMode

NOT_AVAILABLE = "n/a (no weights)"
MEASURES = ("ssim", "stats", "spectrum")
GEOMETRIES = ("default", "exact")
REFERENCES = ("constant", "unrelated")  # engines that calibrate the measures; never the best "method"
MODEL_ENGINE = "diffusion"  # the engine the extraction targets (targets.py) are checked for
Geometry = Literal["default", "exact"]


@dataclass
class EvalSample:
    """One synthetic photo and its truth."""

    name: str
    image: np.ndarray  # HxWx3 uint8
    mask: np.ndarray  # HxW bool
    depth: np.ndarray  # HxW float32 camera z (0 off the surface)
    fov_deg: float
    truth: MaterialMaps
    material: str = ""
    hdri: str = ""

    def request(self, depth: np.ndarray | None = None, depth_mode: DepthMode = "relative") -> RectifyRequest:
        mode: RectifyMode = "depth" if depth is not None else "none"
        return RectifyRequest(
            image=self.image, mask=self.mask, depth=depth, depth_mode=depth_mode, mode=mode, fov_deg=self.fov_deg
        )

    def user_request(self, geometry: Geometry) -> RectifyRequest:
        """What the engines are given. "default": the photo and its region only (the product's default geometry
        path); "exact": with the render's metric depth, so the output is in the truth's frame and zero-lag
        measures judge the maps alone."""
        if geometry == "exact":
            return self.request(true_depth_as_relative(self), depth_mode="metric")
        return RectifyRequest(image=self.image, mask=self.mask, mode="auto", fov_deg=self.fov_deg)


def load_eval_samples(
    data: str | os.PathLike[str], real_only: bool = True, limit: int | None = None
) -> list[EvalSample]:
    """Samples of a `mate synth` folder. `real_only`: keep those whose material came from the real folder and whose
    light from an HDRI file (the held-out split), dropping procedural materials and skies."""
    from mate_engine.synth.dataset import SynthDataset

    root = Path(data)
    ds = SynthDataset(os.fspath(root))
    names = sorted(p.name for p in (root / "samples").iterdir() if p.is_dir() and not p.name.startswith("."))
    out: list[EvalSample] = []
    for i, name in enumerate(names[: len(ds)]):
        meta = json.loads((root / "samples" / name / "meta.json").read_text())
        material = meta.get("material", {})
        hdri = str(meta.get("hdri", ""))
        if real_only and (material.get("family") != "real" or not hdri.lower().endswith((".hdr", ".exr"))):
            continue
        s = ds[i]
        k = s["K"].numpy()
        w = s["image"].shape[-1]
        out.append(
            EvalSample(
                name=name,
                image=np.round(s["image"].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                mask=s["mask"][0].numpy() > 0.5,
                depth=s["depth"][0].numpy().astype(np.float32),
                fov_deg=float(np.degrees(2 * math.atan(w / (2 * float(k[0, 0]))))),
                truth=MaterialMaps(
                    albedo=s["albedo"].permute(1, 2, 0).numpy(),
                    normal=s["normal"].permute(1, 2, 0).numpy(),
                    roughness=s["roughness"][0].numpy(),
                    height=s["height"][0].numpy(),
                ),
                material=str(material.get("name", "")),
                hdri=hdri,
            )
        )
        if limit is not None and len(out) >= limit:
            break
    return out


def letterbox(rect: Rectified) -> tuple[np.ndarray, np.ndarray]:
    """The rectified image (HxWx3) and mask padded to a centred square: the truth's frame with the exact geometry."""
    return letterbox_square(rect.image, rect.mask)


def output_frame(rect: Rectified) -> tuple[np.ndarray, np.ndarray]:
    """The rectified image (SxSx3) and mask in the frame of a default (tileable) extraction (codec.output_square),
    what every engine here is given."""
    return output_square(rect.image, rect.mask, tileable=True)


def frame_is_cut(rect: Rectified) -> bool:
    """Whether the output's frame is a cut-out of the truth's (a filled region's centred square), not the letterbox."""
    return output_frame(rect)[1].shape != letterbox(rect)[1].shape


def true_depth_as_relative(sample: EvalSample) -> np.ndarray:
    """The render's camera z with the off-surface zeros replaced by the surface's median (HxW float32)."""
    valid = sample.mask & (sample.depth > 0)
    fill = float(np.median(sample.depth[valid])) if valid.any() else 1.0
    return np.where(valid, sample.depth, fill).astype(np.float32)


# An engine: (sample, the request it is given, the coarse rectification of that request) -> predicted maps.
Engine = Callable[[EvalSample, RectifyRequest, Rectified], MaterialMaps]


def baseline_engine(method: Callable[[np.ndarray, np.ndarray | None], MaterialMaps]) -> Engine:
    def run(sample: EvalSample, request: RectifyRequest, rect: Rectified) -> MaterialMaps:
        image, mask = output_frame(rect)
        return method(image, mask)

    return run


def constant_engine(sample: EvalSample, request: RectifyRequest, rect: Rectified) -> MaterialMaps:
    """A reference, not a method: the region's mean colour, a flat normal, constant roughness and height. What a
    structure measure gives for no structure at all (NCC 0)."""
    base = identity_maps(*output_frame(rect))
    mean = base.albedo.reshape(-1, 3).mean(0)
    return MaterialMaps(
        albedo=np.broadcast_to(mean, base.albedo.shape).astype(np.float32).copy(),
        normal=base.normal,
        roughness=base.roughness,
        height=base.height,
    )


def unrelated_engine(samples: Sequence[EvalSample]) -> Engine:
    """A reference, not a method: the true maps of another sample (a real material, of the right kind of colours
    and grain, in the wrong place). What a structure measure gives for a plausible texture that does not follow
    the photo (NCC about 0), while statistics and spectrum distances can score it well."""
    names = [s.name for s in samples]

    def run(sample: EvalSample, request: RectifyRequest, rect: Rectified) -> MaterialMaps:
        other = samples[(names.index(sample.name) + max(1, len(samples) // 2)) % len(samples)]
        return other.truth

    return run


def diffusion_engine(
    checkpoint: str | None,
    steps: int | None,
    size: int | None,
    depth_provider: DepthProvider | None = None,
    device: str = "cpu",
    strength: float | None = None,
    albedo_settings: tuple[float | None, float | None] | None = None,
) -> Engine:
    """The full pipeline on the request a user would give (the default geometry path uses `depth_provider`).
    `albedo_settings`: (de-lighting sigma, photo detail sigma in px) instead of the checkpoint's own (a training
    run's checkpoint carries none)."""
    from mate_engine.extraction import ExtractOptions
    from mate_engine.pipeline import ExtractionPipeline

    pipeline = ExtractionPipeline.load(checkpoint, device=device, depth_provider=depth_provider)
    if albedo_settings is not None:
        pipeline.albedo_shading_sigma, pipeline.albedo_detail_sigma_px = albedo_settings
    options = ExtractOptions(seed=0)
    if steps is not None:
        options.steps = steps
    if size is not None:
        options.size = size
    if strength is not None:
        options.strength = strength

    def run(sample: EvalSample, request: RectifyRequest, rect: Rectified) -> MaterialMaps:
        return pipeline.run(request, options).maps

    return run


@dataclass
class EvalReport:
    engines: dict[str, dict[str, dict[str, float]]]  # engine -> map -> measure -> mean
    rectification: dict[str, dict[str, float]]  # method -> measure -> mean (rectified photo vs true albedo)
    depth: dict[str, float]  # the depth network's aligned AbsRel / delta1
    samples: list[dict[str, Any]] = field(default_factory=list)  # per sample, per engine
    info: dict[str, Any] = field(default_factory=dict)
    sheet: list[SheetRow] = field(default_factory=list)  # the first samples' maps, for the contact sheet

    def per_material(self) -> dict[str, dict[str, dict[str, float]]]:
        """material -> engine -> map -> mean NCC over that material's samples (a mean over a mixed set can hide a
        material where an engine loses, or one whose truth has no structure to find, such as flat normals)."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for material in sorted({str(r["material"]) for r in self.samples}):
            rows = [r for r in self.samples if r["material"] == material]
            out[material] = {
                engine: {m: float(np.mean([r[engine][m]["ncc"] for r in rows])) for m in MAP_NAMES}
                for engine in self.engines
            }
        return out

    @cached_property
    def target_checks(self) -> list[TargetCheck]:
        """The extraction targets' verdicts for MODEL_ENGINE (targets.py), checked once for the Markdown and JSON."""
        return check_targets(self, MODEL_ENGINE)

    def paired_difference(
        self,
        engine: str,
        reference: str | float,
        map_name: str = "albedo",
        measure: str = "ncc",
        draws: int = 2000,
    ) -> tuple[float, float, float]:
        """(mean, 5th, 95th percentile) of `engine`'s measure minus `reference`'s over the photos, the interval
        from resampling the photos with replacement (paired: both engines on the same draw). It says how far a
        difference between two engines on so few photos could be the photos' choice; not the training run's own
        spread, which a second checkpoint of the same run shows. A number as `reference` is a fixed bound."""

        def against(row: dict[str, Any]) -> float:
            return float(reference) if not isinstance(reference, str) else float(row[reference][map_name][measure])

        diffs = np.array([r[engine][map_name][measure] - against(r) for r in self.samples])
        if diffs.size == 0:
            raise ValueError("no samples to compare")
        rng = np.random.default_rng(0)
        means = diffs[rng.integers(0, diffs.size, size=(draws, diffs.size))].mean(axis=1)
        low, high = np.percentile(means, [5, 95])
        return float(diffs.mean()), float(low), float(high)

    def to_json(self) -> dict[str, Any]:
        return {
            "engines": self.engines,
            "per_material_ncc": self.per_material(),
            "rectification": self.rectification,
            "depth_network": self.depth,
            "lpips": NOT_AVAILABLE,
            "clip": NOT_AVAILABLE,
            "info": self.info,
            "targets": [t.to_json() for t in self.target_checks],
            "samples": self.samples,
        }


def _mean_tables(rows: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name in MAP_NAMES:
        keys = rows[0][name].keys()
        out[name] = {k: float(np.mean([r[name][k] for r in rows])) for k in keys}
    return out


def _albedo_measures(pred: np.ndarray, true: np.ndarray) -> dict[str, float]:
    import cv2

    h, w = true.shape[:2]
    p = np.clip(cv2.resize(pred, (w, h), interpolation=cv2.INTER_AREA), 0, 1)
    return {"ssim": ssim(p, true), "stats": stats_distance(p, true), "spectrum": spectrum_distance(p, true)}


def _as_albedo(rect: Rectified) -> np.ndarray:
    """The letterboxed rectified photo as the identity baseline takes it (outside the mask: the mean inside)."""
    return identity_maps(*letterbox(rect)).albedo


def _depth_accuracy(pred: np.ndarray, sample: EvalSample) -> dict[str, float]:
    """AbsRel and delta1 of the relative prediction after least-squares scale and shift, over the surface."""
    valid = sample.mask & (sample.depth > 0)
    p, t = pred[valid].astype(np.float64), sample.depth[valid].astype(np.float64)
    a = np.stack([p, np.ones_like(p)], 1)
    (s, b), *_ = np.linalg.lstsq(a, t, rcond=None)
    aligned = np.maximum(s * p + b, 1e-6)
    ratio = np.maximum(aligned / t, t / aligned)
    return {"abs_rel": float(np.mean(np.abs(aligned - t) / t)), "delta1": float(np.mean(ratio < 1.25))}


def _registration(
    sample: EvalSample, request: RectifyRequest, depth_provider: DepthProvider | None
) -> Registration | None:
    """How the output of `request` lies in the truth's frame (registration.py); None when it cannot be traced (the
    output is then scored as it is, which at zero lag is about 0)."""
    try:
        return register(request, sample.user_request("exact"), depth_provider, sample.truth.albedo.shape[:2])
    except ValueError:
        return None


def _default_path_measures(sample: EvalSample) -> dict[str, float]:
    """The default path's rectification (no depth) against the true albedo, and whether it rectified (1) or fell
    back to none (0)."""
    h, w = sample.mask.shape
    rect, _ = rectify_default(sample.image, sample.mask, Intrinsics.resolve(w, h, sample.fov_deg))
    return {**_albedo_measures(_as_albedo(rect), sample.truth.albedo), "rectified": float(rect.method == "plane")}


def evaluate(
    samples: Sequence[EvalSample],
    engines: dict[str, Engine],
    depth_provider: DepthProvider | None,
    progress: bool = True,
    geometry: Geometry = "default",
    sheet_rows: int = 0,
    sheet_engines: Sequence[str] = ("diffusion", "classical"),
) -> EvalReport:
    """Run every engine on every sample; mean the measures. Every engine is given `sample.user_request(geometry)`
    and, for the baselines, its rectification (with `depth_provider` on the default path; None: no rectification
    there). The first `sheet_rows` samples keep the maps of `sheet_engines` (those that ran) for a contact sheet."""
    from tqdm import tqdm

    if not samples:
        raise ValueError("no samples to evaluate")
    per_engine: dict[str, list[dict[str, dict[str, float]]]] = {name: [] for name in engines}
    rect_rows: dict[str, list[dict[str, float]]] = {
        "none": [],
        "depth network": [],
        "default path": [],
        "true depth": [],
    }
    depth_rows: list[dict[str, float]] = []
    timings: dict[str, float] = {name: 0.0 for name in engines}
    covered: list[float] = []  # default geometry: share of the truth's frame each output covers once registered
    records = []
    sheet: list[SheetRow] = []
    for sample in tqdm(samples, desc="eval", file=sys.stderr, disable=not progress):
        depth = depth_provider.estimate(sample.image) if depth_provider is not None else None
        request = sample.user_request(geometry)
        rect = rectify_request(request, depth_provider=depth_provider)
        record: dict[str, Any] = {"name": sample.name, "material": sample.material, "hdri": sample.hdri}
        registration = None
        if geometry == "default" or frame_is_cut(rect):
            registration = _registration(sample, request, depth_provider)
            record["registered"] = registration is not None
        shown: dict[str, MaterialMaps] = {}
        for name, engine in engines.items():
            t0 = time.perf_counter()
            maps = engine(sample, request, rect)
            timings[name] += time.perf_counter() - t0
            if name in sheet_engines:
                shown[name] = maps
            if registration is not None:
                maps, inside = registration.to_truth(maps, sample.truth.albedo.shape[:2])
                record["covered"] = round(float(inside.mean()), 4)
            scores = compare_maps(maps, sample.truth)
            per_engine[name].append(scores)
            record[name] = scores
        truth = sample.truth.albedo
        rect_rows["none"].append(_albedo_measures(_as_albedo(rectify_request(sample.request(None))), truth))
        rect_rows["true depth"].append(
            _albedo_measures(_as_albedo(rectify_request(sample.request(true_depth_as_relative(sample)))), truth)
        )
        rect_rows["default path"].append(_default_path_measures(sample))
        if depth is not None:
            by_network = rectify_request(
                sample.request(depth, depth_provider.depth_mode if depth_provider else "relative")
            )
            rect_rows["depth network"].append(_albedo_measures(_as_albedo(by_network), truth))
            depth_rows.append(_depth_accuracy(depth, sample))
        if "covered" in record:
            covered.append(record["covered"])
        records.append(record)
        if len(sheet) < sheet_rows:
            sheet.append(SheetRow(photo=sample.image, truth=sample.truth, engines=shown))
    rectification = {
        k: {m: float(np.mean([r[m] for r in rows])) for m in rows[0]} for k, rows in rect_rows.items() if rows
    }
    depth_summary = {k: float(np.mean([r[k] for r in depth_rows])) for k in ("abs_rel", "delta1")} if depth_rows else {}
    info: dict[str, Any] = {
        "count": len(samples),
        "geometry": geometry,
        "materials": sorted({s.material for s in samples}),
        "hdris": sorted({s.hdri for s in samples}),
        "seconds_per_sample": {k: round(v / len(samples), 3) for k, v in timings.items()},
    }
    if geometry == "default":
        info["registered"] = sum(bool(r.get("registered")) for r in records)
        info["covered"] = round(float(np.mean(covered)), 4) if covered else 0.0
    return EvalReport(
        engines={name: _mean_tables(rows) for name, rows in per_engine.items()},
        rectification=rectification,
        depth=depth_summary,
        samples=records,
        info=info,
        sheet=sheet,
    )


# ---------------------------------------------------------------------------------------------------------------
# Markdown


def _best(values: dict[str, float], higher_is_better: bool) -> str:
    return (max if higher_is_better else min)(values, key=lambda k: values[k])


def markdown(report: EvalReport, title: str = "Evaluation") -> str:
    """The report as Markdown tables: per map and measure, one column per engine; the best in bold."""
    engines = list(report.engines)
    lines = [f"## {title}", ""]
    info = report.info
    if info:
        lines += [
            f"{info.get('count')} samples; materials: {', '.join(info.get('materials', []))}; "
            f"HDRIs: {', '.join(info.get('hdris', []))}; geometry: {info.get('geometry', 'default')}. "
            f"The best method in bold; {' and '.join(REFERENCES)} are references, not methods.",
            "",
        ]
        if "registered" in info:
            lines += [
                f"Outputs registered to the truth's frame through the photo (registration.py): {info['registered']} "
                f"of {info.get('count')}; they cover {float(info.get('covered', 0.0)):.0%} of it on average.",
                "",
            ]
    lines += ["| map | measure | " + " | ".join(engines) + " |", "|---|---|" + "---|" * len(engines)]
    for name in MAP_NAMES:
        for measure, measure_name in MEASURE_NAMES.items():
            if measure not in report.engines[engines[0]][name]:
                continue
            higher = measure in HIGHER_IS_BETTER
            label = f"{measure_name} {'↑' if higher else '↓'}"
            values = {e: report.engines[e][name][measure] for e in engines}
            methods = {e: v for e, v in values.items() if e not in REFERENCES}
            best = _best(methods, higher)
            cells = [f"**{values[e]:.3f}**" if e == best and len(engines) > 1 else f"{values[e]:.3f}" for e in engines]
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    lines += ["", f"LPIPS: {NOT_AVAILABLE}. CLIP: {NOT_AVAILABLE}.", ""]
    lines += target_lines(report.target_checks, MODEL_ENGINE)
    lines += _per_material_lines(report)
    if report.rectification:
        lines += [
            "Rectification (the rectified photo, letterboxed and filled as the identity baseline takes it, against the "
            "true albedo):",
            "",
            "| rectification | SSIM ↑ | stats distance ↓ | spectrum distance ↓ |",
            "|---|---|---|---|",
        ]
        for method, row in report.rectification.items():
            label = f"{method} (rectified {row['rectified']:.0%} of photos)" if "rectified" in row else method
            lines.append(f"| {label} | {row['ssim']:.3f} | {row['stats']:.3f} | {row['spectrum']:.3f} |")
        lines.append("")
    if report.depth:
        lines += [
            f"Built-in depth network on these photos (scale-and-shift aligned): AbsRel {report.depth['abs_rel']:.3f}, "
            f"δ<1.25 {report.depth['delta1']:.3f}.",
            "",
        ]
    return "\n".join(lines)


def _per_material_lines(report: EvalReport) -> list[str]:
    """NCC per material and map, one column per engine (the references left out)."""
    per = report.per_material()
    if len(per) < 2:
        return []
    engines = [e for e in report.engines if e not in REFERENCES]
    counts = {m: sum(r["material"] == m for r in report.samples) for m in per}
    lines = [
        "NCC per material (each material's samples; the best method in bold):",
        "",
        "| material | map | " + " | ".join(engines) + " |",
        "|---|---|" + "---|" * len(engines),
    ]
    for material, table in per.items():
        for name in MAP_NAMES:
            values = {e: table[e][name] for e in engines}
            best = _best(values, True)
            cells = [f"**{values[e]:.3f}**" if e == best and len(engines) > 1 else f"{values[e]:.3f}" for e in engines]
            lines.append(f"| {material} ({counts[material]}) | {name} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def default_engines(
    engine: str,
    checkpoint: str | None,
    steps: int | None,
    size: int | None,
    samples: Sequence[EvalSample] = (),
    depth_provider: DepthProvider | None = None,
    strength: float | None = None,
) -> dict[str, Engine]:
    """The engine asked for, always beside both baselines and, with `samples`, the two references."""
    engines: dict[str, Engine] = {}
    if engine == "diffusion":
        engines["diffusion"] = diffusion_engine(checkpoint, steps, size, depth_provider, strength=strength)
    engines["classical"] = baseline_engine(classical_maps)
    engines["identity"] = baseline_engine(identity_maps)
    if samples:
        engines["constant"] = constant_engine
        engines["unrelated"] = unrelated_engine(samples)
    return engines
