"""The fused scorer's fitting (bench fit-scorer) and the config overrides of the ablations."""
import numpy as np
import pytest

from workers.bench.fit_scorer import choose, fit_logistic, top1
from workers.config import parse_overrides


def test_fit_logistic_recovers_known_weights():
    rng = np.random.default_rng(0)
    X = np.hstack([np.ones((4000, 1)), rng.normal(size=(4000, 2))])
    w_true = np.array([-1.0, 2.0, -0.5])
    y = (rng.random(4000) < 1 / (1 + np.exp(-X @ w_true))).astype(float)
    w = fit_logistic(X, y, l2=0.0)
    np.testing.assert_allclose(w, w_true, atol=0.15)


def _cand(cad_id, sil_iou, refined_iou):
    return {"cad_id": cad_id, "inliers": 0, "s_at": 0.0, "rank_at": 0.0, "sil_iou": sil_iou,
            "refined_iou": refined_iou, "ncc": 0.0, "colour": 0.0}


def test_choose_places_only_the_top_by_the_cheap_logit():
    # the refined IoU decides; before placing, the silhouette IoU stands in for it
    w = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    im = {"truth": "b", "candidates": [_cand("a", 0.9, 0.5), _cand("b", 0.8, 0.95), _cand("c", 0.1, 0.99)]}
    assert choose(im, w, top=1)[0].cad_id == "a"  # only a placed
    c, z = choose(im, w, top=2)
    assert c.cad_id == "b" and z == pytest.approx(0.95)  # c would win but is never placed
    assert choose(im, w, top=3)[0].cad_id == "c"
    assert top1([im], w, 2) == 1.0 and top1([im], w, 3) == 0.0


def test_parse_overrides_types_and_errors():
    o = parse_overrides(["refine=false", "rerank_top=2", "neighbour_radius=0", "fused_weights=[1, 2, 3, 4, 5, 6, 7]"])
    assert o == {"refine": False, "rerank_top": 2, "neighbour_radius": 0, "fused_weights": (1, 2, 3, 4, 5, 6, 7)}
    assert isinstance(parse_overrides(["ransac_threshold_frac=1"])["ransac_threshold_frac"], float)
    with pytest.raises(ValueError, match="no PipelineConfig field"):
        parse_overrides(["nonsense=1"])
