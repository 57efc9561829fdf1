"""Kinds of detector misses, from hand-placed boxes."""
from __future__ import annotations

from workers.bench.detect_misses import KINDS, count_misses, miss_kind

CAR = {"bbox": [0, 0, 100, 100], "category": "car"}
BAG = {"bbox": [90, 0, 190, 100], "category": "bag"}
CAR2 = {"bbox": [90, 0, 190, 100], "category": "car"}


def test_nothing_near_the_object_is_not_proposed():
    assert miss_kind([], [CAR], 0) == "not proposed"
    assert miss_kind([[300, 300, 400, 400]], [CAR], 0) == "not proposed"


def test_one_box_over_two_objects_is_a_merge_and_names_the_neighbours_category():
    both = [[-10, 0, 195, 100]]  # IoU 10000 / 20500 = 0.49
    assert miss_kind(both, [CAR, BAG], 0) == "merged with a neighbour (other category)"
    assert miss_kind(both, [CAR, CAR2], 0) == "merged with a neighbour (same category)"
    # the same box with no second true object: it holds background or an occluder
    assert miss_kind(both, [CAR], 0) == "too large"


def test_a_box_inside_the_object_is_a_part_and_an_offset_one_is_shifted():
    assert miss_kind([[0, 0, 100, 40]], [CAR], 0) == "part of it"  # 40 % of the object, all inside it
    assert miss_kind([[50, 50, 150, 150]], [CAR], 0) == "shifted"  # IoU 2500 / 17500 = 0.14
    # the most overlapping prediction decides
    assert miss_kind([[50, 50, 150, 150], [0, 0, 100, 45]], [CAR], 0) == "part of it"


def test_counts_keep_every_kind_in_order():
    c = count_misses(["shifted", "not proposed", "shifted"])
    assert list(c) == list(KINDS) and c["shifted"] == 2 and c["not proposed"] == 1 and c["too large"] == 0


def test_recall_splits_count_found_objects_by_visible_share_and_box_size():
    from workers.bench.detect_misses import recall_splits

    area = 1000.0 * 1000.0  # a 1000 x 1000 photo
    small = {"bbox": [0, 0, 50, 50], "visible_fraction": 0.2}  # 0.25 % of the photo
    mid = {"bbox": [0, 0, 150, 100], "visible_fraction": 0.6}  # 1.5 %
    large = {"bbox": [0, 0, 300, 300], "visible_fraction": 0.95}  # 9 %
    edge = {"bbox": [0, 0, 100, 300], "visible_fraction": 0.7}  # 3 % and 0.7: the upper bins (lower edges are in)
    out = recall_splits([(small, area, False), (mid, area, True), (large, area, True), (edge, area, False)])
    assert out["recall_by_size"] == {"0-1 %": "0/1", "1-3 %": "1/1", "3-8 %": "0/1", ">= 8 %": "1/1"}
    assert out["recall_by_visible"] == {"0-0.3": "0/1", "0.3-0.5": "0/0", "0.5-0.7": "1/1", ">= 0.7": "1/2"}
    # records without a visible share (older sets) get the size split alone
    assert set(recall_splits([({"bbox": [0, 0, 10, 10]}, area, True)])) == {"recall_by_size"}
