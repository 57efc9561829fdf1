"""`cadpose train mask-refiner`: MaskNet on crops of synthetic scenes with SegNet-like coarse masks.

One sample: a detector training scene (catalog sprites over the panoramas, neighbours,
clutter, occluders, photometric jitter; workers/training/scenes.py) at 384 x 288, the size
SegNet reads photos at; one of its objects; a coarse mask made from the object's exact mask with
SegNet-like errors (workers/training/coarse_masks.py); the crop around the *coarse* mask's box,
as at run time (workers/stages/mask_refine_net.py), its context drawn around the network's; the
target is the exact mask in that crop (other objects in front of it are not part of it).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from cad_store.views import mask_bbox
from workers.nets.masknet import MaskNet, MaskNetConfig, masknet_loss
from workers.nets.masknet_widen import widen
from workers.stages.mask_refine_net import crop_input, crop_window, cut_crop
from workers.training.coarse_masks import simulate_coarse
from workers.training.rendered_scenes import RenderedBank
from workers.training.loop import SeededSpriteDataset, TrainParams, sprite_run, train, warm_start
from workers.training.scenes import SceneParams, make_scene
from workers.training.sprites import SpriteParams


def _scene_default() -> SceneParams:
    # SegNet's input size; every scene holds an object; neighbours often (where masks go wrong)
    return SceneParams(width=384, height=288, n_objects_p=(0.0, 0.5, 0.3, 0.2), near_p=0.3)


@dataclass(frozen=True)
class RefinerData:
    scene: SceneParams = field(default_factory=_scene_default)
    context_jitter: float = 0.25  # the crop's context is the network's x U(1 - j, 1 + j)
    # simulate_coarse: P(gaps filled), P(thin parts lost). Without them (0, 0: measured to step
    # 1000) the network learnt to keep the coarse mask give or take its outline
    close_p: float = 0.35
    open_p: float = 0.35
    # P(a sample is a 3D-rendered scene of workers/training/rendered_scenes.py, at full size, with
    # SegNet's own mask as the coarse one) instead of a sprite scene; rendered_dir holds the bank,
    # rendered_multi_dir a bank of 2-3 overlapping objects (their masks from the several-object
    # network); a sample is any object of the two, drawn alike
    rendered_p: float = 0.0
    rendered_dir: str = ""
    rendered_multi_dir: str = ""
    rendered_simulated_p: float = 0.25  # ... its coarse mask simulated from the exact one instead


class MaskCropDataset(SeededSpriteDataset):
    """Sample i -> ((4, S, S) float input, (1, S, S) float target); params: (RefinerData, MaskNetConfig)."""

    _rendered = None

    def sample(self, rng, bank):
        data, net = self.params
        if data.rendered_p > 0 and rng.random() < data.rendered_p:
            if self._rendered is None:
                self._rendered = RenderedBank([d for d in (data.rendered_dir, data.rendered_multi_dir) if d])
            image, coarse, exact = self._rendered[int(rng.integers(len(self._rendered)))]
            if rng.random() < data.rendered_simulated_p:
                coarse = simulate_coarse(exact, rng, close_p=data.close_p, open_p=data.open_p)
        else:
            records = []
            while not records:
                image, inst, _, records = make_scene(self.sprites, self.categories, bank, rng, data.scene)
            exact = inst == int(rng.integers(len(records))) + 1
            coarse = simulate_coarse(exact, rng, close_p=data.close_p, open_p=data.open_p)
        j = data.context_jitter
        window = crop_window(mask_bbox(coarse), net.context * float(rng.uniform(1 - j, 1 + j)))
        x = crop_input(image, coarse, window, net.size)
        y = cut_crop(exact, window, net.size)[None]
        if rng.random() < 0.5:
            x, y = x[..., ::-1], y[..., ::-1]
        return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(np.ascontiguousarray(y))


def _loss(model, batch):
    x, y = batch
    return masknet_loss(model(x), y)


def widen_start(model: MaskNet, narrow_weights: str, seed: int = 0) -> dict:
    """Load into `model` the MaskNet checkpoint narrow_weights widened to model's width (every
    other config field must be model's: warm_start checks the kind and the config and loads it).
    Returns warm_start's record of the checkpoint for the new one's meta, with the width it had."""
    from workers.nets.weights import load_checkpoint

    _, meta = load_checkpoint(narrow_weights, tensors=False)  # the header alone: the width to load it at
    narrow = MaskNet(replace(model.config, width=int(meta.get("config", {}).get("width", model.config.width))))
    record = warm_start(narrow, narrow_weights, "masknet", narrow.config)
    model.load_state_dict(widen(narrow, model.config.width, seed).state_dict())
    return {**record, "widened_from": narrow.config.width}


def train_mask_refiner(catalog, out: Path, sprite_dir: Path, params: TrainParams = TrainParams(),
                       data: RefinerData = RefinerData(), sprite_params: SpriteParams = SpriteParams(),
                       net: MaskNetConfig = MaskNetConfig(), resume: bool = True, init_weights: str | None = None,
                       progress: bool = True, widen_from: str | None = None) -> Path:
    """widen_from: a narrower MaskNet checkpoint to start from, widened to net.width with its
    outputs unchanged (widen_start); exclusive with init_weights."""
    if widen_from and init_weights:
        raise ValueError("give widen_from or init_weights, not both: the widened checkpoint is the start")
    sprites, categories = sprite_run(catalog, sprite_dir, sprite_params, params, progress)
    model = MaskNet(net)
    init = warm_start(model, init_weights, "masknet", net) if init_weights else None
    if widen_from:
        init = widen_start(model, widen_from, params.seed)
    ds = MaskCropDataset(sprites, categories, (data, net), params.seed, params.steps * params.batch)
    meta = {"kind": "masknet", "config": net.to_dict(), "data": asdict(data), "sprites": asdict(sprite_params),
            "catalog_models": len(sprites)}
    return train(model, _loss, ds, params, out, meta, resume=resume, progress=progress, desc="train mask refiner",
                 show=("total", "bce", "dice"), init=init)
