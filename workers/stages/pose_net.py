"""The rotation network as a pipeline stage: a detection's crop -> viewpoint prior.

PoseNet (workers/nets/posenet.py) reads the crop the pipeline makes of a detection (square about
its box, cad_store.views.bbox_crop_affine) and gives a distribution over the cache's (azimuth,
elevation) bins plus an in-plane angle. The pose stage then compares the mask only against the
cached views in the prior's top bins and their neighbours, and only near the predicted in-plane
angle, instead of against all 288 views at every angle; when the prior is not confident
(its top bins hold too little probability) the full search runs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cad_store import bins
from cad_store.views import bbox_crop
from workers.nets.inference import fast_cpu
from workers.nets.posenet import PoseNet, PoseNetConfig, decode_angles, mirror_average, top_bins
from workers.nets.weights import SHIPPED_DIR, load_network


MASK_FILL = 127  # the grey that replaces everything off the object in an identity crop


def masked_crop(crop: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The crop with every pixel off the mask set to MASK_FILL: the identity cue compares the
    object, not its background (87.6 instead of 82.9 % of ground-truth crops identified)."""
    return np.where(mask[..., None], crop, np.uint8(MASK_FILL))


def default_weights() -> Path:
    return SHIPPED_DIR / "posenet-v7.safetensors"


@dataclass(frozen=True)
class ViewPrior:
    angles: tuple[float, float, float]  # decoded (azimuth, elevation, in-plane), degrees
    views: tuple[int, ...]  # cached view indices to search (top bins and their neighbours)
    mass: float  # probability the top bins hold
    category_probs: dict[str, float] | None
    embedding: np.ndarray | None = None  # the masked crop's embedding (PoseNetStage.embed), for workers/stages/identify.py


class PoseNetStage:
    def __init__(self, weights: str | Path, device: str = "auto", runtime: str = "auto"):
        self.model, self.config = load_network(weights, "posenet", PoseNetConfig, PoseNet, device)
        self.device = next(self.model.parameters()).device
        n = self.config.input_size
        self.model = fast_cpu(self.model, torch.rand(1, 3, n, n, generator=torch.Generator().manual_seed(0)) * 255,
                              runtime=runtime, dynamic={0: "batch"})
        self.version = f"{self.config.version}-{self.config.variant}-{Path(weights).stem}"

    def predict(self, rgb: np.ndarray, bbox, top_k: int = 4, radius: int = 1, mirror: bool = False,
                mask: np.ndarray | None = None) -> ViewPrior:
        """rgb: the work image; bbox: the detection's box (work px, pixel-edge). mirror: also run
        the crop's left-right mirror image and average the two (posenet.mirror_average). mask: the
        detection's mask (work image, bool): also give the embedding of the crop with everything
        off the mask grey (`masked_crop`, `embed`), for the identity cue, in the same batch."""
        n = self.config.input_size
        crop = bbox_crop(rgb, bbox, n)
        rows = [crop] + ([crop[:, ::-1]] if mirror else [])  # one batch: the crop, [its mirror image],
        if mask is not None:  # [the masked crop and its mirror image]
            masked = self._masked_crop(crop, bbox, mask)
            rows += [masked, masked[:, ::-1]]
        x = torch.from_numpy(np.ascontiguousarray(np.stack(rows))).permute(0, 3, 1, 2).float().to(self.device)
        embedding = None
        with torch.inference_mode():
            all_out = self.model(x)
        out = {name: v[:1] for name, v in all_out.items()}
        if mirror:
            out = mirror_average(out, {name: v[1:2] for name, v in all_out.items()})
        if mask is not None:
            embedding = self.embedding_of(all_out)[-2:].mean(0)
        angles = tuple(float(v) for v in decode_angles(out)[0].cpu())
        pairs, probs = top_bins(out, top_k)
        views: list[int] = []
        for ab, eb in pairs[0].tolist():
            for v in bins.neighbours(bins.view_index(ab, eb), radius):
                if v not in views:
                    views.append(v)
        cat = None
        if "category_logits" in out and self.config.categories:
            p = out["category_logits"][0].softmax(-1).cpu().numpy()
            cat = {c: float(q) for c, q in zip(self.config.categories, p)}
        return ViewPrior(angles, tuple(views), float(probs[0].sum()), cat, embedding)

    def _masked_crop(self, crop: np.ndarray, bbox, mask: np.ndarray) -> np.ndarray:
        return masked_crop(crop, bbox_crop(mask.astype(np.uint8) * 255, bbox, self.config.input_size) > 127)

    def embed_detection(self, rgb: np.ndarray, bbox, mask: np.ndarray) -> np.ndarray:
        """The identity embedding predict(mask=...) gives, alone (benchmarks)."""
        crop = bbox_crop(rgb, bbox, self.config.input_size)
        return self.embed(self._masked_crop(crop, bbox, mask)[None])[0]

    @staticmethod
    def embedding_of(out: dict) -> np.ndarray:
        """(B, D) float32: the backbone map mean- and max-pooled and the attended map mean-pooled,
        side by side (the identity cue's input; the max-pooled part: 82.9 -> 84.4 % of
        ground-truth crops identified, docs/BENCHMARKS.md)."""
        return torch.cat([out["feature"], out["feature_max"], out["pooled"]], 1).float().cpu().numpy()

    def embed(self, crops: np.ndarray, batch: int = 32) -> np.ndarray:
        """crops (N, S, S, 3) uint8 RGB at the network's input size -> (N, D) embeddings, each the
        mean of the crop's and its mirror image's, as predict(mask=...) gives for a detection."""
        parts = []
        for k in range(0, len(crops), batch):
            x = torch.from_numpy(np.ascontiguousarray(crops[k:k + batch])).permute(0, 3, 1, 2).float().to(self.device)
            with torch.inference_mode():
                e = self.embedding_of(self.model(torch.cat([x, x.flip(-1)])))
            parts.append((e[:len(x)] + e[len(x):]) / 2)
        return np.concatenate(parts)
