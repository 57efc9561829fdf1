"""`cadpose train detector`: SegNet on synthetic scenes (catalog sprites over the panoramas)."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from workers.nets.segnet import SegNet, SegNetConfig, load_backbone, segnet_loss
from workers.nets.segnet_codec import encode
from workers.nets.weights import save_checkpoint
from workers.training.loop import TrainParams, train
from workers.training.scenes import BackgroundBank, SceneParams, make_scene
from workers.training.sprites import SpriteParams, SpriteSet, build_sprite_bank


class SceneDataset(torch.utils.data.Dataset):
    """Scene i -> (image (3, H, W) float 0..255, targets); the background bank is built lazily in
    each DataLoader worker (same seed everywhere, so every worker sees the same bank)."""

    def __init__(self, sprites: list[SpriteSet], categories: list[str], scene: SceneParams, seed: int, length: int):
        self.sprites, self.categories, self.scene, self.seed, self.length = sprites, categories, scene, seed, length
        self._bank = None

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int):
        if self._bank is None:
            self._bank = BackgroundBank(np.random.default_rng(np.random.SeedSequence([self.seed, 10**9])))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(i)]))
        image, inst, sem, _ = make_scene(self.sprites, self.categories, self._bank, rng, self.scene)
        t = encode(inst, sem)
        return (torch.from_numpy(image).permute(2, 0, 1).float(),
                {k: torch.from_numpy(v) for k, v in t.items()})


def _loss(model, batch):
    images, targets = batch
    return segnet_loss(model(images), targets)


def train_detector(catalog, out: Path, sprite_dir: Path, params: TrainParams = TrainParams(),
                   scene: SceneParams = SceneParams(), sprite_params: SpriteParams = SpriteParams(),
                   net: SegNetConfig | None = None, resume: bool = True, backbone_weights: str | None = None,
                   progress: bool = True) -> Path:
    torch.set_num_threads(params.threads)
    torch.manual_seed(params.seed)
    sprites = build_sprite_bank(catalog, sprite_dir, sprite_params, progress=progress)
    categories = sorted({s.category for s in sprites})
    net = SegNetConfig.from_dict({**(net or SegNetConfig()).to_dict(), "categories": tuple(categories)})
    model = SegNet(net)
    if backbone_weights:
        load_backbone(model, backbone_weights)
    ds = SceneDataset(sprites, categories, scene, params.seed, params.steps * params.batch)
    meta = {"kind": "segnet", "config": net.to_dict(), "scene": asdict(scene), "sprites": asdict(sprite_params),
            "catalog_models": len(sprites)}
    return train(model, _loss, ds, params, out, meta, resume=resume, progress=progress, desc="train detector",
                 show=("total", "semantic", "center"))


def export_resume(resume_path: Path, out: Path, categories: list[str], net: SegNetConfig | None = None) -> Path:
    """Weights file from a resume checkpoint (to evaluate a run while it trains)."""
    ck = torch.load(str(resume_path), map_location="cpu", weights_only=True)
    net = SegNetConfig.from_dict({**(net or SegNetConfig(backbone="mobilenet_v3_small")).to_dict(),
                                  "categories": tuple(categories)})
    return save_checkpoint(out, ck["model"], {"kind": "segnet", "config": net.to_dict(), "steps_done": int(ck["step"])})
