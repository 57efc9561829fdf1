"""`cadpose train detector`: SegNet on synthetic scenes (catalog sprites over the panoramas) and,
where SceneParams.rendered_p says, on 3D-rendered scenes (workers/training/rendered_scenes.py)."""
from __future__ import annotations

from dataclasses import asdict
from functools import partial
from pathlib import Path

import torch

from workers.nets.segnet import SegNet, SegNetConfig, SegNetLossWeights, lateral_mimic_loss, load_backbone, segnet_loss
from workers.nets.segnet_codec import encode
from workers.nets.weights import load_checkpoint
from workers.training.rendered_scenes import RenderedScenes
from workers.training.loop import SeededSpriteDataset, TrainParams, sprite_run, train, warm_start
from workers.training.scenes import SceneParams, make_scene
from workers.training.sprites import SpriteParams


class SceneDataset(SeededSpriteDataset):
    """Scene i -> (image (3, H, W) float 0..255, SegNet targets); params: SceneParams."""

    _rendered = None

    def sample(self, rng, bank):
        p = self.params
        if p.rendered_p > 0 and rng.random() < p.rendered_p:  # no draw without them: older runs reproduce
            if self._rendered is None:
                self._rendered = RenderedScenes(p.rendered_dirs)
            k = int(rng.integers(len(self._rendered)))
            image, inst, sem = self._rendered.sample(k, self.categories, rng, p.width, p.height, p.min_visible)
        else:
            image, inst, sem, _ = make_scene(self.sprites, self.categories, bank, rng, p)
        t = encode(inst, sem)
        return torch.from_numpy(image).permute(2, 0, 1).float(), {k: torch.from_numpy(v) for k, v in t.items()}


def _loss(model, batch, weights: SegNetLossWeights, teacher=None):
    images, targets = batch
    if teacher is None:
        return segnet_loss(model(images), targets, weights)
    with torch.no_grad():
        t_lats = teacher.laterals(images)
        if weights.distill > 0:  # its semantic map is a target
            targets = {**targets, "teacher_semantic": teacher.decode(t_lats)["semantic"]}
    lats = model.laterals(images)
    losses = segnet_loss(model.decode(lats), targets, weights) if weights.task else {"total": 0.0}
    if weights.mimic > 0:
        mimic = lateral_mimic_loss(lats, t_lats)
        losses = {**losses, "total": losses["total"] + weights.mimic * mimic, "mimic": mimic}
    return losses


def grow(model: SegNet, source: str) -> dict:
    """Give model (another backbone) the decoder and heads of the SegNet checkpoint source: every
    weight but the backbone's and the laterals' (which take the backbone's channels). Trained with
    the source as the teacher of its laterals (SegNetLossWeights.mimic), the larger backbone starts
    where the source's training ended instead of from scratch. Returns the meta's "init" record."""
    theirs = SegNetConfig.from_dict(load_checkpoint(source, tensors=False)[1].get("config", {}))
    fresh = ("backbone.", "lateral.")
    return {**warm_start(model, source, "segnet", model.config, may_differ=("backbone", "input_long_side"), reinit=fresh),
            "grown_from": theirs.backbone}


def train_detector(catalog, out: Path, sprite_dir: Path, params: TrainParams = TrainParams(),
                   scene: SceneParams = SceneParams(), sprite_params: SpriteParams = SpriteParams(),
                   net: SegNetConfig | None = None, resume: bool = True, backbone_weights: str | None = None,
                   init_weights: str | None = None, progress: bool = True,
                   loss: SegNetLossWeights = SegNetLossWeights(), train_only: tuple[str, ...] = (),
                   distill_weights: str | None = None, grow_from: str | None = None) -> Path:
    """init_weights: a SegNet checkpoint of the same config to continue from (loop.warm_start);
    train_only: the SegNet submodules trained (e.g. ("center_head",): a new centre loss on the
    start's features, its masks and categories unchanged); all when empty. A net whose
    center_depth differs from the checkpoint's gets every other weight from it and a fresh centre
    head; one with a contact head (boundary) where the checkpoint has none, a fresh one.
    distill_weights: a SegNet checkpoint (frozen) whose semantic softmax the run is held to
    (loss.distill its weight; ~40 % more time a step for the teacher's forward pass).
    grow_from: a SegNet checkpoint of another backbone whose decoder and heads this net starts
    with (grow); it is also the teacher (distill_weights), of the laterals too where loss.mimic > 0."""
    sprites, categories = sprite_run(catalog, sprite_dir, sprite_params, params, progress)
    net = SegNetConfig.from_dict({**(net or SegNetConfig()).to_dict(), "categories": tuple(categories)})
    model = SegNet(net)
    if backbone_weights:
        load_backbone(model, backbone_weights)
    init = None
    if grow_from:
        if init_weights or distill_weights:
            raise ValueError("grow_from is the grown network's start and its teacher: give it without init_weights or distill_weights")
        init, distill_weights = grow(model, grow_from), grow_from
    if init_weights:  # a head of another shape, or a new one, starts afresh on the checkpoint's features
        start = SegNetConfig.from_dict(load_checkpoint(init_weights, tensors=False)[1].get("config", {}))
        heads = {"center_depth": "center_head.", "boundary": "boundary_head."}
        differ = tuple(f for f in heads if getattr(start, f) != getattr(net, f))
        # a fine-tune at another input size keeps every weight (the network is convolutional)
        init = warm_start(model, init_weights, "segnet", net, may_differ=differ + ("input_long_side",),
                          reinit=tuple(heads[f] for f in differ))
    ds = SceneDataset(sprites, categories, scene, params.seed, params.steps * params.batch)
    meta = {"kind": "segnet", "config": net.to_dict(), "scene": asdict(scene), "sprites": asdict(sprite_params),
            "catalog_models": len(sprites), "loss": asdict(loss)}
    teacher = None
    if not loss.task and not (grow_from and loss.mimic > 0):
        raise ValueError("without the task's losses only a grown network's mimic loss is left: give grow_from and loss.mimic")
    if distill_weights and (loss.distill > 0 or loss.mimic > 0):
        from workers.nets.weights import load_network

        teacher, tconf = load_network(distill_weights, "segnet", SegNetConfig, SegNet, params.device)
        if tuple(tconf.categories) != tuple(categories):
            raise ValueError(f"{distill_weights} names other categories than this catalog's: {tconf.categories}")
        teacher.eval().requires_grad_(False)
        meta["distill"] = Path(distill_weights).name
    show = ("total", "semantic", "center") + (("boundary",) if net.boundary else ()) \
        + (("distill",) if teacher and loss.distill > 0 else ()) + (("mimic",) if teacher and loss.mimic > 0 else ())
    return train(model, partial(_loss, weights=loss, teacher=teacher), ds, params, out, meta, resume=resume, progress=progress, desc="train detector",
                 show=show, init=init, train_only=train_only)

