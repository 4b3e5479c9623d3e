"""Synthetic training data (paper section 3.4): a torch renderer of materials on deformed planes under HDR light.

- `materials`  procedural families, tileable by construction, as `MaterialTextures` tensors; `rotate_material`
- `real`       folders of real maps (ambientCG, Poly Haven, MatSynth, plain names)
- `mesh`       the thin-plate-spline surface and ray casting against it
- `camera`     the rig (sphere of eyes, smaller sphere of targets) and OpenCV-convention poses and intrinsics
- `hdri`       equirectangular environments (files, procedural skies), GGX prefiltering, irradiance
- `shading`    GGX Cook-Torrance and the split-sum environment BRDF
- `film`       exposure, white balance, noise, tone curve, JPEG
- `render`     scenes per sample index, batched rendering, the ground truth in the camera's frame
- `dataset`    the on-disk format "mate-synth/1", its writer, `SynthDataset` and `RenderedDataset`

docs/SYNTH.md describes the data and the format for users.
"""
