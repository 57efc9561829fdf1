"""MaskNet (workers/nets/masknet.py) re-segments each detected object from its crop and coarse mask.

The crop is a square window centred on the coarse mask's box, its side the box's long side x
(1 + context), resampled to the network's size; parts past the photo's border are black (and
off the mask). The predicted probability goes back through the same window, and the mask is
where it is at least ``threshold``. Training (workers/training/train_mask_refiner.py) cuts its
crops with these same functions, so the network sees at run time what it saw in training.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from cad_store.views import mask_bbox
from workers.nets.inference import fast_cpu
from workers.nets.masknet import MaskNet, MaskNetConfig
from workers.nets.weights import SHIPPED_DIR, load_network
from workers.stages.detect_classical import DEFAULT_CONFIG, clean_mask


def default_weights() -> Path:
    return SHIPPED_DIR / "masknet-v3.safetensors"


def crop_window(bbox, context: float) -> tuple[int, int, int]:
    """[x0, y0, x1, y1] pixel-edge box -> (left, top, side) of the square window in whole pixels
    (it may reach past the photo)."""
    x0, y0, x1, y1 = bbox
    side = max(16, int(np.ceil(max(x1 - x0, y1 - y0) * (1.0 + context))))
    # pixel-edge centre (x0 + x1) / 2; the window's left edge is a whole pixel
    left, top = int(round((x0 + x1) / 2 - side / 2)), int(round((y0 + y1) / 2 - side / 2))
    return left, top, side


def _cut(image: np.ndarray, window: tuple[int, int, int]) -> np.ndarray:
    """The window of image (H, W[, C]), zero past the border."""
    left, top, side = window
    H, W = image.shape[:2]
    out = np.zeros((side, side) + image.shape[2:], image.dtype)
    xs0, ys0, xs1, ys1 = max(0, left), max(0, top), min(W, left + side), min(H, top + side)
    if xs1 > xs0 and ys1 > ys0:
        out[ys0 - top:ys1 - top, xs0 - left:xs1 - left] = image[ys0:ys1, xs0:xs1]
    return out


def cut_crop(image: np.ndarray, window: tuple[int, int, int], size: int) -> np.ndarray:
    """The window of image resampled to size x size (area-averaged when shrinking); bool -> float32."""
    part = _cut(image, window)  # the window first: converting the whole photo's mask cost more than the net
    if part.dtype == bool:
        part = part.astype(np.float32)
    interp = cv2.INTER_AREA if window[2] > size else cv2.INTER_LINEAR
    return cv2.resize(part, (size, size), interpolation=interp)


def paste_crop(prob: np.ndarray, window: tuple[int, int, int], hw: tuple[int, int]) -> np.ndarray:
    """(size, size) float map of the window -> (H, W) float32, 0 off the window."""
    left, top, side = window
    H, W = hw
    full = cv2.resize(prob.astype(np.float32), (side, side), interpolation=cv2.INTER_LINEAR)
    out = np.zeros((H, W), np.float32)
    xs0, ys0, xs1, ys1 = max(0, left), max(0, top), min(W, left + side), min(H, top + side)
    if xs1 > xs0 and ys1 > ys0:
        out[ys0:ys1, xs0:xs1] = full[ys0 - top:ys1 - top, xs0 - left:xs1 - left]
    return out


def crop_input(rgb: np.ndarray, coarse: np.ndarray, window, size: int) -> np.ndarray:
    """-> (4, size, size) float32: the crop's RGB 0..255 and its coarse mask 0..1."""
    c = cut_crop(rgb, window, size).astype(np.float32)
    m = cut_crop(coarse.astype(bool, copy=False), window, size)
    return np.concatenate([c.transpose(2, 0, 1), m[None]], 0)


class NetMaskRefiner:
    """Detected masks re-segmented by MaskNet; ~ one small forward pass per object."""

    def __init__(self, weights: str | Path | None = None, device: str = "cpu", threshold: float = 0.5,
                 runtime: str = "auto"):
        weights = Path(weights) if weights else default_weights()
        self.model, self.config = load_network(weights, "masknet", MaskNetConfig, MaskNet, device)
        self.device = next(self.model.parameters()).device
        S = self.config.size
        example = torch.rand(1, 4, S, S, generator=torch.Generator().manual_seed(0)) * torch.tensor([255, 255, 255, 1.0]).view(1, 4, 1, 1)
        self.model = fast_cpu(self.model, example, runtime=runtime, dynamic={0: "batch"})
        self.threshold = threshold
        self.version = f"{self.config.version}-{weights.stem}"

    def probabilities(self, rgb: np.ndarray, coarse: list[np.ndarray]) -> list[np.ndarray | None]:
        """(H, W) float32 object probability of each coarse (H, W) bool mask in rgb (H, W, 3) uint8,
        None for an empty one; the crops in one batch (one pass of the network for all the
        objects of a photo)."""
        windows = [None if (bb := mask_bbox(c)) is None else crop_window(bb, self.config.context) for c in coarse]
        crops = [crop_input(rgb, c, w, self.config.size) for c, w in zip(coarse, windows) if w is not None]
        if not crops:
            return [None] * len(coarse)
        x = torch.from_numpy(np.stack(crops)).to(self.device)
        with torch.inference_mode():
            p = iter(torch.sigmoid(self.model(x))[:, 0].float().cpu().numpy())
        return [None if w is None else paste_crop(next(p), w, rgb.shape[:2]) for w in windows]

    def _mask(self, p: np.ndarray | None, coarse: np.ndarray) -> np.ndarray:
        if p is None:
            return coarse
        out = clean_mask(p >= self.threshold, DEFAULT_CONFIG)
        return out if out.any() else coarse

    def refine(self, rgb: np.ndarray, coarse: np.ndarray) -> np.ndarray:
        """The re-segmented (H, W) bool mask; the coarse mask itself when nothing is left."""
        return self.refine_many(rgb, [coarse])[0]

    def refine_many(self, rgb: np.ndarray, coarse: list[np.ndarray]) -> list[np.ndarray]:
        """refine() of each coarse mask, the network run once on all of their crops."""
        return [self._mask(p, c) for p, c in zip(self.probabilities(rgb, coarse), coarse)]
