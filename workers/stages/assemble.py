"""Assemble stage: stage outputs -> SPEC's DetectedObject (poses in the uploaded model frame).

mask_rle is COCO's compressed RLE string (column-major runs, starting with background), so
clients decode it with pycocotools: mask.decode({"size": mask_size, "counts": mask_rle}).
"""
from __future__ import annotations

import numpy as np

from app.schemas import Candidate, DetectedObject, PoseAlternative, Rotation, Scorer
from cad_store.frames import matrix_to_quaternion, opencv_to_opengl
from workers.stages.retrieve import CandidateScore


def rle_counts(mask: np.ndarray) -> list[int]:
    """(H, W) bool -> COCO run lengths over the column-major flattening, first run = zeros."""
    flat = np.asarray(mask, dtype=bool).flatten(order="F")
    if flat.size == 0:
        return [0]
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    return ([0] + runs) if flat[0] else runs


def rle_string(counts: list[int]) -> str:
    """COCO's LEB128-like ASCII encoding of run lengths (pycocotools rleToString)."""
    out = []
    for i, x in enumerate(counts):
        if i > 2:
            x -= counts[i - 2]
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


def encode_mask(mask: np.ndarray) -> str:
    return rle_string(rle_counts(mask))


def round_matrix(T: np.ndarray, digits: int = 6) -> list[list[float]]:
    return [[round(float(x), digits) for x in row] for row in np.asarray(T)]


def assemble_object(
    best: CandidateScore,
    ranked: list[CandidateScore],
    scorer: Scorer,
    T_cam_from_canon: np.ndarray,
    T_canon_from_model: np.ndarray,
    viewpoint: tuple[float, float, float],
    bbox: tuple[float, float, float, float],
    mask: np.ndarray,
    score: float,
    confidence: float,
    silhouette_iou: float | None,
    max_candidates: int = 10,
    alternatives: list[PoseAlternative] = (),
    symmetry_order: int = 1,
) -> DetectedObject:
    """bbox in original pixels; mask (H, W) bool at original resolution."""
    T = T_cam_from_canon @ T_canon_from_model
    a, e, i = viewpoint
    return DetectedObject(
        cad_id=best.cad_id,
        category=best.category,
        name=best.name,
        score=round(float(score), 4),
        confidence=round(float(confidence), 4),
        bbox=[round(float(x), 2) for x in bbox],
        mask_rle=encode_mask(mask),
        mask_size=[int(mask.shape[0]), int(mask.shape[1])],
        pose=round_matrix(T),
        pose_opengl=round_matrix(opencv_to_opengl(T)),
        rotation=Rotation(azimuth=round(a, 3), elevation=round(e, 3), inplane=round(i, 3)),
        quaternion=[round(float(q), 6) for q in matrix_to_quaternion(T[:3, :3])],
        candidates=[
            Candidate(cad_id=c.cad_id, rank=k + 1, score=round(c.score(scorer), 4), inliers=c.inliers,
                      score_at=round(c.rank_at, 4), name=c.name)
            for k, c in enumerate(ranked[:max_candidates])
        ],
        silhouette_iou=None if silhouette_iou is None else round(float(silhouette_iou), 4),
        symmetry_order=symmetry_order,
        alternatives=list(alternatives),
    )
