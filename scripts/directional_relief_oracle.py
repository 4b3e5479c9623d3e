"""How much better could normals be read from a photo's shading as a slope along the light than as cavities? Per
photo (geometry known), the blurred NCC with the true normals (X and Y) of the classical reading (`relief.py`:
darker detail is deeper) against the same de-lit detail read as the slope of the height along a light azimuth and
integrated (Fourier, regularised), at AZIMUTHS azimuths; the best of them is chosen with the truth, so it is a
ceiling, not a method. Also the azimuth a blind method could take, the detail's dominant gradient axis (its
structure tensor), with both of its signs.

    .venv/bin/python scripts/directional_relief_oracle.py [--data data/eval512] [--skip 24] [--limit 24]

docs/TRAINING.md, "What would close the gap", has what it gave.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from mate_engine.evaluation.baselines import NORMAL_STRENGTH, classical_maps, fill_outside
from mate_engine.evaluation.metrics import NORMAL_NCC_CHANNELS, resize_maps, structure_ncc
from mate_engine.evaluation.report import frame_is_cut, load_eval_samples, output_frame
from mate_engine.geometry.rectify import rectify_request
from mate_engine.maps import MaterialMaps, normal_from_height
from mate_engine.relief import luminance_band, read_relief

AZIMUTHS = 16
CROSS_WEIGHT = 0.1  # the integration's regulariser: how much of |k|^2 stands in where k is across the azimuth


def detail(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """HxW de-lit log-luminance band-pass of the HxWx3 image over the HxW mask (the classical reading's), 0 outside."""
    relief = read_relief(fill_outside(image, mask), mask, False)
    return np.where(mask, luminance_band(relief.log_luminance, mask, False), 0.0)


def slope_height(band: np.ndarray, azimuth: float) -> np.ndarray:
    """HxW height whose derivative along `azimuth` (radians, image x right, y down) is about the HxW `band`."""
    ky = np.fft.fftfreq(band.shape[0])[:, None]
    kx = np.fft.fftfreq(band.shape[1])[None, :]
    along = np.cos(azimuth) * kx + np.sin(azimuth) * ky
    spectrum = np.fft.fft2(band)
    height = -1j * along * spectrum / (2 * np.pi * (along**2 + CROSS_WEIGHT * (kx**2 + ky**2)) + 1e-12)
    height[0, 0] = 0.0
    return np.real(np.fft.ifft2(height))


def dominant_axis(band: np.ndarray, mask: np.ndarray) -> float:
    """The band's dominant gradient direction in radians, in [0, pi): its structure tensor's main axis."""
    gy, gx = np.gradient(band)
    jxx, jyy, jxy = (gx * gx)[mask].mean(), (gy * gy)[mask].mean(), (gx * gy)[mask].mean()
    return float(0.5 * np.arctan2(2 * jxy, jxx - jyy)) % np.pi


def normal_ncc(height: np.ndarray, truth: MaterialMaps) -> float:
    """NCC (X and Y) with the true normals of the normals of an HxW height, resized to the truth's frame."""
    made = normal_from_height(height.astype(np.float32), strength=NORMAL_STRENGTH, wrap=False)
    flat = np.zeros(height.shape, np.float32)
    maps = resize_maps(MaterialMaps(np.zeros((*height.shape, 3), np.float32), made, flat, flat), truth.albedo.shape[:2])
    return structure_ncc(maps.normal, truth.normal, NORMAL_NCC_CHANNELS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/eval512")
    parser.add_argument("--skip", type=int, default=24)
    parser.add_argument("--limit", type=int, default=24)
    args = parser.parse_args()
    samples = load_eval_samples(args.data, limit=args.skip + args.limit)[args.skip :]
    rows: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    print("| photo | material | cavities | best azimuth (deg) | its NCC | dominant axis (deg) | NCC there, +/- |")
    print("|---|---|---|---|---|---|---|")
    for sample in samples:
        rect = rectify_request(sample.user_request("exact"))
        if frame_is_cut(rect):
            continue  # zero-lag NCC needs the truth's frame
        image, mask = output_frame(rect)
        cavities = float(structure_ncc(resize_maps(classical_maps(image, mask), sample.truth.albedo.shape[:2]).normal,
                                       sample.truth.normal, NORMAL_NCC_CHANNELS))  # fmt: skip
        band = detail(image, mask)
        by_azimuth = [normal_ncc(slope_height(band, 2 * np.pi * i / AZIMUTHS), sample.truth) for i in range(AZIMUTHS)]
        best = int(np.argmax(by_azimuth))
        axis = dominant_axis(band, mask)
        at_axis = normal_ncc(slope_height(band, axis), sample.truth)
        rows[sample.material].append((cavities, by_azimuth[best], abs(at_axis)))
        print(f"| {sample.name} | {sample.material} | {cavities:+.3f} | {360 * best / AZIMUTHS:.1f} | "
              f"{by_azimuth[best]:+.3f} | {np.degrees(axis):.1f} | {at_axis:+.3f} |")  # fmt: skip
    print("\n| material | photos | cavities | best azimuth (a ceiling) | dominant axis, the right sign |")
    print("|---|---|---|---|---|")
    for material, values in sorted(rows.items()):
        means = np.mean(values, axis=0)
        print(f"| {material} | {len(values)} | {means[0]:+.3f} | {means[1]:+.3f} | {means[2]:+.3f} |")


if __name__ == "__main__":
    main()
