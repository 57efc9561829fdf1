"""The default detector: SegNet (workers/nets/segnet.py) from a safetensors weights file.

The work image is resized to the network's long side (config.input_long_side: v6 384 px, v15a
640; both sides multiples of 4) and padded to multiples of 32; instances are decoded at 1/4 resolution
(Panoptic-DeepLab grouping) and their masks upsampled to the work image (foreground probability
bilinearly, so outlines are smooth). The decoding's parameters count cells of a 384 px input; a
network that runs at another long side gets them scaled (DecodeParams.at_scale).

A request that wants several objects can be detected by a second SegNet (``several_weights``,
by default v15a: v9x, whose contact head cuts merged neighbours apart, fine-tuned at 512 px (v14b)
and then at 640 px, where neighbours lie more cells apart and small objects cover more of them);
one-object requests and client boxes always use the first (v6), which is better alone (measured:
docs/BENCHMARKS.md "Two networks", "SegNet v14a / v14b", "SegNet v15a").

SegNet finds the objects and names their category; each mask is then re-segmented
(CADPOSE_DETECTOR_REFINE, CADPOSE_MASK_REFINER), by default twice, both started from SegNet's own
mask, and united (``union``): GrabCut (``refine_grabcut``, workers/stages/mask_refine.py) follows
the photo's edges (median mask IoU 0.83 -> 0.91 on the yardstick, ~25 ms per object); MaskNet
(``refiner``, workers/stages/mask_refine_net.py: 0.91, ~8 ms) keeps parts GrabCut drops; then
(``edge_snap``, workers/stages/mask_edges.py) the united outline is moved onto the photo's edges
at full size. Several objects' refinements run at once (GrabCut and the snap on threads,
MaskNet on all crops in one batch), each giving the mask it gives alone. Either
alone, or MaskNet then GrabCut seeded by its mask, are options (docs/BENCHMARKS.md, "MaskNet: a
mask refiner trained here"). With a client box, GrabCut segments inside
that box, started from the box alone (SegNet's masks of such crops are worse seeds, measured), and
SegNet, run on the box plus half its size on every side (a tight crop makes the object larger
than any in training), still gives the category.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from cad_store.views import mask_bbox
from workers.nets.inference import fast_cpu
from workers.nets.segnet import SegNet, SegNetConfig
from workers.nets.segnet_codec import TUNED_SIDE, DecodeParams, decode
from workers.nets.weights import SHIPPED_DIR, load_network
from workers.stages.detect import Instance, clip_hint, check_rgb
from workers.stages.mask_edges import EdgeSnap, snap_to_edges
from workers.stages.mask_refine import SeededGrabCut, refine_mask


def mirror_average(maps: np.ndarray, h: int, w: int, negate: int | None = None) -> np.ndarray:
    """maps (2, C, H, W) of an image and its mirror image -> (C, H, W), their mean in the image's
    frame over the valid h x w cells (cell j of a width-w map mirrors to w - 1 - j, exactly: the
    input width is a multiple of the stride). negate: the channel that flips sign (the offsets' dx)."""
    back = maps[1].copy()
    back[:, :h, :w] = maps[1][:, :h, :w][:, :, ::-1]
    if negate is not None:
        back[negate] = -back[negate]
    return (maps[0] + back) / 2


def default_weights() -> Path:
    return SHIPPED_DIR / "segnet-v6.safetensors"


def default_several_weights() -> Path:
    return SHIPPED_DIR / "segnet-v15a.safetensors"


def _segnet(weights: str | Path, device: str, runtime: str) -> tuple:
    """(runnable model, SegNetConfig, torch device) of a SegNet weights file."""
    model, config = load_network(weights, "segnet", SegNetConfig, SegNet, device)
    dev = next(model.parameters()).device
    example = torch.rand(1, 3, 288, 384, generator=torch.Generator().manual_seed(0)) * 255
    # ONNX Runtime (or BN folded, channels-last): 2-4x on the CPU, the same outputs; any photo shape
    return fast_cpu(model, example, runtime=runtime, dynamic={0: "batch", 2: "height", 3: "width"}), config, dev


class NetDetector:
    def __init__(self, weights: str | Path, device: str = "auto", params: DecodeParams = DecodeParams(),
                 hint_margin: float = 0.5, hint_grabcut: bool = True, refine_grabcut: bool = False, refiner=None,
                 union: bool = False, edge_snap: EdgeSnap | None = None, flip: bool = False,
                 runtime: str = "auto", several_weights: str | Path | None = None, refine_threads: int = 1,
                 several_grabcut: bool = True, hint_refiner: bool = True):
        self.model, self.config, self.device = _segnet(weights, device, runtime)
        # a second network for requests that want several objects (measured: one trained on to part
        # neighbours finds more of them and loses one-object photos, so each request gets the better one)
        self.several_model = self.several_config = None
        if several_weights is not None and Path(several_weights).resolve() != Path(weights).resolve():
            self.several_model, self.several_config, _ = _segnet(several_weights, device, runtime)
            if list(self.several_config.categories) != list(self.config.categories):
                raise ValueError(f"{several_weights} names other categories than {weights}: "
                                 f"{self.several_config.categories} vs {self.config.categories}")
        self.params = params
        self.flip = flip  # SegNet's maps averaged with its mirror image's (measured: docs/BENCHMARKS.md)
        self.hint_margin = hint_margin
        self.hint_grabcut = hint_grabcut  # client box: GrabCut's mask inside it (measured tighter), SegNet's category
        # ... which the refiner re-segments, united with it and snapped, inside the box (measured tighter still)
        self.hint_refiner = hint_refiner and refiner is not None and hint_grabcut
        self.refine_grabcut = refine_grabcut  # no box: GrabCut seeded by each SegNet mask (tighter, +~25 ms each)
        self.refiner = refiner  # no box: a NetMaskRefiner re-segments each SegNet mask first (GrabCut's seed then)
        # ... or, with union and both: GrabCut and the refiner each re-segment SegNet's mask, and the
        # object is where either says it is (each misses parts the other keeps: measured better than either)
        self.union = union and refiner is not None and refine_grabcut
        self.edge_snap = edge_snap  # no box: each final mask's outline moved onto the photo's edges
        # several objects wanted: False skips GrabCut, MaskNet's masks alone (measured: docs/BENCHMARKS.md)
        self.several_grabcut = several_grabcut or refiner is None
        self.refine_threads = max(1, int(refine_threads))  # several objects' refinements at once
        self._pool, self._pool_pid = None, 0  # their threads, started by the first photo with several objects
        self.refine_params = SeededGrabCut()
        self.hint_params = SeededGrabCut(enlarge=0.0, slack=0.0, iters=3)  # outside the client's box is background
        self.categories = list(self.config.categories)
        grabcut = f"grabcut-seeded-i{self.refine_params.iters}"  # its iterations change the masks a little
        if self.union:
            self.version = f"{self.config.version}-{Path(weights).stem}+union({refiner.version},{grabcut})"
        else:
            self.version = (f"{self.config.version}-{Path(weights).stem}" + (f"+{refiner.version}" if refiner else "")
                            + (f"+{grabcut}" if refine_grabcut else ""))
        if edge_snap is not None:
            self.version += f"+edges(r{edge_snap.radius_frac:g})"
        if flip:
            self.version += "+flip"
        if self.several_model is not None:
            self.version += f"+several({Path(several_weights).stem})"
        if self.hint_refiner:
            self.version += "+hint-refined"
        if not self.several_grabcut and refine_grabcut:
            self.version += "+no-grabcut(several)"
        if params.vote_radius > 0:
            self.version += f"+votes(r{params.vote_radius:g},n{params.vote_min_cells},several)"
        if params.cut_threshold > 0 and (self.several_config or self.config).boundary:
            self.version += (f"+cuts(t{params.cut_threshold:g},f{params.cut_min_frac:g}"
                             + (",other-category" if params.cut_other_category else "") + ",several)")

    # -- one forward pass ----------------------------------------------------------------------
    def _run(self, rgb: np.ndarray, several: bool = False) -> list:
        """Decoded instances of rgb (h, w, 3), masks at rgb's size. several: the caller wants more
        than one object, so the offsets' votes may add centres the heatmap missed (measured: they
        separate neighbours, and on one-object photos cut as many objects as they free from
        occluders); it runs the several-object network when there is one."""
        model, config = self.model, self.config
        if several and self.several_model is not None:
            model, config = self.several_model, self.several_config
        H, W = rgb.shape[:2]
        side = config.input_long_side
        s = side / max(H, W)
        h_in, w_in = max(32, int(round(H * s / 4)) * 4), max(32, int(round(W * s / 4)) * 4)
        small = cv2.resize(rgb, (w_in, h_in), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        Hp, Wp = -(-h_in // 32) * 32, -(-w_in // 32) * 32
        pad = np.zeros((1 + self.flip, Hp, Wp, 3), np.float32)
        pad[0, :h_in, :w_in] = small
        if self.flip:
            pad[1, :h_in, :w_in] = small[:, ::-1]
        x = torch.from_numpy(pad).permute(0, 3, 1, 2).to(self.device)
        with torch.inference_mode():
            out = model(x)
        sem, ctr, off = (out[k].float().cpu().numpy() for k in ("semantic", "center", "offset"))
        bnd = out["boundary"].float().cpu().numpy() if "boundary" in out else None
        h4, w4 = h_in // 4, w_in // 4
        if self.flip:  # offsets are (dy, dx): the mirror's dx changes sign
            sem, ctr, off = mirror_average(sem, h4, w4), mirror_average(ctr, h4, w4), mirror_average(off, h4, w4, negate=1)
            bnd = None if bnd is None else mirror_average(bnd, h4, w4)
        else:
            sem, ctr, off = sem[0], ctr[0], off[0]
            bnd = None if bnd is None else bnd[0]
        # votes and cuts part neighbours; on one-object photos they cut the object as often
        params = self.params if several else replace(self.params, vote_radius=0.0, cut_threshold=0.0)
        params = params.at_scale(side / TUNED_SIDE)  # the parameters count cells of a 384 px input
        return decode(sem, ctr, off, (H, W), valid_hw=(h4, w4), params=params, boundary_logits=bnd)

    def _instance(self, d, offset_xy=(0, 0), full_hw=None, clip_box=None) -> Instance | None:
        mask = d.mask
        if full_hw is not None:  # a crop's mask back into the work image
            full = np.zeros(full_hw, bool)
            x0, y0 = offset_xy
            full[y0:y0 + mask.shape[0], x0:x0 + mask.shape[1]] = mask
            mask = full
        if clip_box is not None:
            mask = _inside(mask, clip_box)
        bb = mask_bbox(mask)
        if bb is None:
            return None
        probs = {c: float(p) for c, p in zip(self.categories, d.category_probs)}
        return Instance(bbox=bb, mask=mask, score=d.score, category=max(probs, key=probs.get) if probs else None,
                        category_probs=probs)

    def _refined(self, rgb: np.ndarray, inst: Instance, box=None, params: SeededGrabCut | None = None,
                 seeded: bool = True) -> Instance:
        """inst with its mask re-segmented by GrabCut (mask_refine), seeded from SegNet's mask or
        from the box alone, in `box` when given (the client's); SegNet's score and category are kept."""
        mask = refine_mask(rgb, inst.mask if seeded else None, params or self.refine_params, box=box)
        return _remasked(inst, mask, box)

    def _hint_refined(self, rgb: np.ndarray, inst: Instance, box) -> Instance:
        """GrabCut's mask from the client's box, re-segmented by the refiner from it, the two united
        and snapped to the photo's edges, inside the box. An empty mask stays empty (nothing to start from)."""
        if not inst.mask.any():
            return inst
        mask = inst.mask | self.refiner.refine(rgb, inst.mask)
        if self.edge_snap is not None:
            mask = snap_to_edges(rgb, mask, self.edge_snap)
        return _remasked(inst, _inside(mask, box), box)

    def _threads(self, n: int) -> ThreadPoolExecutor | None:
        """The refinement threads when n objects' work can share them (OpenCV's GrabCut and
        guided filter release the GIL); None for one object or one thread."""
        if n < 2 or self.refine_threads < 2:
            return None
        if self._pool is None or self._pool_pid != os.getpid():  # a forked child has none of the parent's threads
            self._pool, self._pool_pid = ThreadPoolExecutor(self.refine_threads, thread_name_prefix="refine"), os.getpid()
        return self._pool

    def _map(self, fn, items: list) -> list:
        pool = self._threads(len(items))
        return [fn(i) for i in items] if pool is None else list(pool.map(fn, items))

    def _refined_all(self, rgb: np.ndarray, out: list[Instance], grabcut: bool = True) -> list[Instance]:
        """Each instance's mask re-segmented (CADPOSE_MASK_REFINER) and snapped to the photo's
        edges. The objects' GrabCuts run on the threads while MaskNet takes all of their crops
        in one batch; every mask is the one the object alone would get (each GrabCut seeds
        OpenCV's thread RNG itself). grabcut False: MaskNet's masks without GrabCut's (where
        there is a MaskNet)."""
        if not out:
            return out
        seeds = [i.mask for i in out]
        grabcut = self.refine_grabcut and (grabcut or self.refiner is None)
        union = self.union and grabcut
        from_seeds = grabcut and (union or self.refiner is None)  # GrabCut started from SegNet's masks
        pool = self._threads(len(seeds))
        pending = [pool.submit(refine_mask, rgb, m, self.refine_params) for m in seeds] if from_seeds and pool else None
        masks = seeds if self.refiner is None else self.refiner.refine_many(rgb, seeds)  # meanwhile, on this thread
        if from_seeds:
            grabbed = [f.result() for f in pending] if pending else [refine_mask(rgb, m, self.refine_params) for m in seeds]
            masks = [g | n for g, n in zip(grabbed, masks)] if union else grabbed
        elif grabcut:  # net+grabcut: GrabCut seeded by MaskNet's masks
            masks = self._map(lambda m: refine_mask(rgb, m, self.refine_params), masks)
        if self.edge_snap is not None:
            masks = self._map(lambda m: snap_to_edges(rgb, m, self.edge_snap), masks)
        return [_remasked(i, m) for i, m in zip(out, masks)]

    # -- the Detector interface ----------------------------------------------------------------
    def detect(self, rgb: np.ndarray, max_objects: int = 1, hint_bbox=None, wanted: int | None = None) -> list[Instance]:
        check_rgb(rgb)
        H, W = rgb.shape[:2]
        if hint_bbox is None:
            several = (max_objects if wanted is None else wanted) > 1
            out = [self._instance(d) for d in self._run(rgb, several)]
            return self._refined_all(rgb, [i for i in out if i is not None][: max(1, int(max_objects))],
                                     grabcut=self.several_grabcut or not several)
        x0, y0, x1, y1 = clip_hint(hint_bbox, W, H)
        m = self.hint_margin * max(x1 - x0, y1 - y0)
        cx0, cy0 = int(max(0, np.floor(x0 - m))), int(max(0, np.floor(y0 - m)))
        cx1, cy1 = int(min(W, np.ceil(x1 + m))), int(min(H, np.ceil(y1 + m)))
        decoded = self._run(np.ascontiguousarray(rgb[cy0:cy1, cx0:cx1]))
        best, best_px = None, 0
        for d in decoded:
            inst = self._instance(d, (cx0, cy0), (H, W), (x0, y0, x1, y1))
            if inst is not None and inst.mask.sum() > best_px:
                best, best_px = inst, int(inst.mask.sum())
        if self.hint_grabcut:  # from the client's box alone: SegNet's masks of crops are measured worse seeds
            keep = best or Instance((x0, y0, x1, y1), np.zeros((H, W), bool), 0.0)
            inst = self._refined(rgb, keep, (x0, y0, x1, y1), self.hint_params, seeded=False)
            return [self._hint_refined(rgb, inst, (x0, y0, x1, y1)) if self.hint_refiner else inst]
        if best is None:  # nothing segmented inside the client's box: keep the box itself
            return [Instance(bbox=(x0, y0, x1, y1), mask=_inside(np.ones((H, W), bool), (x0, y0, x1, y1)), score=0.0)]
        return [best]


def _inside(mask: np.ndarray, box) -> np.ndarray:
    """mask outside the pixel-edge box [x0, y0, x1, y1] cleared (the client says that is background)."""
    x0, y0, x1, y1 = box
    keep = np.zeros_like(mask)
    keep[max(0, int(np.ceil(y0))):int(np.floor(y1)) + 1, max(0, int(np.ceil(x0))):int(np.floor(x1)) + 1] = True
    return mask & keep


def _remasked(inst: Instance, mask: np.ndarray, box=None) -> Instance:
    """inst with a new mask (and the mask's box; `box`, then inst's own, when it is empty): the
    detector's score and category are kept."""
    return replace(inst, bbox=mask_bbox(mask) or box or inst.bbox, mask=mask)
