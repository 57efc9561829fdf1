"""The fused scorer's fitting (bench fit-scorer) and the config overrides of the ablations."""
import numpy as np
import pytest

from workers.bench.fit_scorer import choose, fit, fit_conditional_logit, fit_logistic, top1
from workers.config import parse_overrides


def test_fit_logistic_recovers_known_weights():
    rng = np.random.default_rng(0)
    X = np.hstack([np.ones((4000, 1)), rng.normal(size=(4000, 2))])
    w_true = np.array([-1.0, 2.0, -0.5])
    y = (rng.random(4000) < 1 / (1 + np.exp(-X @ w_true))).astype(float)
    w = fit_logistic(X, y, l2=0.0)
    np.testing.assert_allclose(w, w_true, atol=0.15)


def test_conditional_logit_recovers_known_weights():
    # groups of 6 candidates; the true one drawn from softmax(X w_true): the fit finds w_true
    rng = np.random.default_rng(1)
    w_true = np.array([2.0, -1.0, 0.5])
    groups = []
    for _ in range(3000):
        X = rng.normal(size=(6, 3))
        p = np.exp(X @ w_true)
        y = np.zeros(6)
        y[rng.choice(6, p=p / p.sum())] = 1.0
        groups.append((X, y))
    groups.append((rng.normal(size=(4, 3)), np.zeros(4)))  # no true candidate: skipped
    np.testing.assert_allclose(fit_conditional_logit(groups, l2=0.0), w_true, atol=0.12)


def test_conditional_logit_hand_value_one_step():
    # two candidates, one feature, true = the first: from w = 0, p = (1/2, 1/2), gradient
    # m - x_true = (0.5 * 1 + 0.5 * -1) - 1 = -1, Hessian E[x^2] - m^2 = 1; one Newton step: w = 1
    X, y = np.array([[1.0], [-1.0]]), np.array([1.0, 0.0])
    assert fit_conditional_logit([(X, y)], l2=0.0, iters=1)[0] == pytest.approx(1.0)


def test_conditional_logit_on_separable_groups_stops_at_the_penalised_optimum():
    # the true row always ahead by 2 on the one feature: only the L2 term bounds w. The optimum
    # solves l2 w = 2 (1 - sigmoid(2 w)) (derivative of -log sigmoid(2 w) + l2 w^2 / 2)
    X, y = np.array([[1.0], [-1.0]]), np.array([1.0, 0.0])
    l2 = 0.01
    lo, hi = 0.0, 100.0
    for _ in range(200):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if l2 * mid < 2 / (1 + np.exp(2 * mid)) else (lo, mid)
    w = fit_conditional_logit([(X, y)] * 5, l2=l2 * 5)  # five groups, penalty scaled alike
    assert w[0] == pytest.approx(lo, rel=1e-4) and np.isfinite(w).all()


def _cand(cad_id, sil_iou, refined_iou):
    return {"cad_id": cad_id, "inliers": 0, "s_at": 0.0, "rank_at": 0.0, "sil_iou": sil_iou, "identity": 0.0,
            "refined_iou": refined_iou, "ncc": 0.0, "colour": 0.0, "lab": 0.0, "hog": 0.0, "hist": 0.0}


def test_choose_places_only_the_top_by_the_cheap_logit():
    # the refined IoU decides; before placing, the silhouette IoU stands in for it
    w = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    im = {"truth": "b", "candidates": [_cand("a", 0.9, 0.5), _cand("b", 0.8, 0.95), _cand("c", 0.1, 0.99)]}
    assert choose(im, w, top=1)[0].cad_id == "a"  # only a placed
    c, z, q, n = choose(im, w, top=2)
    assert c.cad_id == "b" and z == pytest.approx(0.95) and n == 2  # c would win but is never placed
    assert q == pytest.approx(0.95 - np.log(np.exp(0.95) + np.exp(0.5)))  # its share among a, b
    assert choose(im, w, top=3)[0].cad_id == "c"
    assert top1([im], w, 2) == 1.0 and top1([im], w, 3) == 0.0


def test_fit_picks_the_feature_that_separates_and_calibrates():
    # the true model always has the higher colour score, the IoUs are noise: the fit weights colour
    rng = np.random.default_rng(2)
    images = []
    for k in range(60):
        cands = [dict(_cand(f"m{j}", *rng.uniform(0.5, 0.9, 2)), colour=float(rng.uniform(0, 0.5))) for j in range(4)]
        cands[k % 4]["colour"] = 0.9 if k % 6 else 0.05  # every sixth image: the evidence misleads
        images.append({"truth": f"m{k % 4}", "candidates": cands})
    w, cal = fit(images, top=4)
    assert np.argmax(np.abs(w)) == 6 and w[6] > 0  # FEATURES[6] = colour
    assert top1(images, w, 4) == pytest.approx(50 / 60) and len(cal) == 4
    # calibrated: the mean confidence of the answers is about the share of them that is right
    conf = [choose(im, w, 4, cal)[0].fused for im in images]
    assert np.mean(conf) == pytest.approx(50 / 60, abs=0.05)


def test_rows_of_an_older_scorer_are_refused():
    stale = _cand("a", 0.9, 0.5)
    del stale["hog"]
    with pytest.raises(ValueError, match="hog"):
        top1([{"truth": "a", "candidates": [stale]}], np.ones(9), 1)


def test_parse_overrides_types_and_errors():
    o = parse_overrides(["refine=false", "rerank_top=2", "neighbour_radius=0", "fused_weights=[1, 2, 3, 4, 5, 6, 7]"])
    assert o == {"refine": False, "rerank_top": 2, "neighbour_radius": 0, "fused_weights": (1, 2, 3, 4, 5, 6, 7)}
    assert isinstance(parse_overrides(["ransac_threshold_frac=1"])["ransac_threshold_frac"], float)
    with pytest.raises(ValueError, match="no PipelineConfig field"):
        parse_overrides(["nonsense=1"])
