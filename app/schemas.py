"""The one schema: SPEC's result/job models, used by API bodies, queue messages and the CLI.

Units: metres; pixels refer to the upright original image (SPEC conventions).
"""
from __future__ import annotations

import math
from enum import Enum
from typing import Literal

from pydantic import BaseModel, Field, field_validator, model_validator

Matrix4 = list[list[float]]


class Intrinsics(BaseModel):
    """Pinhole intrinsics in pixels of the upright original image (pixel (0,0) = centre of top-left)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int = 0
    height: int = 0

    @model_validator(mode="after")
    def _finite_positive(self) -> "Intrinsics":
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("intrinsics must be finite numbers")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError("fx and fy must be positive")
        if self.width < 0 or self.height < 0:
            raise ValueError("width and height must be non-negative")
        return self


IntrinsicsSource = Literal["client", "exif", "estimated"]


class Scorer(str, Enum):
    """Retrieval ranking: the paper's two scorers (PAPER.md Eqs. 16-24) and the project's own,
    `fused`: render-and-compare silhouette agreement after refinement, fused with the feature
    evidence by weights fitted on a tuning set (workers/stages/rerank.py)."""

    sm_at = "sm-at"
    sm_ni = "sm-ni"
    fused = "fused"


PAPER_SCORERS = (Scorer.sm_at, Scorer.sm_ni)


class EstimateOptions(BaseModel):
    """What a client may ask of one estimate (SPEC POST /v1/jobs form fields)."""

    intrinsics: Intrinsics | None = None
    category: str | None = None
    max_objects: int = Field(default=1, ge=1, le=10)
    bbox: list[float] | None = None
    scorer: Scorer = Scorer.fused

    @field_validator("bbox")
    @classmethod
    def _bbox(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return v
        if len(v) != 4 or not all(math.isfinite(x) for x in v) or v[2] <= v[0] or v[3] <= v[1]:
            raise ValueError("bbox must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0")
        return v


class ImageSize(BaseModel):
    width: int
    height: int


class Rotation(BaseModel):
    """Paper's viewpoint angles in degrees (docs/CONVENTIONS.md)."""

    azimuth: float
    elevation: float
    inplane: float


class Candidate(BaseModel):
    cad_id: str
    rank: int
    score: float
    inliers: int
    score_at: float | None = None
    name: str | None = None


class PoseAlternative(BaseModel):
    """Another hypothesis for the same object: another model, or the chosen model seen from
    another view (a front/back flip), each placed and refined like the answer."""

    cad_id: str
    name: str | None = None
    score: float = Field(description="fused score: probability that this is the object's model and pose")
    silhouette_iou: float
    pose: Matrix4
    rotation: Rotation


class DetectedObject(BaseModel):
    cad_id: str
    category: str
    name: str | None = None
    score: float
    confidence: float
    bbox: list[float]
    mask_rle: str
    mask_size: list[int] = Field(description="[height, width] of the mask (COCO RLE convention)")
    pose: Matrix4
    pose_opengl: Matrix4
    rotation: Rotation
    quaternion: list[float]
    candidates: list[Candidate]
    silhouette_iou: float | None = None
    symmetry_order: int = Field(1, description="rotational symmetry of the model about its up axis: 1 none, "
                                "n = n-fold, 0 = continuous; the pose given is the equivalent one that faces the "
                                "camera most")
    alternatives: list[PoseAlternative] = Field(default_factory=list, description="other hypotheses, best first")


class Result(BaseModel):
    image: ImageSize
    intrinsics: Intrinsics
    intrinsics_source: IntrinsicsSource
    objects: list[DetectedObject]
    timings_ms: dict[str, float]
    model_versions: dict[str, str]


class JobStatus(str, Enum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


class JobStage(str, Enum):
    detect = "detect"
    pose = "pose"
    retrieve = "retrieve"
    fit = "fit"
    done = "done"


class ErrorBody(BaseModel):
    code: str
    message: str


class CadModelStatus(str, Enum):
    pending = "pending"
    ready = "ready"
    failed = "failed"


class CadModelInfo(BaseModel):
    """A catalog entry (SPEC GET /v1/cad-models). Extents in metres, uploaded frame."""

    cad_id: str
    name: str
    category: str
    status: CadModelStatus
    file_type: str
    units: str
    scale: float
    up_axis: str
    front_axis: str
    extents: list[float]
    faces: int
    vertices: int
    source: str = ""
    license: str = ""
    created_at: str
    cached_bins: int = 0


class Job(BaseModel):
    """SPEC job object (GET /v1/jobs/{job_id}); also the record kept in Redis."""

    job_id: str
    status: JobStatus
    stage: JobStage | None = None
    created_at: str
    updated_at: str
    attempts: int = 0
    error: ErrorBody | None = None
    result: Result | None = None
    links: dict[str, str] = Field(default_factory=dict)


class JobList(BaseModel):
    data: list[Job]
    count: int
    next_after: str | None = None


class QueueMessage(BaseModel):
    """What the API puts on the stream for a worker (the image bytes live under image_key)."""

    job_id: str
    image_key: str
    options: EstimateOptions
