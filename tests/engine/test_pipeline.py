"""ExtractionPipeline end to end on a tiny random-init checkpoint: shapes, conventions, stages, info, zip, errors."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from mate_engine import checkpoint as C
from mate_engine.errors import Canceled, InputError
from mate_engine.extraction import ExtractOptions
from mate_engine.geometry.inputs import RectifyRequest
from mate_engine.maps import MaterialMaps, read_material_zip, region_mean_fill, write_material_zip
from mate_engine.models.codec import encode_condition, output_square
from mate_engine.pipeline import ExtractionPipeline, resolve_device
from tests.engine.models.test_codec import tiny_vae_folder

STAGES = ["rectifying", "encoding", "sampling", "decoding", "packaging"]


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(saved)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return C.save_random_checkpoint(tmp_path_factory.mktemp("ck") / "tiny", seed=0)


@pytest.fixture(scope="module")
def pipeline(checkpoint: Path) -> ExtractionPipeline:
    return ExtractionPipeline.load(checkpoint)


def request(h: int = 40, w: int = 56, seed: int = 0) -> RectifyRequest:
    rng = np.random.default_rng(seed)
    mask = np.zeros((h, w), bool)
    mask[4:-4, 6:-6] = True
    return RectifyRequest(image=(rng.random((h, w, 3)) * 255).astype(np.uint8), mask=mask, mode="none")


def test_run_gives_maps_in_their_conventions_with_stages_and_info(pipeline: ExtractionPipeline) -> None:
    events: list[tuple[str, int, int]] = []
    result = pipeline.run(request(), ExtractOptions(size=32, steps=3, seed=7), progress=lambda *e: events.append(e))
    maps = result.maps
    assert maps.size == (32, 32) and maps.albedo.shape == (32, 32, 3)
    assert np.allclose(np.linalg.norm(maps.normal, axis=-1), 1, atol=1e-4)
    for scalar in (maps.albedo, maps.roughness, maps.height):
        assert scalar.min() >= 0 and scalar.max() <= 1
    assert [e[0] for e in events if e[1] == 0] == STAGES  # each stage announced, in order
    assert [e for e in events if e[0] == "sampling" and e[1] > 0] == [("sampling", i, 3) for i in (1, 2, 3)]
    info = result.info
    assert list(info.timings_ms) == STAGES and all(v >= 0 for v in info.timings_ms.values())
    assert (info.seed, info.steps, info.tileable) == (7, 3, True)
    assert info.model["name"] == "random-tiny" and info.model["sha256"] == pipeline.checkpoint.sha256
    assert len(info.image_sha256) == 64
    assert result.rectified.method == "none"


def test_seed_decides_the_result(pipeline: ExtractionPipeline) -> None:
    a = pipeline.run(request(), ExtractOptions(size=32, steps=2, seed=1)).maps
    b = pipeline.run(request(), ExtractOptions(size=32, steps=2, seed=1)).maps
    c = pipeline.run(request(), ExtractOptions(size=32, steps=2, seed=2)).maps
    assert np.array_equal(a.albedo, b.albedo) and not np.array_equal(a.albedo, c.albedo)


def test_output_size_is_free_of_the_reference(pipeline: ExtractionPipeline) -> None:
    for size, shape in [(32, (24, 80)), (48, (64, 40)), (64, (40, 56))]:
        options = ExtractOptions(size=size, steps=1, reference_size=max(shape))
        assert pipeline.run(request(*shape), options).maps.size == (size, size)


def test_a_different_photo_gives_different_maps(pipeline: ExtractionPipeline) -> None:
    options = ExtractOptions(size=32, steps=2)
    a = pipeline.run(request(seed=0), options).maps
    b = pipeline.run(request(seed=1), options).maps
    assert not np.allclose(a.albedo, b.albedo)


def test_large_outputs_go_through_windows(pipeline: ExtractionPipeline) -> None:
    sizes: list[tuple[int, int]] = []
    hook = pipeline.model.main.register_forward_hook(lambda m, a, o: sizes.append(tuple(a[0].shape[-2:])))
    try:
        result = pipeline.run(request(), ExtractOptions(size=128, steps=1, window=64))
    finally:
        hook.remove()
    assert result.maps.size == (128, 128)
    assert len(sizes) == 4 and max(max(s) for s in sizes) <= 16 + 4  # 2x2 windows of 64 px (16 latent cells)


def test_zip_matches_the_contract(pipeline: ExtractionPipeline, tmp_path: Path) -> None:
    result = pipeline.run(request(), ExtractOptions(size=32, steps=2, seed=3, normal_convention="directx"))
    out = tmp_path / "out.zip"
    write_material_zip(out, result.maps, result.rectified.rgba(), result.info)
    with zipfile.ZipFile(out) as zf:
        names = set(zf.namelist())
        meta = json.loads(zf.read("material.json"))
    required = {"albedo.png", "normal.png", "roughness.png", "height.png", "rectified.png", "material.json"}
    assert required | {"material.gltf", "metallic_roughness.png"} <= names
    assert meta["format"] == "mate-material/1" and meta["size"] == [32, 32]
    assert meta["normal_convention"] == "directx" and meta["tileable"] is True
    assert (meta["seed"], meta["steps"]) == (3, 2)
    assert meta["model"]["sha256"] == C.file_sha256(pipeline.checkpoint.path / "model.safetensors")
    assert set(meta["timings_ms"]) == set(STAGES)
    assert meta["source"]["image_sha256"] == result.info.image_sha256
    maps, _ = read_material_zip(out)
    # DirectX on disk, OpenGL in memory again: the green channel round-trips.
    assert np.abs(maps.normal[..., 1] - result.maps.normal[..., 1]).mean() < 0.02


def test_cancel_between_steps(pipeline: ExtractionPipeline) -> None:
    events: list[tuple[str, int, int]] = []

    def should_cancel() -> bool:
        return any(e[0] == "sampling" and e[1] == 1 for e in events)

    with pytest.raises(Canceled):
        pipeline.run(request(), ExtractOptions(size=32, steps=5), lambda *e: events.append(e), should_cancel)
    assert max(e[1] for e in events if e[0] == "sampling") == 1


@pytest.mark.parametrize(
    ("options", "field"),
    [
        (ExtractOptions(size=30), "size"),
        (ExtractOptions(size=8192), "size"),
        (ExtractOptions(steps=0), "steps"),
        (ExtractOptions(seed=-1), "seed"),
        (ExtractOptions(guidance=-2.0), "guidance"),
        (ExtractOptions(scheduler="magic"), "scheduler"),
    ],
)
def test_bad_options_are_input_errors(pipeline: ExtractionPipeline, options: ExtractOptions, field: str) -> None:
    with pytest.raises(InputError) as info:
        pipeline.run(request(), options)
    assert info.value.field == field


def test_load_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(C, "DEFAULT_WEIGHTS_DIR", tmp_path)
    with pytest.raises(InputError, match="pass checkpoint DIR") as info:
        ExtractionPipeline.load(None)
    assert info.value.field == "checkpoint"
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="CUDA is not available"):
            resolve_device("cuda")
    with pytest.raises(InputError):
        resolve_device("tpu")


def test_codec_override_with_an_sd_vae_folder(checkpoint: Path, tmp_path: Path) -> None:
    vae = tiny_vae_folder(tmp_path)  # 2x, 4 latent channels: a stand-in for SD v1.4's vae folder
    pipe = ExtractionPipeline.load(checkpoint, codec=vae)
    assert pipe.size_multiple == 2 * 4 and pipe.codec_id == str(vae)
    result = pipe.run(request(), ExtractOptions(size=32, steps=1))  # the contract's 16 rules over the model's 8
    assert result.maps.size == (32, 32) and result.info.model["codec"] == str(vae)
    with pytest.raises(InputError) as refused:
        pipe.run(request(), ExtractOptions(size=24, steps=1))
    assert refused.value.field == "size" and "multiple of 16" in refused.value.message


def test_concat_condition_is_encoded_at_the_output_size(tmp_path: Path) -> None:
    """With concat_reference the main U-Net reads the photo encoded at the output's size, not an upsampled latent."""
    folder = C.save_random_checkpoint(tmp_path / "s2d", codec="space_to_depth", concat_reference=True)
    pipe = ExtractionPipeline.load(folder)
    inputs: list[torch.Tensor] = []
    hook = pipe.model.main.register_forward_hook(lambda m, a, o: inputs.append(a[0].detach().clone()))
    try:
        result = pipe.run(request(), ExtractOptions(size=64, steps=1, reference_size=32, tileable=False))
    finally:
        hook.remove()
    assert result.maps.size == (64, 64)
    image, mask = pipe.condition_tensors(result.rectified, 64, tileable=False)  # 1x3x64x64, 1x1x64x64
    expected, _ = encode_condition(pipe.codec, image, mask)  # 1x48x16x16
    seen = inputs[0][:, pipe.model.config.map_channels :]  # the concatenated condition
    assert seen.shape == expected.shape and torch.allclose(seen, expected)
    z_ref, _ = encode_condition(pipe.codec, *pipe.condition_tensors(result.rectified, 32, tileable=False))  # 1x48x8x8
    upsampled = torch.nn.functional.interpolate(z_ref, size=(16, 16), mode="bilinear", align_corners=False)
    assert not torch.allclose(seen, upsampled, atol=1e-2)  # what the pipeline did before: a blurred condition


def with_inference_setting(checkpoint: Path, folder: Path, key: str, value: float | list[str]) -> Path:
    """A copy of `checkpoint` in `folder` whose config.json sets inference[key] = value."""
    import shutil

    shutil.copytree(checkpoint, folder)
    config = json.loads((folder / "config.json").read_text())
    config["inference"][key] = value
    (folder / "config.json").write_text(json.dumps(config))
    return folder


def test_a_checkpoint_can_have_the_albedo_delit(
    checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """inference.albedo_shading_sigma: the pipeline divides the albedo's large-scale shading out over the region
    (mate_engine.shading), wrapping around when tileable; the other maps are untouched and the info records it.
    (The blend across a tileable output's wrap, after it, is taken out here: its own test is below.)"""
    from mate_engine import pipeline as P
    from mate_engine.shading import divide_out_shading

    monkeypatch.setattr(P, "seamless_maps", lambda maps, region: maps)
    folder = with_inference_setting(checkpoint, tmp_path / "delit", "albedo_shading_sigma", 0.25)
    plain, delit = ExtractionPipeline.load(checkpoint), ExtractionPipeline.load(folder)
    for tileable in (False, True):
        options = ExtractOptions(size=32, steps=2, seed=3, tileable=tileable)
        a, b = plain.run(request(), options), delit.run(request(), options)
        assert b.info.extra["engine"]["albedo_shading_sigma"] == 0.25
        assert a.info.extra["engine"]["albedo_shading_sigma"] is None
        region = delit.output_frame(b.rectified, options).region
        assert region.all() == tileable  # letterboxed when not tileable: the band is the region's mean (below)
        expected = divide_out_shading(a.maps.albedo, None if tileable else region, 0.25 * 32, wrap=tileable)
        np.testing.assert_allclose(b.maps.albedo[region], expected[region], atol=1e-5)
        assert not np.allclose(a.maps.albedo, b.maps.albedo, atol=1e-3)
        np.testing.assert_array_equal(a.maps.height, b.maps.height)


def test_a_checkpoint_names_the_maps_its_predictor_takes_from_the_whole_frame(checkpoint: Path, tmp_path: Path) -> None:
    """inference.predictor_whole_frame: the names reach the sampler's settings and material.json (the sampler's own
    test checks what it does with them); a name that is not a map is refused when the checkpoint loads."""
    folder = with_inference_setting(checkpoint, tmp_path / "whole", "predictor_whole_frame", ["roughness"])
    pipe = ExtractionPipeline.load(folder)
    options = ExtractOptions(size=32, steps=2, seed=3)
    assert pipe.sampler_settings(options).predictor_whole_frame == ("roughness",)
    assert pipe.run(request(), options).info.extra["engine"]["predictor_whole_frame"] == ["roughness"]
    assert ExtractionPipeline.load(checkpoint).sampler_settings(options).predictor_whole_frame == ()
    wrong = with_inference_setting(checkpoint, tmp_path / "wrong", "predictor_whole_frame", ["gloss"])
    with pytest.raises(ValueError, match="gloss"):
        ExtractionPipeline.load(wrong)


def test_a_checkpoint_can_mix_the_albedo_with_the_delit_photo(
    checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """inference.albedo_photo_weight: after its own post-processing the albedo is mixed with the output frame's
    photo de-lit as the classical baseline de-lights it (relief.delit_linear); weight 1 is that photo alone, the
    other maps are untouched and the info records the weight. (The seam step after it is taken out here.)"""
    from mate_engine import pipeline as P
    from mate_engine.maps import fill_outside, linear_to_srgb
    from mate_engine.relief import delit_linear

    monkeypatch.setattr(P, "seamless_maps", lambda maps, region: maps)
    plain = ExtractionPipeline.load(checkpoint)
    options = ExtractOptions(size=32, steps=2, seed=3, tileable=False)
    made = plain.run(request(), options)
    frame = P.OutputFrame.of(*plain.condition_tensors(made.rectified, 32, tileable=False))
    photo = linear_to_srgb(delit_linear(fill_outside(frame.photo, frame.region), frame.region, False))
    assert made.info.extra["engine"]["albedo_photo_weight"] is None
    for weight in (1.0, 0.25):
        folder = with_inference_setting(checkpoint, tmp_path / f"photo{weight}", "albedo_photo_weight", weight)
        mixed = ExtractionPipeline.load(folder).run(request(), options)
        assert mixed.info.extra["engine"]["albedo_photo_weight"] == weight
        expected = (1 - weight) * made.maps.albedo + weight * photo
        region = frame.region
        np.testing.assert_allclose(mixed.maps.albedo[region], expected[region], atol=1e-5)
        np.testing.assert_array_equal(mixed.maps.height, made.maps.height)
    assert not np.allclose(photo[region], made.maps.albedo[region], atol=1e-2)  # the mix is not a no-op here
    assert P.photo_albedo(made.maps.albedo, frame, 0.0) is made.maps.albedo


def test_a_checkpoint_can_take_the_albedos_structure_from_the_photo(
    checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """inference.albedo_structure_sigma: after its own post-processing the albedo becomes the output frame's photo
    restandardised at its own typical level and then given, by one affine map per channel in display values
    (`shading.matched_moments`), the level and contrast it has at the albedo's `typical_moments`; not wrapping
    around even when tileable (the photo does not tile; the seam step after it, taken out here, makes the output
    tile); the other maps are untouched and the info records the setting."""
    from mate_engine import pipeline as P
    from mate_engine.maps import linear_to_srgb, srgb_to_linear
    from mate_engine.shading import local_moments, matched_moments, restandardised, typical_moments

    monkeypatch.setattr(P, "seamless_maps", lambda maps, region: maps)
    plain = ExtractionPipeline.load(checkpoint)
    folder = with_inference_setting(checkpoint, tmp_path / "structure", "albedo_structure_sigma", 0.25)
    structured = ExtractionPipeline.load(folder)
    for tileable in (False, True):
        options = ExtractOptions(size=32, steps=2, seed=3, tileable=tileable)
        made, taken = plain.run(request(), options), structured.run(request(), options)
        assert made.info.extra["engine"]["albedo_structure_sigma"] is None
        assert made.info.extra["engine"]["albedo_structure_weight"] is None
        assert taken.info.extra["engine"]["albedo_structure_sigma"] == 0.25
        frame = P.OutputFrame.of(*plain.condition_tensors(made.rectified, 32, tileable=tileable))
        region = frame.region
        photo, blur_px = srgb_to_linear(frame.photo), 0.25 * 32
        level = typical_moments(local_moments(srgb_to_linear(made.maps.albedo), region, blur_px), region)
        at_level = linear_to_srgb(restandardised(photo, region, blur_px, level=level))
        own = linear_to_srgb(restandardised(photo, region, blur_px))
        expected = np.clip(matched_moments(own, at_level, region), 0.0, 1.0)
        np.testing.assert_allclose(taken.maps.albedo[region], expected[region], atol=1e-4)
        for c in range(3):  # the photo's own tones, whatever the level: each channel one affine map of `own`
            assert np.corrcoef(taken.maps.albedo[..., c][region], own[..., c][region])[0, 1] > 0.999
        assert not np.allclose(taken.maps.albedo[region], made.maps.albedo[region], atol=1e-2)
        np.testing.assert_array_equal(taken.maps.height, made.maps.height)
        np.testing.assert_array_equal(taken.maps.normal, made.maps.normal)
        assert taken.info.extra["engine"]["albedo_structure_weight"] == 1.0
    # inference.albedo_structure_weight: that share of the structured albedo, the rest the albedo as made
    halves = with_inference_setting(folder, tmp_path / "structure_half", "albedo_structure_weight", 0.5)
    options = ExtractOptions(size=32, steps=2, seed=3, tileable=False)
    made, taken, half = (p.run(request(), options) for p in (plain, structured, ExtractionPipeline.load(halves)))
    region = P.OutputFrame.of(*plain.condition_tensors(made.rectified, 32, tileable=False)).region
    expected_half = 0.5 * made.maps.albedo + 0.5 * taken.maps.albedo
    np.testing.assert_allclose(half.maps.albedo[region], expected_half[region], atol=1e-5)
    assert half.info.extra["engine"]["albedo_structure_weight"] == 0.5


def test_a_tileable_output_of_a_filled_region_is_its_centred_square(pipeline: ExtractionPipeline) -> None:
    """A rectangle region (32x44 here): letterboxed, a tileable output would hold a flat band that repeats as a
    stripe; so a tileable output is the region's centred 32 px square, and a non-tileable one keeps it whole."""
    options = ExtractOptions(size=32, steps=1, tileable=True)
    rect = pipeline.run(request(), options).rectified
    assert rect.mask.shape == (32, 44) and rect.mask.all()
    assert pipeline.output_frame(rect, options).region.all()
    letterboxed = pipeline.output_frame(rect, ExtractOptions(size=32, tileable=False)).region
    assert not letterboxed[:2].any() and letterboxed[12:20].all()
    image, mask = pipeline.condition_tensors(rect, 32, tileable=True)
    assert bool((mask > 0.999).all())
    centre = torch.from_numpy(np.ascontiguousarray(rect.image[:, 6:38])).permute(2, 0, 1)[None].float()
    assert torch.allclose(image, centre, atol=1e-5)  # the same pixels, not resized
    blob = np.zeros((40, 40), bool)
    blob[np.hypot(*np.mgrid[-20:20, -20:20]) < 18] = True  # a disc: any square of its box holds fill
    _, disc = output_square(np.zeros((40, 40, 3), np.float32), blob, tileable=True)
    assert disc.shape == (40, 40) and np.array_equal(disc, blob)


def test_a_checkpoint_can_keep_the_photos_finest_detail(checkpoint: Path, tmp_path: Path) -> None:
    """inference.albedo_detail_sigma_px: the albedo's change of the photo (in the output's frame) is blurred over
    the region, so the finest detail is the photo's (outside the region is the flat fill)."""
    from mate_engine.shading import masked_blur

    folder = with_inference_setting(checkpoint, tmp_path / "detail", "albedo_detail_sigma_px", 2.0)
    plain, detail = ExtractionPipeline.load(checkpoint), ExtractionPipeline.load(folder)
    options = ExtractOptions(size=32, steps=2, seed=3, tileable=False)
    a, b = plain.run(request(), options), detail.run(request(), options)
    assert b.info.extra["engine"]["albedo_detail_sigma_px"] == 2.0
    assert a.info.extra["engine"]["albedo_detail_sigma_px"] is None
    image, mask = detail.condition_tensors(b.rectified, 32, tileable=False)
    photo = image[0].permute(1, 2, 0).numpy().astype(np.float64)
    region = mask[0, 0].numpy() > 0.5
    assert region.any() and not region.all()
    change = np.where(region[..., None], a.maps.albedo - photo, 0.0)
    smooth = np.stack([masked_blur(change[..., c], region, 2.0) for c in range(3)], axis=-1)
    expected = np.clip(photo + smooth, 0, 1)
    np.testing.assert_allclose(b.maps.albedo[region], expected[region], atol=1e-5)

    # the finest detail is the photo's: the albedo's residual from the photo is smoother than the plain one's
    def roughness_of_change(albedo: np.ndarray) -> float:
        steps = np.abs(np.diff(np.where(region[..., None], albedo - photo, 0.0), axis=1))
        return float(steps[region[:, 1:] & region[:, :-1]].mean())

    assert roughness_of_change(b.maps.albedo) < 0.7 * roughness_of_change(a.maps.albedo)
    np.testing.assert_array_equal(a.maps.height, b.maps.height)


def test_a_tileable_extraction_wraps_around_on_every_map(
    checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every map is read from the photo (the predictor's albedo is the photo plus a correction), and a photo's
    opposite edges do not continue each other (here a lit, untiled texture that fills the region), so a tileable
    extraction smooths its maps' jump across the wrap away (`seamless_maps`): the step from the last row or column
    to the first is an ordinary step of the map. The control, with that taken out, shows the seam the measure sees."""
    from mate_engine import pipeline as P
    from mate_engine.maps import SEAM_MIN_PX, SEAM_REACH
    from tests.engine.evaluation.test_baselines import lit_texture, seam_and_rows

    folder = with_inference_setting(checkpoint, tmp_path / "detail", "albedo_detail_sigma_px", 2.0)
    photo = (lit_texture()[:, :150] * 255).astype(np.uint8)
    req = RectifyRequest(image=photo, mask=np.ones(photo.shape[:2], bool), mode="none")
    options = ExtractOptions(size=64, steps=2, seed=3, tileable=True)
    pipeline = ExtractionPipeline.load(folder)
    maps = pipeline.run(req, options).maps
    monkeypatch.setattr(P, "seamless_maps", lambda maps, region: maps)
    control = pipeline.run(req, options).maps
    reach = int(max(64 * SEAM_REACH, SEAM_MIN_PX))  # the correction's reach from each end
    inner = slice(reach, -reach)
    np.testing.assert_allclose(maps.albedo[inner, inner], control.albedo[inner, inner], atol=1e-6)
    for axis in (0, 1):
        seam, rows = seam_and_rows(control.albedo, axis)
        assert seam > 2 * np.median(rows), axis
        for name in ("albedo", "normal", "roughness", "height"):
            seam, rows = seam_and_rows(getattr(maps, name), axis)
            assert seam <= max(1.5 * np.median(rows), rows.max()), (name, axis, seam, np.median(rows))
    assert np.allclose(np.linalg.norm(maps.normal, axis=-1), 1.0, atol=1e-4)


def test_normals_can_follow_the_photos_relief_at_the_models_tilt() -> None:
    """inference.normal_photo_weight: the normals' slopes are the model's mixed with the photo's own relief (the
    classical reading of it); how steep they are on average stays the model's."""
    from mate_engine.maps import normal_from_height, normalize_normals
    from mate_engine.pipeline import OutputFrame, photo_relief_normals

    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:64, 0:64]
    bumps = 0.5 + 0.3 * np.sin(2 * np.pi * x / 16) * np.sin(2 * np.pi * y / 16)  # a photo of shaded bumps
    photo = np.repeat(bumps[..., None], 3, axis=-1)
    frame = OutputFrame(photo=photo, region=np.ones((64, 64), bool))
    head = normal_from_height(rng.random((64, 64)).astype(np.float32), 0.5)  # the model's: unrelated to the photo

    def slopes(n: np.ndarray) -> np.ndarray:
        return n[..., :2] / n[..., 2:3]

    def mean_tilt(n: np.ndarray) -> float:
        return float(np.hypot(*np.moveaxis(slopes(n), -1, 0)).mean())

    def correlation(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.corrcoef(slopes(a).ravel(), slopes(b).ravel())[0, 1])

    relief = normalize_normals(normal_from_height(bumps.astype(np.float32), 1.0, wrap=False))
    own = photo_relief_normals(head, frame, 0.0)
    np.testing.assert_allclose(own, head, atol=1e-5)
    followed = photo_relief_normals(head, frame, 1.0)
    assert correlation(followed, relief) > 0.85 and abs(correlation(followed, head)) < 0.1
    half = photo_relief_normals(head, frame, 0.5)
    assert 0.3 < correlation(half, relief) < correlation(followed, relief)
    for n in (followed, half):
        assert mean_tilt(n) == pytest.approx(mean_tilt(head), rel=1e-3)
        np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)


def test_a_tileable_output_that_the_region_does_not_fill_says_so(pipeline: ExtractionPipeline) -> None:
    """An irregular region keeps the letterbox, so part of a tileable output is flat fill: the result says how much,
    in a note and in material.json; a region that fills the tile, or a non-tileable output, gets no such note."""
    rng = np.random.default_rng(3)
    disc = np.hypot(*np.mgrid[-20:20, -20:20]) < 18
    photo = (rng.random((40, 40, 3)) * 255).astype(np.uint8)
    result = pipeline.run(RectifyRequest(image=photo, mask=disc, mode="none"), ExtractOptions(size=32, steps=1))
    engine = result.info.extra["engine"]
    assert 0.75 < engine["region_share"] < 0.9  # a disc fills pi / 4 of its bounding square (0.785), give or take edges
    assert engine["tile_note"] is not None and engine["tile_note"] in result.notes
    assert engine["notes"] == result.notes  # material.json keeps every note the CLI prints
    assert engine["tile_note"].startswith(f"the region covers {engine['region_share']:.0%} of the tile")
    filled = pipeline.run(request(), ExtractOptions(size=32, steps=1))
    assert filled.info.extra["engine"]["region_share"] == 1.0 and filled.info.extra["engine"]["tile_note"] is None
    assert not any("of the tile" in n for n in filled.notes)
    whole = pipeline.run(
        RectifyRequest(image=photo, mask=disc, mode="none"), ExtractOptions(size=32, steps=1, tileable=False)
    )
    assert whole.info.extra["engine"]["tile_note"] is None


def test_the_flat_fill_outside_the_region_is_the_regions_mean() -> None:
    """Outside the region every map is the region's mean (a flat normal); inside nothing changes; a region that
    fills the frame leaves the maps as they are."""
    rng = np.random.default_rng(5)
    maps = MaterialMaps(
        albedo=rng.random((16, 16, 3)),
        normal=np.dstack([rng.normal(0, 0.2, (16, 16, 2)), np.ones((16, 16))]) / 1.05,
        roughness=rng.random((16, 16)),
        height=rng.random((16, 16)),
        metalness=rng.random((16, 16)),
    )
    region = np.zeros((16, 16), bool)
    region[2:10, 3:14] = True
    out = region_mean_fill(maps, region)
    for name in ("albedo", "roughness", "height", "metalness"):
        before, after = getattr(maps, name), getattr(out, name)
        np.testing.assert_array_equal(after[region], before[region])
        mean = np.broadcast_to(before[region].mean(0), after[~region].shape)
        np.testing.assert_allclose(after[~region], mean, atol=1e-6)
    np.testing.assert_array_equal(out.normal[~region], np.broadcast_to((0.0, 0.0, 1.0), out.normal[~region].shape))
    np.testing.assert_array_equal(out.normal[region], maps.normal[region])
    assert region_mean_fill(maps, np.ones((16, 16), bool)) is maps


def test_an_extraction_fills_outside_an_irregular_region_with_its_mean(pipeline: ExtractionPipeline) -> None:
    """The letterbox band around an irregular region comes out flat, in the region's own mean colour."""
    rng = np.random.default_rng(3)
    disc = np.hypot(*np.mgrid[-20:20, -20:20]) < 18
    photo = (rng.random((40, 40, 3)) * 255).astype(np.uint8)
    options = ExtractOptions(size=32, steps=1)
    result = pipeline.run(RectifyRequest(image=photo, mask=disc, mode="none"), options)
    region = pipeline.output_frame(result.rectified, options).region
    assert 0 < region.mean() < 1
    albedo = result.maps.albedo
    mean = np.broadcast_to(albedo[region].mean(0), albedo[~region].shape)
    np.testing.assert_allclose(albedo[~region], mean, atol=1e-6)
    assert float(np.ptp(albedo[region], axis=0).max()) > 0.01  # the region itself is not flattened


def test_ship_weights_can_take_another_checkpoints_inference_settings(checkpoint: Path, tmp_path: Path) -> None:
    """scripts/ship_weights.py --inference-from: a retrained model gets the shipped model's inference settings whole
    (scripts/device/unpack.sh), and a flag given beside it still wins; a folder without settings is refused."""
    import subprocess
    import sys

    shipped = with_inference_setting(checkpoint, tmp_path / "shipped", "normal_photo_weight", 0.5)
    script = Path(__file__).resolve().parents[2] / "scripts" / "ship_weights.py"

    def ship(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True)

    done = ship(
        str(checkpoint), str(tmp_path / "out"), "--inference-from", str(shipped), "--albedo-detail-sigma-px", "3"
    )
    assert done.returncode == 0, done.stderr
    inference = json.loads((tmp_path / "out" / "config.json").read_text())["inference"]
    assert inference == {
        **json.loads((shipped / "config.json").read_text())["inference"],
        "albedo_detail_sigma_px": 3.0,
    }
    bare = tmp_path / "bare"
    bare.mkdir()
    config = json.loads((checkpoint / "config.json").read_text())
    (bare / "config.json").write_text(json.dumps({k: v for k, v in config.items() if k != "inference"}))
    for folder in (bare, tmp_path / "nowhere"):
        refused = ship(str(checkpoint), str(tmp_path / "out2"), "--inference-from", str(folder))
        assert refused.returncode == 2 and "--inference-from" in refused.stderr and not (tmp_path / "out2").exists()
    # --clear drops a setting that a newer one replaces, and only that one
    cleared = ship(str(tmp_path / "out"), str(tmp_path / "out3"), "--clear", "normal_photo_weight",
                   "--albedo-structure-sigma", "0.06")  # fmt: skip
    assert cleared.returncode == 0, cleared.stderr
    after = json.loads((tmp_path / "out3" / "config.json").read_text())["inference"]
    assert "normal_photo_weight" not in after and after["albedo_structure_sigma"] == 0.06
    assert {k: v for k, v in inference.items() if k != "normal_photo_weight"} == {
        k: v for k, v in after.items() if k != "albedo_structure_sigma"
    }
    # --predictor-whole-frame names maps, and only maps
    whole = ship(str(tmp_path / "out"), str(tmp_path / "out4"), "--predictor-whole-frame", "roughness,height")
    assert whole.returncode == 0, whole.stderr
    assert json.loads((tmp_path / "out4" / "config.json").read_text())["inference"]["predictor_whole_frame"] == [
        "roughness", "height"
    ]  # fmt: skip
    wrong = ship(str(tmp_path / "out"), str(tmp_path / "out5"), "--predictor-whole-frame", "gloss")
    assert wrong.returncode == 2 and "--predictor-whole-frame" in wrong.stderr and not (tmp_path / "out5").exists()
