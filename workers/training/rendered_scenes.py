"""Banks of 3D-rendered scenes for the networks' training: MaskNet's (with SegNet's own masks),
PoseNet's (the objects' crops) and SegNet's (whole scenes).

The sprite composites the networks first learnt from are 2D pastes at SegNet's input size.
Photos are whole 3D renders (perspective, the panorama's light, contact shadows, occluders, JPEG)
at full size. A bank holds such scenes from the yardsticks' generators (workers/bench/make.py,
or make_multi.py for 2-3 overlapping objects) under a seed of their own (``BANK_SEED``; the
benchmark sets are seeds 0, 1, 2).

Layout under out_dir: the test-set layout of make.py (images/, masks/, gt.jsonl, manifest.json;
multi-object banks also instances/), plus, for MaskNet, ``coarse/000000.png`` (uint8 0/255):
SegNet's mask of the object (the detection whose box overlaps the object's most, IoU >= 0.5,
before any refinement) for scenes SegNet found it in; in a multi-object bank one
``coarse/000000_k.png`` per object found, k its index in the scene's record (instances/ == k + 1). PoseNet (``RenderedObjects``) and SegNet
(``RenderedScenes``) read the scenes and their ground truth only.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

BANK_SEED = 100  # none of the benchmark sets' seeds


def render_scenes(catalog, out_dir: Path, n: int, seed: int = BANK_SEED, progress: bool = True,
                  multi: bool = False) -> Path:
    """Render n scenes under out_dir, skipped when it already holds n of this seed and kind.
    multi: scenes of the multi-object yardstick's generator (workers/bench/make_multi.py: 2-3
    objects, overlapping; instances/ maps which pixel is whose)."""
    from workers.bench.make import make_test_set
    from workers.bench.make_multi import make_multi_set

    out_dir = Path(out_dir)
    manifest = out_dir / "manifest.json"
    done = json.loads(manifest.read_text()) if manifest.is_file() else {}
    if done.get("n") != n or done.get("seed") != seed or (done.get("kind") == "multi") != multi:
        shutil.rmtree(out_dir / "coarse", ignore_errors=True)  # another bank's masks
        (make_multi_set if multi else make_test_set)(catalog, out_dir, n, seed, progress=progress)
    return out_dir


def build_rendered_bank(catalog, out_dir: Path, n: int, detector, seed: int = BANK_SEED, progress: bool = True,
                        multi: bool = False) -> Path:
    """Render n scenes (render_scenes) and write SegNet's coarse mask of each found object (kept
    while the detector's version is the same). detector: a NetDetector without refinement.
    multi: 2-3 overlapping objects a scene, each found one's mask kept (detected as a request
    for 3 objects is, so by the several-object network where the detector has one)."""
    from tqdm import tqdm

    from workers.bench.detect_eval import match_detections
    from workers.bench.make import load_test_set

    out_dir = render_scenes(catalog, out_dir, n, seed, progress, multi=multi)
    coarse = out_dir / "coarse"
    stamp = coarse / "detector.txt"  # masks of another detector (SegNet retrained) are not this one's
    if stamp.is_file() and stamp.read_text() != detector.version:
        shutil.rmtree(coarse)
    coarse.mkdir(exist_ok=True)
    stamp.write_text(detector.version)
    for r in tqdm(load_test_set(out_dir), desc="SegNet masks", unit="img", disable=not progress):
        stem = Path(r["mask_path"]).stem
        if not r["objects"] or (coarse / f"{stem}.png").is_file() or (coarse / f"{stem}.done").is_file():
            continue
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        preds = detector.detect(rgb, max_objects=3)
        match = match_detections(preds, r["objects"])
        if not multi:
            if match:
                cv2.imwrite(str(coarse / f"{stem}.png"), preds[match[0][1]].mask.astype(np.uint8) * 255)
            continue
        for g, k, _ in match:
            cv2.imwrite(str(coarse / f"{stem}_{g}.png"), preds[k].mask.astype(np.uint8) * 255)
        (coarse / f"{stem}.done").touch()  # a scene with nothing found is not detected again
    return out_dir


class RenderedBank:
    """The banks' objects that have a coarse mask: sample k -> (rgb, coarse bool, exact bool).
    roots: one bank or several (single- and multi-object ones, build_rendered_bank)."""

    def __init__(self, roots):
        roots = [Path(roots)] if isinstance(roots, (str, Path)) else [Path(r) for r in roots]
        self.items = [(root, p.stem) for root in roots for p in sorted((root / "coarse").glob("*.png"))]
        if not self.items:
            raise ValueError(f"{', '.join(map(str, roots))}: no rendered scenes with SegNet masks "
                             "(cadpose train mask-refiner builds them)")

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int):
        root, name = self.items[k]
        scene, _, obj = name.partition("_")  # 000123 (the scene's one object) or 000123_1 (its object 1)
        rgb = cv2.cvtColor(cv2.imread(str(root / "images" / f"{scene}.jpg")), cv2.COLOR_BGR2RGB)
        if obj:
            exact = cv2.imread(str(root / "instances" / f"{scene}.png"), cv2.IMREAD_GRAYSCALE) == int(obj) + 1
        else:
            exact = cv2.imread(str(root / "masks" / f"{scene}.png"), cv2.IMREAD_GRAYSCALE) > 127
        coarse = cv2.imread(str(root / "coarse" / f"{name}.png"), cv2.IMREAD_GRAYSCALE) > 127
        return rgb, coarse, exact


def _records(roots) -> list[dict]:
    """The gt.jsonl records of every bank in roots that holds one (load_test_set)."""
    from workers.bench.make import load_test_set

    return [r for root in map(Path, roots) if (root / "gt.jsonl").is_file() for r in load_test_set(root)]


class RenderedObjects:
    """Every ground-truth object of the bank's scenes: sample k -> (rgb, object record of
    workers/bench/make.py: bbox, azimuth / elevation / inplane in the paper's convention, category)."""

    def __init__(self, root: Path):
        self.items = [(r["path"], o) for r in _records([root]) for o in r["objects"]]
        if not self.items:
            raise ValueError(f"{root} holds no rendered objects (cadpose train pose --rendered-scenes N renders them)")

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, k: int):
        path, obj = self.items[k]
        return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB), obj


class RenderedScenes:
    """The banks' scenes as SegNet training scenes: sample k -> (rgb, instances, semantic) at
    width x height, the scene scaled to cover it (x U(1, max_zoom)) and cut about its objects;
    objects less than min_visible visible are 'ignore' pixels, as in scenes.make_scene. roots:
    banks of render_scenes, single-object or multi-object (whose instances/ say whose pixel is whose)."""

    def __init__(self, roots):
        self.records = _records(roots)
        if not self.records:
            raise ValueError(f"{', '.join(map(str, roots))}: no rendered scenes (cadpose train detector --rendered-scenes N "
                             "renders them)")

    def __len__(self) -> int:
        return len(self.records)

    def sample(self, k: int, categories: list[str], rng: np.random.Generator, width: int, height: int,
               min_visible: float = 0.3, max_zoom: float = 1.4):
        from workers.bench.detect_eval import gt_instances
        from workers.training.scenes import IGNORE

        r = self.records[k]
        rgb = cv2.cvtColor(cv2.imread(str(r["path"])), cv2.COLOR_BGR2RGB)
        ids = gt_instances(r).astype(np.uint8)  # k on the k-th object's pixels; <= 3 objects a scene
        h, w = ids.shape
        s = max(width / w, height / h) * float(rng.uniform(1.0, max_zoom))
        sw, sh = max(width, round(w * s)), max(height, round(h * s))
        rgb = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA)
        ids = cv2.resize(ids, (sw, sh), interpolation=cv2.INTER_NEAREST)
        # the window: anywhere that holds the objects' box, else centred on it
        x0, y0 = 0, 0
        if r["objects"]:
            boxes = np.array([o["bbox"] for o in r["objects"]]) * s
            x0 = _window(boxes[:, 0].min(), boxes[:, 2].max(), width, sw, rng)
            y0 = _window(boxes[:, 1].min(), boxes[:, 3].max(), height, sh, rng)
        rgb, ids = rgb[y0:y0 + height, x0:x0 + width], ids[y0:y0 + height, x0:x0 + width]
        inst = np.zeros((height, width), np.int32)
        sem = np.zeros((height, width), np.uint8)
        for j, o in enumerate(r["objects"]):
            m = ids == j + 1
            if not m.any():
                continue
            if o["visible_fraction"] < min_visible or m.sum() < 40:
                sem[m] = IGNORE
            else:
                inst[m], sem[m] = int(inst.max()) + 1, categories.index(o["category"]) + 1
        if rng.random() < 0.5:  # a mirror image is as good a photo
            rgb, inst, sem = rgb[:, ::-1], inst[:, ::-1], sem[:, ::-1]
        return np.ascontiguousarray(rgb), np.ascontiguousarray(inst), np.ascontiguousarray(sem)


def _window(lo: float, hi: float, size: int, total: int, rng: np.random.Generator) -> int:
    """Start of a size-long window in [0, total) holding [lo, hi) when it fits, else centred on it."""
    first, last = int(np.ceil(hi)) - size, int(np.floor(lo))
    first, last = max(0, first), min(total - size, last)
    if first <= last:
        return int(rng.integers(first, last + 1))
    return int(np.clip(round((lo + hi) / 2 - size / 2), 0, total - size))
