"""Every threshold of the pipeline, in one versioned object (reported in model_versions)."""
from __future__ import annotations

from dataclasses import asdict, dataclass
import hashlib
import json


@dataclass(frozen=True)
class PipelineConfig:
    # detect
    detect_candidates: int = 3  # proposals verified against the catalog's silhouettes (no client bbox)
    contest_extra: int = 2  # asked for one object: verified proposals beyond it also retrieved and fitted; the best score wins (1 / 2 measured)
    contest_extra_several: int = 1  # ... asked for several (0 / 1 / 2 measured: the same answers on the multi set)
    contest_ratio: float = 0.7  # ... those whose verification score is at least this share of the first's
    detector_category_min: float = 0.2  # search a category the detector gives at least this probability
    fragment_gap: float = 0.01  # >= 0: touching proposals (within this x the long side) also verified united (< 0: off) ...
    fragment_margin: float = 0.0  # ... asked for several objects, kept where its silhouette IoU beats both parts' by this
    duplicate_overlap: float = 0.8  # an answer sharing more than this share of its (or the other's) pixels with a better one is dropped
    fallback_detector: bool = False  # when no detection is verified, try the classical detector's proposals
    # pose (rotation search over cached silhouettes)
    coarse_inplane_step: float = 15.0  # degrees; query silhouettes rotated over the full circle
    inplane_range: float = 180.0  # search |inplane| <= this (photos are mostly upright; 180 = all)
    fine_inplane_step: float = 2.5  # refinement around each top hypothesis
    refine_top: int = 12  # (model, view) pairs refined in in-plane
    min_silhouette_iou: float = 0.45  # below: not a catalog object -> objects: []
    category_margin: float = 0.04  # other categories within this IoU of the best are also retrieved
    max_categories: int = 2  # ... at most this many (local features then decide between them)
    own_views: int = 2  # per model: its best silhouette views, checked by features to pick the category
    feature_category: bool = False  # category = best SM-AT over every model at its own views (measured: no gain yet)
    # rotation network prior (workers/stages/pose_net.py)
    pose_net: bool = True  # run the rotation network when its weights are present (category + view prior)
    pose_prior: bool = True  # ... and search only its top bins when it is confident
    pose_net_mirror: bool = True  # average the network over the crop and its mirror image (posenet.mirror_average; measured with v7)
    prior_top_bins: int = 4  # (azimuth, elevation) bins taken from the network ...
    prior_radius: int = 1  # ... each with its neighbours within this many bins
    prior_min_mass: float = 0.2  # top bins holding less probability than this: full search (0.5 / 0.2 / 0.0 measured)
    prior_inplane_range: float = 30.0  # degrees around the network's in-plane angle
    identity: bool = True  # the identity cue: log p(model | crop) from the network's embedding (workers/stages/identify.py)
    category_fusion: str = "product"  # detector | pose | product: whose category belief the search uses (measured)
    identity_category_min: float = 0.9  # the identity cue's category (its models' summed probability) at least this
    # likely is also searched, beside the detector's; > 1: never (0.9 measured: +10 of 759 photos, docs/BENCHMARKS.md)
    # retrieve (SM-AT / SM-NI)
    hypotheses: int = 3  # distinct chosen views whose neighbours are searched
    neighbour_radius: int = 1
    ratio_test: float = 0.85
    ransac_threshold_frac: float = 0.033  # of the crop side: 20 px at DELF's ~600 px
    ransac_iters: int = 500
    ransac_refine_iters: int = 10  # Levenberg-Marquardt steps on RANSAC's inliers (OpenCV's default; 0 measured)
    min_inliers: int = 4
    # fused scorer (workers/stages/rerank.py): conditional-logit weights of (refined IoU, silhouette
    # IoU, log(1 + inliers), s_AT, identity, ncc, colour, lab, hog, hist), fitted by `cadpose bench
    # fit-scorer` on the tuning sets (seeds 1 and 2), on the detector's default masks (MaskNet v2's
    # and GrabCut's united, outlines snapped to the photo's edges); a refit on MaskNet v3's masks
    # scored worse end to end, so these stay (docs/BENCHMARKS.md, "MaskNet v3 on several-object scenes")
    fused_weights: tuple[float, ...] = (4.663, 0.666, 0.889, 2.974, 0.276, 0.891, 5.495, 8.642, 3.414, 2.073)
    confidence_calibration: tuple[float, ...] = (0.228, 3.511, -1.032, -0.555)  # sigmoid(a z + b log share + c + d log n_placed)
    rerank_top: int = 4  # candidates placed and compared by rendering (measured 1-5 and all)
    rerank_extend_below: float = 0.8  # best placed one's confidence below this: place more ...
    rerank_extend_top: int = 10  # ... up to this many in all (measured: docs/BENCHMARKS.md)
    max_alternatives: int = 3  # pose hypotheses returned besides the answer
    # fit
    f_grid: tuple[float, float, float] = (50.0, 1480.0, 20.0)  # paper: f in {50, 70, ..., 1480} (crop px)
    tz_grid: tuple[float, float, float] = (0.05, 1.95, 0.05)  # paper: unit-size model
    fit_crop_px: int = 600  # the paper's image size, in which the f grid is expressed
    f_prior_fov_deg: float = 60.0  # tie-break among equal-IoU (f, tz): closest to this FOV
    f_tie_iou: float = 0.02  # IoU within this of the best counts as a tie
    fov_range_deg: tuple[float, float] = (25.0, 110.0)  # plausible camera FOV (long side) for estimated f
    depth_steps: int = 241  # known-K depth search resolution
    # refine (render-and-compare of the 6-DoF pose against the mask, workers/stages/refine.py)
    refine: bool = True
    refine_size: int = 112  # crop side (px) of the depth-only renders
    refine_margin: float = 0.25  # crop = box side * (1 + 2 margin)
    rerank_renders: int = 1  # render budget of each candidate's refinement (1 = placed, not refined; 1 and 40 measured)
    refine_renders: int = 70  # ... of the chosen one's final refinement (30 / 40 / 50 / 70 measured, docs/BENCHMARKS.md)
    refine_rot_step_deg: float = 6.0  # first rotation step (final refinement: half); halves down to 0.75
    tiled_silhouettes: bool = True  # a search step's silhouettes drawn side by side, read back once (measured faster)
    # rotations each candidate is placed from (its feature view, its model's best silhouette view,
    # the rotation network's continuous angles); the start whose silhouette fits best is kept
    place_starts: tuple[str, ...] = ("feature", "silhouette", "network")
    # ... scored by IoU minus this per 30 deg away from the network's rotation (0.05 chosen with PoseNet v4; with v7,
    # 0.2: rotation within 30 deg +1.7 points on the yardstick, +2.3 / +3.9 on the multi-object sets, docs/BENCHMARKS.md)
    place_network_weight: float = 0.2
    # the answer's start chosen again by IoU and looks (Placer.restart) when one object is asked for: this many
    # times the fused scorer's appearance weights (0 = off), less this per 30 deg from the network (docs/BENCHMARKS.md)
    answer_start_appearance: float = 2.0
    answer_start_network_weight: float = 0.1

    def version(self) -> str:
        blob = json.dumps(asdict(self), sort_keys=True)
        return "pc-" + hashlib.sha256(blob.encode()).hexdigest()[:10]


def parse_overrides(pairs: list[str], of=None) -> dict:
    """["refine=false", "rerank_top=2", "fused_weights=[...]"] -> typed overrides of the dataclass
    `of` (default PipelineConfig; benchmark ablations, training scene parameters); values are
    JSON, unknown fields are an error."""
    of = of or PipelineConfig
    fields = asdict(of())
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key not in fields:
            raise ValueError(f"no {of.__name__} field '{key}'")
        v = json.loads(value) if value not in ("true", "false") else value == "true"
        out[key] = tuple(v) if isinstance(fields[key], tuple) else type(fields[key])(v)
    return out


DEFAULT_CONFIG = PipelineConfig()
