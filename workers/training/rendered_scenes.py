"""A bank of 3D-rendered scenes with SegNet's own masks, for MaskNet's training.

The sprite composites MaskNet v1 learnt from are 2D pastes at SegNet's input size, their coarse
masks simulated. Photos are whole 3D renders (perspective, the panorama's light, contact shadows,
occluders, JPEG) at full size, and what MaskNet gets at run time is SegNet's mask of them. This
bank holds exactly that: scenes from the yardstick's generator (workers/bench/make.py) under a
seed of their own (``BANK_SEED``; the yardstick and the tuning sets are seeds 0, 1, 2), and for
each, SegNet's mask of the object (the detection whose box overlaps the object's most,
IoU >= 0.5), before any refinement.

Layout under out_dir: the test-set layout of make.py (images/, masks/, gt.jsonl, manifest.json)
plus ``coarse/000000.png`` (uint8 0/255) for scenes SegNet found the object in.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

BANK_SEED = 100  # none of the benchmark sets' seeds


def build_rendered_bank(catalog, out_dir: Path, n: int, detector, seed: int = BANK_SEED, progress: bool = True) -> Path:
    """Render n scenes (skipped when out_dir already holds n of this seed) and write SegNet's
    coarse mask of each found object (kept while the detector's version is the same).
    detector: a NetDetector without refinement."""
    from tqdm import tqdm

    from workers.bench.detect_eval import match_detections
    from workers.bench.make import load_test_set, make_test_set

    out_dir = Path(out_dir)
    manifest, coarse = out_dir / "manifest.json", out_dir / "coarse"
    done = json.loads(manifest.read_text()) if manifest.is_file() else {}
    if done.get("n") != n or done.get("seed") != seed:
        shutil.rmtree(coarse, ignore_errors=True)  # another bank's masks
        make_test_set(catalog, out_dir, n, seed, progress=progress)
    stamp = coarse / "detector.txt"  # masks of another detector (SegNet retrained) are not this one's
    if stamp.is_file() and stamp.read_text() != detector.version:
        shutil.rmtree(coarse)
    coarse.mkdir(exist_ok=True)
    stamp.write_text(detector.version)
    for r in tqdm(load_test_set(out_dir), desc="SegNet masks", unit="img", disable=not progress):
        path = coarse / Path(r["mask_path"]).name
        if path.is_file() or not r["objects"]:
            continue
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        preds = detector.detect(rgb, max_objects=3)
        match = match_detections(preds, r["objects"])
        if match:
            cv2.imwrite(str(path), preds[match[0][1]].mask.astype(np.uint8) * 255)
    return out_dir


class RenderedBank:
    """The bank's scenes that have a coarse mask: sample k -> (rgb, coarse bool, exact bool)."""

    def __init__(self, root: Path):
        root = Path(root)
        self.items = sorted(p.name for p in (root / "coarse").glob("*.png"))
        if not self.items:
            raise ValueError(f"{root} holds no rendered scenes with SegNet masks (cadpose train mask-refiner builds them)")
        self.root = root

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int):
        name = self.items[k]
        rgb = cv2.cvtColor(cv2.imread(str(self.root / "images" / name.replace(".png", ".jpg"))), cv2.COLOR_BGR2RGB)
        exact = cv2.imread(str(self.root / "masks" / name), cv2.IMREAD_GRAYSCALE) > 127
        coarse = cv2.imread(str(self.root / "coarse" / name), cv2.IMREAD_GRAYSCALE) > 127
        return rgb, coarse, exact
