"""The fused scorer's ranking procedure (weights by hand; the placing is a recorded function)."""
import math

import numpy as np
import pytest

from workers.stages.rerank import feature_vector, logit, rerank
from workers.stages.retrieve import CandidateScore


def _cand(cad_id, sil, inliers, s_at):
    return CandidateScore(cad_id, "chair", cad_id, 0, 0.0, inliers, s_at, s_at * inliers, None, sil_iou=sil)


W = (4.0, 1.0, 0.5, 0.0, 0.5, 2.0, 0.0, 0.0, 0.0, 0.0)  # refined, sil, log inliers, s_at, identity, ncc, colour, lab, hog, hist


def test_logit_hand_value():
    from dataclasses import replace

    c = replace(_cand("a", 0.8, 9, 0.5), identity=-2.0)
    # unplaced: refined <- sil = 0.8: 4 * 0.8 + 0.8 + 0.5 * log(10) + 0.5 * -2 = 3 + 0.5 log 10
    assert logit(c, W, placed=False) == pytest.approx(3.0 + 0.5 * math.log(10))
    p = replace(c, refined_iou=0.9, ncc=0.5, lab=0.7, hog=0.6, hist=0.3)
    assert logit(p, W) == pytest.approx(3.6 + 0.8 + 0.5 * math.log(10) - 1.0 + 1.0)
    assert list(feature_vector(p)) == pytest.approx([0.9, 0.8, math.log(10), 0.5, -2.0, 0.5, 0.0, 0.7, 0.6, 0.3])
    # the identity cue is known before placing, the appearance is not
    assert list(feature_vector(p, placed=False))[4:] == [-2.0] + [0.0] * 5


def test_shares_and_calibration_hand_values():
    from workers.stages.rerank import calibrated, log_shares

    q = log_shares([1.0, 0.0])  # softmax (e / (e + 1), 1 / (e + 1))
    assert np.exp(q) == pytest.approx([math.e / (math.e + 1), 1 / (math.e + 1)])
    # sigmoid(a z + b log q + c) with a = 1, b = 2, c = -1, z = 1, q = 1/2: sigmoid(-2 log 2) = 1/5
    assert calibrated(1.0, math.log(0.5), (1.0, 2.0, -1.0, 0.0)) == pytest.approx(0.2)
    # with d = 1 / log 2 and two placed: + 1 -> sigmoid(1 - 2 log 2) = 1 / (1 + 4 / e)
    assert calibrated(1.0, math.log(0.5), (1.0, 2.0, -1.0, 1 / math.log(2)), 2) == pytest.approx(1 / (1 + 4 / math.e))


def test_rerank_places_the_top_candidates_and_lets_rendering_decide():
    from dataclasses import replace

    cands = [_cand("a", 0.80, 30, 0.9), _cand("b", 0.78, 20, 0.9), _cand("c", 0.40, 2, 0.5), _cand("d", 0.3, 0, 0.0)]
    refined = {"a": 0.70, "b": 0.93, "c": 0.99, "d": 0.99}
    calls = []

    def place(c):
        calls.append(c.cad_id)
        return replace(c, refined_iou=refined[c.cad_id], ncc=0.2)

    ranked = rerank(cands, place, W, top=2, calibration=(1.0, 1.0, -5.0, 0.0))
    assert calls == ["a", "b"]  # the two best by the cheap score, nothing else rendered
    assert [c.cad_id for c in ranked] == ["b", "a", "c", "d"]  # b's render wins; c, d stay below
    assert ranked[0].fused > ranked[1].fused >= ranked[2].fused >= ranked[3].fused
    assert ranked[2].refined_iou is None and 0 < ranked[0].fused < 1


def test_rerank_places_more_only_while_unsure():
    from dataclasses import replace

    cands = [_cand(k, 0.9 - 0.1 * j, 10, 0.5) for j, k in enumerate("abcde")]
    refined = {"a": 0.6, "b": 0.6, "c": 0.6, "d": 0.95, "e": 0.5}

    def run(below):
        calls = []

        def place(c):
            calls.append(c.cad_id)
            return replace(c, refined_iou=refined[c.cad_id])

        return rerank(cands, place, W, top=2, calibration=(1.0, 1.0, -5.0, 0.0), extend_top=4, extend_below=below), calls

    # two placed; a near tie between a and b (shares ~1/2) -> confidence sigmoid(z_a + log q - 5) < 0.99
    ranked, calls = run(0.99)
    assert calls == ["a", "b", "c", "d"] and ranked[0].cad_id == "d"  # d, found by the extension, wins
    assert ranked[4].cad_id == "e" and ranked[4].refined_iou is None  # beyond extend_top: not placed
    ranked, calls = run(0.0)  # never unsure enough: the two only
    assert calls == ["a", "b"] and ranked[0].cad_id == "a"
