"""`cadpose train pose`: the rotation network (PoseNet) on crops of catalog sprites and, where
PoseCropParams.rendered_p says, of 3D-rendered scenes."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from workers.nets.pose_losses import PoseLossWeights, pose_loss
from workers.nets.posenet import PoseNet, PoseNetConfig, load_backbone
from workers.training.loop import SeededSpriteDataset, TrainParams, sprite_run, train, warm_start
from workers.training.pose_crops import PoseCropParams, make_pose_crop, make_rendered_pose_crop
from workers.training.rendered_scenes import RenderedObjects
from workers.training.sprites import SpriteParams


class PoseCropDataset(SeededSpriteDataset):
    """Crop i -> (image (3, S, S) float 0..255, target: azimuth/elevation/inplane degrees, category);
    params: PoseCropParams."""

    bank_key = 10**9 + 1  # a background bank of its own (the shipped checkpoint was trained with it)
    _rendered = None

    def sample(self, rng, bank):
        p = self.params
        if p.rendered_p > 0 and rng.random() < p.rendered_p:  # no draw without them: older runs reproduce
            if self._rendered is None:
                self._rendered = RenderedObjects(Path(p.rendered_dir))
            img, lab = make_rendered_pose_crop(self._rendered, self.categories, rng, p)
        else:
            img, lab = make_pose_crop(self.sprites, self.categories, bank, rng, p)
        target = {k: torch.tensor(lab[k], dtype=torch.float32) for k in ("azimuth", "elevation", "inplane")}
        target["category"] = torch.tensor(lab["category"], dtype=torch.long)
        return torch.from_numpy(img).permute(2, 0, 1).float(), target


def train_pose(catalog, out: Path, sprite_dir: Path, params: TrainParams, net: PoseNetConfig,
               crop: PoseCropParams = PoseCropParams(), sprite_params: SpriteParams = SpriteParams(),
               resume: bool = True, backbone_weights: str | None = None, init_weights: str | None = None,
               progress: bool = True) -> Path:
    """init_weights: a PoseNet checkpoint of the same config to continue from under a fresh schedule
    (a warm start: the samples drawn depend on params.seed, so give it a new one)."""
    sprites, categories = sprite_run(catalog, sprite_dir, sprite_params, params, progress)
    net = PoseNetConfig.from_dict({**net.to_dict(), "categories": tuple(categories), "input_size": crop.size})
    model = PoseNet(net)
    if backbone_weights:
        load_backbone(model, backbone_weights)
    # the input size may change on a warm start when nothing is sized by it ("broadcast" VUF): fine-tuning at a larger crop
    may_differ = ("input_size",) if net.vuf_expand == "broadcast" else ()
    init = warm_start(model, init_weights, "posenet", net, may_differ) if init_weights else None
    weights = PoseLossWeights.for_variant(net.variant)

    def loss(m, batch):
        images, target = batch
        return pose_loss(m(images), target, weights)

    ds = PoseCropDataset(sprites, categories, crop, params.seed, params.steps * params.batch)
    meta = {"kind": "posenet", "config": net.to_dict(), "crop": asdict(crop), "sprites": asdict(sprite_params),
            "loss": asdict(weights), "catalog_models": len(sprites)}
    return train(model, loss, ds, params, out, meta, resume=resume, progress=progress, desc=f"train pose ({net.variant})",
                 show=("total", "bins", "category"), init=init)
