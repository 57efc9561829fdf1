"""Mask R-CNN v2 detector adapter (workers/stages/detect_maskrcnn.py) with randomly initialised
weights (nothing is downloaded): weight loading (.pt and .safetensors), output conventions, label map."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torchvision

from app.errors import CadposeError
from workers.nets.weights import save_checkpoint
from workers.stages.detect import Instance
from workers.stages.detect_maskrcnn import (
    COCO_INDEX, COCO_TO_CATALOG, LABEL_TO_CATALOG, MaskRCNNConfig, MaskRCNNDetector,
)

# Small input and few proposals / detections keep a CPU forward pass short.
SMALL = dict(min_size=128, max_size=160, rpn_pre_nms_top_n=200, rpn_post_nms_top_n=50, max_detections=8, device="cpu")
CATALOG = {"bed", "bottle", "bench", "car", "chair", "clock", "motorcycle", "table", "bag", "stove"}


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """(state dict, .pt path, .safetensors path) of a random maskrcnn_resnet50_fpn_v2.

    Randomly initialised heads (BatchNorm at unit running stats) give huge logits that all favour
    one arbitrary label, so the class head is set to constant logits instead: person (not in the
    catalog) > chair > bottle >> the rest, for every proposal."""
    torch.manual_seed(0)
    model = torchvision.models.detection.maskrcnn_resnet50_fpn_v2(weights=None, weights_backbone=None, num_classes=91)
    sd = {k: v.detach().clone() for k, v in model.state_dict().items()}
    sd["roi_heads.box_predictor.cls_score.weight"].zero_()
    bias = sd["roi_heads.box_predictor.cls_score.bias"]
    bias.zero_()
    bias[[1, 62, 44]] = torch.tensor([4.5, 4.0, 3.5])  # softmax ~ 0.34, 0.21, 0.12; others < 0.01
    root = tmp_path_factory.mktemp("maskrcnn")
    pt = root / "maskrcnn.pt"
    torch.save(sd, pt)
    st = save_checkpoint(root / "maskrcnn.safetensors", sd, meta={})
    return sd, pt, st


@pytest.fixture(scope="module")
def detector(weights):
    _, pt, _ = weights
    return MaskRCNNDetector(MaskRCNNConfig(weights_path=str(pt), score_threshold=0.1, **SMALL))


@pytest.fixture(scope="module")
def image():
    return np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)


def test_loads_pt_exactly(weights, detector):
    sd, _, _ = weights
    got = detector.model.state_dict()
    assert set(got) == set(sd)
    for k in ("backbone.body.conv1.weight", "roi_heads.box_predictor.cls_score.weight",
              "roi_heads.mask_predictor.mask_fcn_logits.weight"):
        assert torch.equal(got[k].cpu(), sd[k])


def test_loads_safetensors_exactly(weights):
    sd, _, st = weights
    det = MaskRCNNDetector(MaskRCNNConfig(weights_path=str(st), **SMALL))
    got = det.model.state_dict()
    assert all(torch.equal(got[k].cpu(), sd[k]) for k in sd)
    assert not det.model.training and det.device.type == "cpu"


def test_detect_output_conventions(detector, image, monkeypatch):
    H, W = image.shape[:2]
    raw = detector.raw(image)  # person (scored highest) is gone already: catalog labels only
    assert 0 < len(raw["labels"]) <= 8 and set(raw["labels"].tolist()) <= {62, 44}
    assert raw["masks"].shape == (len(raw["labels"]), H, W)
    found = detector.detect(image, max_objects=5)
    monkeypatch.setattr(detector, "raw", lambda rgb: raw)  # one forward pass less per call below
    top = detector.detect(image)
    assert len(top) == 1 and 1 <= len(found) <= 5
    assert top[0].score == found[0].score and top[0].bbox == found[0].bbox
    assert found[0].category == "chair" and found[0].score == pytest.approx(0.21, abs=0.01)
    scores = [i.score for i in found]
    assert scores == sorted(scores, reverse=True)
    for inst in found:
        assert isinstance(inst, Instance)
        assert inst.mask.shape == (H, W) and inst.mask.dtype == bool and inst.mask.any()
        x0, y0, x1, y1 = inst.bbox
        assert -0.5 <= x0 < x1 <= W - 0.5 and -0.5 <= y0 < y1 <= H - 0.5
        assert 0.0 <= inst.score <= 1.0
        assert inst.category in {"chair", "bottle"}
    (hinted,) = detector.detect(image, hint_bbox=found[0].bbox)
    assert hinted.bbox == found[0].bbox and hinted.category == "chair"
    with pytest.raises(CadposeError):
        detector.detect(image[..., 0])


def test_detect_post_processing(detector, monkeypatch):
    """Label filter, threshold, coordinate shift, sorting and hint selection on a fixed raw output."""
    H, W = 40, 60
    masks = np.zeros((4, H, W), np.float32)
    masks[0, 5:15, 5:20] = 0.9  # chair, 0.6
    masks[1, 20:35, 30:55] = 0.8  # person (not in the catalog), 0.95
    masks[2, 20:35, 30:55] = 0.7  # handbag -> bag, 0.8
    masks[3, 0:5, 0:5] = 0.9  # car below the threshold, 0.2
    raw = {"boxes": np.array([[5, 5, 20, 15], [30, 20, 55, 35], [30, 20, 55, 35], [0, 0, 5, 5]], np.float32),
           "labels": np.array([62, 1, 31, 3]), "scores": np.array([0.6, 0.95, 0.8, 0.2], np.float32),
           "masks": masks}
    monkeypatch.setattr(detector, "raw", lambda rgb: raw)
    monkeypatch.setattr(detector, "config", MaskRCNNConfig(weights_path="unused", score_threshold=0.5))
    rgb = np.zeros((H, W, 3), np.uint8)
    found = detector.detect(rgb, max_objects=5)
    assert [(i.category, i.score) for i in found] == [("bag", pytest.approx(0.8)), ("chair", pytest.approx(0.6))]
    assert found[0].bbox == (29.5, 19.5, 54.5, 34.5)  # torchvision [i, i + 1] -> pixel-edge [i - 0.5, i + 0.5]
    ys, xs = np.nonzero(found[1].mask)
    assert (xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5) == found[1].bbox
    assert len(detector.detect(rgb)) == 1
    # Hint: best IoU wins (chair, although the bag scores higher), mask and box clipped to the hint.
    hint = (4.5, 4.5, 14.5, 14.5)
    (inst,) = detector.detect(rgb, max_objects=5, hint_bbox=hint)
    assert inst.category == "chair" and inst.bbox == (4.5, 4.5, 14.5, 14.5)
    assert inst.mask[5:15, 5:15].all() and inst.mask.sum() == 100
    assert detector.detect(rgb, hint_bbox=(0.0, 36.0, 20.0, 39.5)) == []  # overlaps nothing kept


def test_label_map_matches_torchvision():
    cats = torchvision.models.detection.MaskRCNN_ResNet50_FPN_V2_Weights.DEFAULT.meta["categories"]
    assert len(cats) == 91
    assert set(COCO_TO_CATALOG.values()) == CATALOG
    assert set(COCO_INDEX) == set(COCO_TO_CATALOG)
    for name, idx in COCO_INDEX.items():
        assert cats[idx] == name
        assert LABEL_TO_CATALOG[idx] == COCO_TO_CATALOG[name]
    expected = {"bed": 65, "bottle": 44, "bench": 15, "car": 3, "chair": 62, "clock": 85, "motorcycle": 4,
                "dining table": 67, "handbag": 31, "backpack": 27, "suitcase": 33, "oven": 79}
    assert COCO_INDEX == expected


def test_wrong_state_dict_raises_value_error(tmp_path):
    path = tmp_path / "resnet18.pt"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    with pytest.raises(ValueError, match="resnet18.pt"):
        MaskRCNNDetector(MaskRCNNConfig(weights_path=str(path), **SMALL))


def test_missing_file_raises(tmp_path):
    with pytest.raises(FileNotFoundError):
        MaskRCNNDetector(MaskRCNNConfig(weights_path=str(tmp_path / "absent.safetensors"), **SMALL))
