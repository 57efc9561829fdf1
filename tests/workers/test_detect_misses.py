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
