"""Touching proposals united (workers/stages/fragments.py) and distinct answers (pipeline.distinct)."""
from types import SimpleNamespace

import numpy as np

from workers.pipeline import distinct
from workers.stages.detect import Instance
from workers.stages.fragments import touching, touching_pairs, united


def _rect(x0, y0, x1, y1, shape=(100, 200)):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def _inst(mask, score, probs):
    ys, xs = np.nonzero(mask)
    return Instance((xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5), mask, score,
                    max(probs, key=probs.get), probs)


def test_touching_counts_pixels_within_the_gap_only():
    a = _rect(10, 10, 30, 40)  # columns 10..29
    assert touching(a, _rect(30, 10, 50, 40), 0)  # shares a border: neighbours at gap 0
    assert not touching(a, _rect(33, 10, 50, 40), 2)  # columns 30-32 lie between 29 and 33
    assert touching(a, _rect(33, 10, 50, 40), 3)
    # boxes overlap but the pixels do not: an L-shaped mask and a block in its corner
    ell = _rect(0, 0, 60, 10) | _rect(0, 0, 10, 60)
    assert not touching(ell, _rect(40, 40, 60, 60), 5)
    assert not touching(a, np.zeros_like(a), 10)


def test_united_keeps_the_stronger_score_and_averages_categories_by_area():
    seat = _inst(_rect(10, 50, 50, 60), 0.9, {"chair": 0.2, "table": 0.8})  # 400 px
    back = _inst(_rect(10, 10, 20, 50), 0.6, {"chair": 1.0, "table": 0.0})  # 400 px
    u = united(seat, back)
    assert u.score == 0.9
    assert np.count_nonzero(u.mask) == 800
    assert u.bbox == (9.5, 9.5, 49.5, 59.5)
    assert u.category_probs == {"chair": 0.6, "table": 0.4} and u.category == "chair"


def test_touching_pairs_are_neighbours_among_the_first():
    a = _inst(_rect(10, 10, 30, 40), 0.9, {"chair": 1.0})
    b = _inst(_rect(30, 10, 50, 40), 0.8, {"chair": 1.0})
    c = _inst(_rect(150, 10, 190, 40), 0.7, {"chair": 1.0})  # far from both
    d = _inst(_rect(50, 10, 60, 40), 0.6, {"chair": 1.0})  # touches b, but is fourth
    assert touching_pairs([a, b, c, d], gap_frac=0.01, first=3) == [(0, 1)]
    assert touching_pairs([a, b, c, d], gap_frac=0.01, first=4) == [(0, 1), (1, 3)]
    assert touching_pairs([a, b], gap_frac=-1) == []  # off


def test_distinct_drops_an_answer_mostly_inside_a_better_one():
    def obj(mask):
        return SimpleNamespace(instance=SimpleNamespace(mask=mask))

    whole, part, other = obj(_rect(10, 10, 50, 60)), obj(_rect(10, 10, 30, 60)), obj(_rect(40, 10, 90, 60))
    # part lies inside whole; other shares 10 of its 50 columns with whole (20 %)
    assert distinct([whole, part, other]) == [whole, other]
    assert distinct([part, whole]) == [part]  # the better scored one answers, whichever it is
    assert distinct([whole, other], overlap=0.15) == [whole]
