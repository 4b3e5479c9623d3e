"""Checkpoint folders: round trip, hash, model card, codec references, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mate_engine import checkpoint as C
from mate_engine.errors import InputError
from mate_engine.models.codec import SDVAECodec, SmallAutoencoder
from tests.engine.models.test_codec import tiny_vae_folder


def test_random_checkpoint_roundtrip(tmp_path: Path) -> None:
    folder = C.save_random_checkpoint(tmp_path / "ck", preset="tiny", seed=3)
    config = json.loads((folder / "config.json").read_text())
    assert config["kind"] == "diffusion" and config["format"] == C.CHECKPOINT_FORMAT
    assert (folder / "MODEL_CARD.md").read_text().startswith("# random-tiny seed3")
    model, info = C.load_diffusion_model(folder)
    assert info.sha256 == C.file_sha256(folder / "model.safetensors") == config["sha256"]
    assert info.model_record() == {"name": "random-tiny", "version": "seed3", "sha256": info.sha256}
    codec, codec_id = C.load_codec(info.config["codec"], folder)
    assert isinstance(codec, SmallAutoencoder) and codec_id == C.file_sha256(folder / "codec" / "model.safetensors")
    # Same seed, same weights; another seed, others.
    again, _ = C.load_diffusion_model(C.save_random_checkpoint(tmp_path / "ck2", seed=3))
    other, _ = C.load_diffusion_model(C.save_random_checkpoint(tmp_path / "ck3", seed=4))
    w = "main.conv_in.weight"
    assert torch.equal(model.state_dict()[w], again.state_dict()[w])
    assert not torch.equal(model.state_dict()[w], other.state_dict()[w])


def test_overrides_are_saved(tmp_path: Path) -> None:
    folder = C.save_random_checkpoint(tmp_path, concat_reference=True, reference_mode="per_step")
    model, _ = C.load_diffusion_model(folder)
    assert model.config.concat_reference and model.config.reference_mode == "per_step"


def test_tampered_weights_are_refused(tmp_path: Path) -> None:
    folder = C.save_random_checkpoint(tmp_path)
    data = bytearray((folder / "model.safetensors").read_bytes())
    data[-1] ^= 0xFF
    (folder / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(InputError, match="sha256"):
        C.load_diffusion_model(folder)


def test_wrong_kind_and_missing_folder(tmp_path: Path) -> None:
    folder = C.save_random_checkpoint(tmp_path)
    with pytest.raises(InputError, match="'codec' checkpoint"):
        C.load_diffusion_model(folder / "codec")
    with pytest.raises(InputError, match="does not exist"):
        C.resolve_checkpoint(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"no config\.json"):
        C.read_checkpoint_config(tmp_path / "empty")


def test_resolve_finds_diffusion_subfolder(tmp_path: Path) -> None:
    C.save_random_checkpoint(tmp_path / "weights" / "diffusion")
    assert C.resolve_checkpoint(tmp_path / "weights") == tmp_path / "weights" / "diffusion"


def test_missing_default_weights_say_pass_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(C, "DEFAULT_WEIGHTS_DIR", tmp_path)
    with pytest.raises(InputError, match="pass checkpoint DIR"):
        C.resolve_checkpoint(None)


def test_sd_vae_reference(tmp_path: Path) -> None:
    vae = tiny_vae_folder(tmp_path)
    codec, identity = C.load_codec({"kind": "sd_vae", "path": str(vae)})
    assert isinstance(codec, SDVAECodec) and identity == str(vae)
    relative, _ = C.load_codec({"kind": "sd_vae", "path": "sd"}, base=tmp_path)
    assert isinstance(relative, SDVAECodec)
    with pytest.raises(InputError, match="unknown codec kind"):
        C.load_codec({"kind": "jpeg", "path": "x"})


def test_the_shipped_weights_fit_their_budget_and_the_diffusion_model_loads() -> None:
    """All shipped weights under 40 MB together, the depth network's under 15 MB; the diffusion checkpoint (stored in
    float16) loads into a float32 model with its predictor."""
    sizes = {p.parent.name: p.stat().st_size for p in C.DEFAULT_WEIGHTS_DIR.glob("*/model.safetensors")}
    assert {"diffusion", "depth"} <= set(sizes)
    assert sum(sizes.values()) < 40 * 2**20 and sizes["depth"] < 15 * 2**20
    model, _ = C.load_diffusion_model(C.DEFAULT_WEIGHTS_DIR / "diffusion")
    assert model.config.has_predictor and model.dtype == torch.float32
    assert (C.DEFAULT_WEIGHTS_DIR / "diffusion" / "scheduler_config.json").is_file()
