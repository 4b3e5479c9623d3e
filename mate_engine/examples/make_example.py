"""Make the bundled example: a photo of ceramic tiles on a tilted plane and its relative depth map.

    python mate_engine/examples/make_example.py

writes tilted_tiles.png (512x384 RGB, a 55 degree lens, the default field of view) and tilted_tiles_depth.png
(16-bit relative depth, larger = farther) beside this script. Try:

    mate rectify mate_engine/examples/tilted_tiles.png -o rectified.png \
        --depth mate_engine/examples/tilted_tiles_depth.png
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mate_engine.geometry.plane_scene import render_plane, tile_texture
from mate_engine.maps import write_png

HERE = Path(__file__).resolve().parent


def main() -> None:
    scene = render_plane(512, 384, tile_texture(0.3, seed=3), tilt_deg=45.0, yaw_deg=15.0, fov_deg=55.0, distance=3.0)
    z = scene.depth
    relative = (z - z.min()) / (z.max() - z.min())  # what a relative depth estimator gives, up to an affine map
    write_png(HERE / "tilted_tiles.png", scene.image)
    write_png(HERE / "tilted_tiles_depth.png", np.round(relative * 65535).astype(np.uint16))


if __name__ == "__main__":
    main()
