"""The contact sheet of `mate eval --sheet`: one row a held-out photo, to judge a model by looking first.

Columns: the photo; then albedo, normal, roughness and height of the truth and of each engine shown (by default
MatE's diffusion engine and the classical baseline), every map as the result zip stores it (normals n * 0.5 + 0.5,
height stretched to its range) at one thumbnail size, under a header naming the columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mate_engine.maps import MaterialMaps

MAPS = ("albedo", "normal", "roughness", "height")
GAP = 4
HEADER = 22


@dataclass
class SheetRow:
    photo: np.ndarray  # HxWx3 uint8, the photo as the user gave it
    truth: MaterialMaps
    engines: dict[str, MaterialMaps]  # engine name -> its maps, in display order


def map_picture(maps: MaterialMaps, name: str, edge: int) -> np.ndarray:
    """One map as an edge x edge x 3 uint8 picture."""
    if name == "albedo":
        x = maps.albedo
    elif name == "normal":
        x = maps.normal * 0.5 + 0.5
    elif name == "roughness":
        x = maps.roughness
    else:
        h = maps.height.astype(np.float32)
        span = float(h.max() - h.min())
        x = (h - h.min()) / span if span > 1e-8 else np.zeros_like(h)
    x = np.clip(np.asarray(x, np.float32), 0, 1)
    if x.ndim == 2:
        x = np.repeat(x[..., None], 3, axis=2)
    return fit(np.round(x * 255).astype(np.uint8), edge)


def fit(picture: np.ndarray, edge: int) -> np.ndarray:
    """An HxWx3 uint8 picture letterboxed (white) into edge x edge, aspect kept."""
    h, w = picture.shape[:2]
    scale = edge / max(h, w)
    small = cv2.resize(picture, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    out = np.full((edge, edge, 3), 255, np.uint8)
    y0, x0 = (edge - small.shape[0]) // 2, (edge - small.shape[1]) // 2
    out[y0 : y0 + small.shape[0], x0 : x0 + small.shape[1]] = small
    return out


def contact_sheet(rows: list[SheetRow], edge: int = 96) -> np.ndarray:
    """The sheet as one HxWx3 uint8 image (RGB)."""
    if not rows:
        raise ValueError("a contact sheet needs at least one row")
    groups = ["truth", *rows[0].engines]
    columns = 1 + len(groups) * len(MAPS)
    width = GAP + columns * (edge + GAP)
    height = HEADER + GAP + len(rows) * (edge + GAP)
    sheet = np.full((height, width, 3), 255, np.uint8)
    labels = ["photo"] + [f"{group} {name}" for group in groups for name in MAPS]
    for j, label in enumerate(labels):
        x = GAP + j * (edge + GAP)
        scale = 0.36 * edge / 128  # the label fits its column at any thumbnail size
        cv2.putText(sheet, label, (x, HEADER - 7), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    for i, row in enumerate(rows):
        pictures = [fit(row.photo, edge)]
        for maps in [row.truth, *row.engines.values()]:
            pictures += [map_picture(maps, name, edge) for name in MAPS]
        y = HEADER + GAP + i * (edge + GAP)
        for j, picture in enumerate(pictures):
            x = GAP + j * (edge + GAP)
            sheet[y : y + edge, x : x + edge] = picture
    return sheet
