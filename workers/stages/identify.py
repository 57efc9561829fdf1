"""Which catalog model a detection shows, judged by the rotation network's embedding.

Near-twins of one category (a single and a double bed, an oven and a large oven) are where the
fused scorer loses most (docs/BENCHMARKS.md, "The identity cue"). The rotation network already reads
every detection's crop; its embedding of the crop with the background greyed out by the
detection's mask (the backbone map mean- and max-pooled and the attended map mean-pooled, 1728
numbers for MobileNetV3-small; workers/stages/pose_net.py) tells models apart well once a linear
discriminant is fitted on crops of the catalog's own renders. Nothing is trained per catalog by
gradient descent, so a model uploaded later joins as soon as its crops are embedded:

* each model: `IdentityParams.sprites` colour renders at random viewpoints and lights
  (workers/training/sprites.py), each pasted over uniform grey, the way the pose network's
  training crops are pasted over panoramas (workers/training/pose_crops.py: box jitter,
  occluders, colour jitter), embedded once (the mean of the crop's and its mirror image's
  embeddings, as a detection's is) and kept as float16 in the render cache directory
  (`IdentityBank`);
* the catalog: Fisher's discriminant subspace of the standardised embeddings (the C - 1
  directions v with B v = l S v, B the between-model and S the ridge-regularised shared
  within-model scatter, scaled so that v' S v = 1), and in it a kernel density per model over
  its bank crops: score_c(z) = log mean_i exp(-|z - z_ci|^2 / 2h), log p(c | x) = score_c -
  logsumexp(score) (`Identifier`). A model is seen from many sides, so its crops are not one
  cloud; the density names 78.6 % of detected crops where the linear discriminant (one mean a
  model) names 76.8 %.

The fused scorer gets log p of each candidate as one more input (workers/stages/rerank.py).
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from workers.stages.rerank import log_shares

log = logging.getLogger("cadpose.identify")

IDENTITY_VERSION = "identity-3"  # changes when the crops or the embedding change (2: mirror-averaged, 3: masked, + max-pooled)


@dataclass(frozen=True)
class IdentityParams:
    sprites: int = 64  # colour renders per model (48 / 96 / 147 crops a model measured: more is better)
    crops_per_sprite: int = 3  # ... each pasted this many times, jittered anew (cheap next to a render; 5 measured: no gain)
    ridge: float = 1e-3  # added to the within-model covariance (standardised units; 1e-1 / 1e-2 / 1e-3 measured)
    bandwidth: float = 2.0  # the kernel's variance in the discriminant subspace (0.5 / 1 / 2 / 4 measured)
    seed: int = 1  # the renders' viewpoints and lights (the training sprite bank uses 0)


class Identifier:
    """Which model a crop's embedding shows (see the module docstring): a kernel density over
    each model's bank crops in Fisher's discriminant subspace."""

    def __init__(self, cad_ids: list[str], mean: np.ndarray, scale: np.ndarray, projection: np.ndarray,
                 points: np.ndarray, labels: np.ndarray, bandwidth: float):
        self.cad_ids = list(cad_ids)
        self.mean, self.scale, self.projection = mean, scale, projection
        # float64 once here: converting per call cost more than the distances
        self.points, self.labels, self.bandwidth = np.asarray(points, np.float64), labels, bandwidth
        self._sq = (self.points ** 2).sum(1)
        self._counts = np.bincount(labels, minlength=len(self.cad_ids))

    @classmethod
    def fit(cls, embeddings: dict[str, np.ndarray], ridge: float = IdentityParams.ridge,
            bandwidth: float = IdentityParams.bandwidth) -> "Identifier":
        """embeddings: cad_id -> (n, D) embeddings of that model's crops (n >= 1, two models at least)."""
        import scipy.linalg

        if len(embeddings) < 2:
            raise ValueError("identifying a model needs at least two models")
        ids = sorted(embeddings)
        X = np.concatenate([np.asarray(embeddings[c], np.float64) for c in ids])
        y = np.concatenate([np.full(len(embeddings[c]), k) for k, c in enumerate(ids)])
        mean, scale = X.mean(0), X.std(0) + 1e-4
        Xs = (X - mean) / scale
        M = np.stack([Xs[y == k].mean(0) for k in range(len(ids))])
        within = Xs - M[y]
        S = within.T @ within / len(Xs) + ridge * np.eye(Xs.shape[1])  # within-model scatter
        Mc = M - M.mean(0)
        B = Mc.T @ Mc / len(ids)  # between-model scatter
        # Fisher's directions: B v = l S v, v' S v = 1 (unit within-model spread along each)
        _, V = scipy.linalg.eigh(B, S)
        P = V[:, ::-1][:, : min(len(ids) - 1, Xs.shape[1])]
        return cls(ids, mean, scale, P, Xs @ P, y, bandwidth)

    def log_probs(self, embedding: np.ndarray) -> dict[str, float]:
        """embedding (D,) -> cad_id -> log p(model | crop), over the models it was fitted on:
        log of the mean of exp(-|z - z_i|^2 / 2h) over the model's bank crops z_i, normalised."""
        z = ((np.asarray(embedding, np.float64) - self.mean) / self.scale) @ self.projection
        v = -(self._sq - 2 * self.points @ z + z @ z) / (2 * self.bandwidth)
        m = v.max()
        density = np.bincount(self.labels, weights=np.exp(v - m), minlength=len(self.cad_ids)) / self._counts
        with np.errstate(divide="ignore"):  # a model with no crop near: log 0, floored by the stage
            s = np.log(density) + m
        return dict(zip(self.cad_ids, log_shares(s).tolist()))


class IdentityBank:
    """Per model its crops' embeddings, `<cache dir>/identity/<network>-<IDENTITY_VERSION>/<file key>.npy`."""

    def __init__(self, cache_dir: Path, network_version: str, params: IdentityParams = IdentityParams()):
        recipe = {k: v for k, v in asdict(params).items() if k not in ("ridge", "bandwidth")}  # what the stored embeddings depend on
        crops = hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:8]
        self.dir = Path(cache_dir) / "identity" / f"{network_version}-{IDENTITY_VERSION}-{crops}"

    def path(self, file_key: str) -> Path:
        return self.dir / f"{file_key}.npy"

    def load(self, file_key: str) -> np.ndarray | None:
        p = self.path(file_key)
        return np.load(p).astype(np.float32) if p.is_file() else None

    def save(self, file_key: str, emb: np.ndarray) -> None:
        p = self.path(file_key)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".{os.getpid()}.tmp.npy")  # workers of one host may embed the same model
        np.save(tmp, emb.astype(np.float16))
        tmp.replace(p)


class UniformBackground:
    """What a detection's masked crop has off the object (pose_net.masked_crop), as the
    background a model's crops are pasted on."""

    def sample(self, rng, W: int, H: int) -> np.ndarray:
        from workers.stages.pose_net import MASK_FILL

        return np.full((H, W, 3), MASK_FILL, np.float32)


def model_crops(cad_id: str, category: str, hull: np.ndarray, params: IdentityParams, size: int,
                backgrounds=UniformBackground()) -> np.ndarray:
    """(sprites * crops_per_sprite, size, size, 3) uint8 crops of one model already registered with
    the process renderer, made as the pose network's training crops are (box jitter, occluders,
    colour jitter, noise) over `backgrounds` (anything with sample(rng, W, H)); deterministic in
    (cad_id, params.seed). size: the pose network's input side."""
    from workers.training.pose_crops import PoseCropParams, make_pose_crop
    from workers.training.sprites import SpriteParams, model_rng, render_sprites

    sprites = render_sprites(cad_id, category, hull, SpriteParams(per_model=params.sprites, seed=params.seed))
    rng = model_rng(cad_id, params.seed)
    crops = [make_pose_crop([sprites], [category], backgrounds, rng, PoseCropParams(size=size))[0]
             for _ in range(len(sprites.hw) * params.crops_per_sprite)]
    return np.stack(crops)


class IdentityStage:
    """The pipeline's identity cue: keeps the bank in step with the loaded models and answers
    log p(model | crop) for a detection's embedding."""

    def __init__(self, cache_dir: Path, pose_net, ensure_render_model, params: IdentityParams = IdentityParams()):
        self.pose_net, self.ensure_render_model, self.params = pose_net, ensure_render_model, params
        self.bank = IdentityBank(cache_dir, pose_net.version, params)
        self.version = f"{self.bank.dir.name}-kde{params.bandwidth:g}-ridge{params.ridge:g}"  # bank + discriminant
        self.identifier: Identifier | None = None
        self._fitted_on: frozenset = frozenset()

    def refresh(self, models: dict, progress: bool = True) -> None:
        """models: cad_id -> cad_store.cache.ModelViews (the render cache's loaded models). Embeds
        the crops of models the bank lacks (~1 s each; the whole default catalog once, ~1.5 min)
        and refits the discriminant when the set of models changed."""
        from tqdm import tqdm

        keys = {cad_id: mv.path.stem for cad_id, mv in models.items()}
        if frozenset(keys.values()) == self._fitted_on:
            return
        missing = [c for c, k in keys.items() if not self.bank.path(k).is_file()]
        for cad_id in tqdm(missing, desc="identity bank", unit="model", disable=not progress or len(missing) < 4):
            mv = models[cad_id]
            self.ensure_render_model(cad_id)
            crops = model_crops(cad_id, mv.category, mv.hull, self.params, self.pose_net.config.input_size)
            self.bank.save(keys[cad_id], self.pose_net.embed(crops))
        embeddings = {c: e for c, k in keys.items() if (e := self.bank.load(k)) is not None}
        self.identifier = (Identifier.fit(embeddings, self.params.ridge, self.params.bandwidth)
                           if len(embeddings) >= 2 else None)
        self._fitted_on = frozenset(keys.values())
        log.info("identity cue fitted on %d models (%d embedded now)", len(embeddings), len(missing))

    def log_probs(self, embedding: np.ndarray | None, cad_ids: list[str]) -> dict[str, float]:
        """cad_id -> log p for the candidates, or {} when any of them is unknown to the
        discriminant (then no candidate gets the cue: a missing value must not count as unlikely)."""
        if self.identifier is None or embedding is None:
            return {}
        lp = self.identifier.log_probs(embedding)
        if any(c not in lp for c in cad_ids):
            return {}
        return {c: max(lp[c], LOG_P_FLOOR) for c in cad_ids}

    def category_probs(self, embedding: np.ndarray | None, category_of: dict[str, str]) -> dict[str, float]:
        """category -> the summed probability of its models (all models the cue knows), or {}."""
        if self.identifier is None or embedding is None:
            return {}
        return summed_by_category(self.identifier.log_probs(embedding), category_of)


def summed_by_category(log_probs: dict[str, float], category_of: dict[str, str]) -> dict[str, float]:
    """cad_id -> log p  ->  category -> the summed p of its models (models category_of lacks are left out)."""
    out: dict[str, float] = {}
    for c, v in log_probs.items():
        if c in category_of:
            out[category_of[c]] = out.get(category_of[c], 0.0) + math.exp(v)
    return out


LOG_P_FLOOR = -10.0  # log p below this is "not this model" all the same (-10 / -20 / none measured with the linear discriminant, kept for the density)
