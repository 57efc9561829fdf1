"""Place stage: a retrieved candidate put into the photo in full 6-DoF.

For one detected object, `Placer` fits a candidate's translation and focal length from its view
and the detected box (workers/stages/fit.py, Eq. 25), compares its colour render with the photo
in the refine crop (the fused scorer's render features), and refines the chosen one by
render-and-compare (workers/stages/refine.py), after choosing its start again by how its colour
render looks (`restart`). Poses of symmetric models are reported as the
equivalent that faces the camera most (cad_store/symmetry.py).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from cad_store.bins import view_angles
from cad_store.cache import RenderCache
from cad_store.frames import make_transform, rotation_between, view_rotation
from cad_store.render import Renderer
from cad_store.symmetry import Symmetry, canonical_equivalent, symmetric_geodesic_deg
from workers.config import PipelineConfig
from workers.stages.decode import DecodedImage
from workers.stages.fit import FitResult, fit_pose
from workers.stages.detect import Instance, mask_iou
from workers.stages.refine import Appearance, AppearanceScores, CropView, appearance_scores, crop_intrinsics, refine_pose
from workers.stages.rerank import APPEARANCE, FEATURES
from workers.stages.retrieve import CandidateScore

Placement = tuple[CandidateScore, FitResult]  # the candidate with its render features, and its pose


class Placer:
    """Places candidates of one object; built per object (the crop is shared by its candidates)."""

    def __init__(self, renderer: Renderer, cache: RenderCache, config: PipelineConfig, ensure_model,
                 img: DecodedImage, inst: Instance, K_known: np.ndarray | None):
        self.renderer, self.cache, self.config = renderer, cache, config
        self.ensure_model = ensure_model  # callable(cad_id): registers the mesh with the renderer
        self.img, self.K_known = img, K_known
        self.crop = CropView.of(img.rgb, inst.mask, inst.bbox, config.refine_size, config.refine_margin)
        self.bbox_orig = to_original(inst.bbox, img)
        # cad_id -> its last place()'s (start -> R_virtual, start -> fit, start -> (IoU, looks) of the flat render
        # place() already made, so restart() does not draw the placed start again)
        self._starts: dict[str, tuple[dict, dict, dict]] = {}

    def place(self, c: CandidateScore, starts: dict[str, np.ndarray] | None = None) -> Placement:
        """Fit candidate c to the box from its feature view and from each of `starts` (name ->
        R_virtual; config.place_starts says which are tried), keep the start whose silhouette fits
        the mask best (less config.place_network_weight per 30 deg from the "network" start),
        refine it coarsely (config.rerank_renders; 1 = not at all) and compare its colour render
        with the photo. Returns c with start / refined_iou / the appearance scores set, and
        the fit at that pose."""
        cfg, img = self.config, self.img
        model = self.cache.models[c.cad_id]
        a, e = view_angles(c.view)
        tried = {"feature": view_rotation(a, e, c.inplane)}  # first: it wins ties
        tried.update({k: R for k, R in (starts or {}).items() if k in cfg.place_starts})
        if "feature" not in cfg.place_starts and len(tried) > 1:
            del tried["feature"]
        fits = {k: fit_pose(model.hull, R, self.bbox_orig, (img.original_width, img.original_height), self.K_known, cfg)
                for k, R in tried.items()}
        name = next(iter(fits))
        if len(fits) > 1:  # a depth-only silhouette each decides the start
            render, _ = self._crop_renderer(c.cad_id, fits[name].K)
            Ks = [self._crop_K(f.K) for f in fits.values()]
            many = self._many(c.cad_id)
            if many is not None and all(np.array_equal(K, Ks[0]) for K in Ks):  # one K (a client's): one pass
                sils = many([f.T_cam_from_canon for f in fits.values()], Ks[0])
            else:  # each start's estimated focal length differs
                sils = [render(f.T_cam_from_canon, K) for f, K in zip(fits.values(), Ks)]
            score = {k: mask_iou(sil, self.crop.target) - network_cost(tried, k, model.symmetry, cfg.place_network_weight)
                     for k, sil in zip(fits, sils)}
            name = max(score, key=score.get)
        fit = fits[name]
        render, K_crop = self._crop_renderer(c.cad_id, fit.K)
        T = fit.T_cam_from_canon
        if cfg.refine and cfg.rerank_renders > 1:
            T = refine_pose(render, T, K_crop, self.crop.target, max_renders=cfg.rerank_renders,
                            rot_step_deg=cfg.refine_rot_step_deg, render_many=self._many(c.cad_id)).T_cam_from_canon
        iou, looks = self._looks(c.cad_id, T, K_crop)
        self._starts[c.cad_id] = (tried, fits, {name: (iou, looks)} if T is fit.T_cam_from_canon else {})
        return (replace(c, start=name, refined_iou=iou, **looks._asdict()),
                replace(fit, T_cam_from_canon=T))

    def _looks(self, cad_id: str, T: np.ndarray, K_crop: np.ndarray) -> tuple[float, AppearanceScores]:
        """The silhouette IoU and the appearance scores of cad_id's flat colour render at T: raw-GL
        colour with pyrender's shading (about 1/4 of pyrender's time), its silhouette from the same
        draw; the fused weights are fitted on exactly these renders."""
        S = self.config.refine_size
        rgb, sil = self.renderer.render_flat(cad_id, T, K_crop, S, S)
        return mask_iou(sil, self.crop.target), appearance_scores(self.crop.photo, Appearance.of(rgb), self.crop.target, sil)

    def start_scores(self, cad_id: str) -> dict[str, tuple[float, AppearanceScores]]:
        """Each start of cad_id's last place(): the silhouette IoU and appearance scores of its
        flat colour render (unrefined, as placed), {} when it had one start only."""
        tried, fits, known = self._starts.get(cad_id, ({}, {}, {}))
        if len(fits) < 2:
            return {}
        return {k: known[k] if k in known else self._looks(cad_id, f.T_cam_from_canon, self._crop_renderer(cad_id, f.K)[1])
                for k, f in fits.items()}

    def restart(self, placement: Placement) -> Placement:
        """The answer's start chosen again with its looks (config.answer_start_appearance > 0):
        each start scores the fused scorer's logit of its IoU and of its appearance (that many
        times the appearance weights), less config.answer_start_network_weight per 30 deg from
        the network's rotation. place() chose by the silhouette (and that distance) alone, which
        cannot tell an object's front from its back when their outlines agree; a colour render
        can. A new start's fit comes unrefined: polish refines it."""
        c, _ = placement
        cfg = self.config
        if cfg.answer_start_appearance <= 0:
            return placement
        scores = self.start_scores(c.cad_id)
        if not scores:
            return placement
        tried, fits, _ = self._starts[c.cad_id]
        sym = self.cache.models[c.cad_id].symmetry
        w = np.asarray(cfg.fused_weights, float)

        def z(k: str) -> float:
            iou, looks = scores[k]
            return w[0] * (iou - network_cost(tried, k, sym, cfg.answer_start_network_weight)) + \
                cfg.answer_start_appearance * float(w[len(FEATURES) - len(APPEARANCE):] @ np.asarray(looks, float))

        name = max(scores, key=z)
        if name == c.start:
            return placement
        iou, looks = scores[name]
        return replace(c, start=name, refined_iou=iou, **looks._asdict()), fits[name]

    def polish(self, placement: Placement) -> Placement:
        """The chosen placement refined further (config.refine_renders, finer first steps)."""
        c, fit = placement
        cfg = self.config
        if not cfg.refine:
            return placement
        render, K_crop = self._crop_renderer(c.cad_id, fit.K)
        r = refine_pose(render, fit.T_cam_from_canon, K_crop, self.crop.target, max_renders=cfg.refine_renders,
                        rot_step_deg=cfg.refine_rot_step_deg / 2, render_many=self._many(c.cad_id))
        return replace(c, refined_iou=r.iou), replace(fit, T_cam_from_canon=r.T_cam_from_canon)

    def _crop_renderer(self, cad_id: str, K: np.ndarray):
        """(render(T, K_crop) -> silhouette in the crop, K_crop) for original-image intrinsics K."""
        self.ensure_model(cad_id)
        S = self.config.refine_size

        def render(T_, K_):
            return self.renderer.render(cad_id, T_, K_, S, S, color=False)[1] > 0

        return render, self._crop_K(K)

    def _many(self, cad_id: str):
        """render_many for refine_pose: a step's poses drawn in one pass (depth_gl.silhouettes);
        None (one render each) when config.tiled_silhouettes is off."""
        S = self.config.refine_size
        if not self.config.tiled_silhouettes:
            return None
        return lambda Ts, K_crop: self.renderer.silhouettes(cad_id, Ts, K_crop, S, S)

    def _crop_K(self, K: np.ndarray) -> np.ndarray:
        """The refine crop's intrinsics for original-image intrinsics K."""
        return crop_intrinsics(K, self.crop.C @ work_from_original(self.img))


def network_cost(tried: dict[str, np.ndarray], start: str, sym: Symmetry, weight: float) -> float:
    """A start's cost in IoU for disagreeing with the rotation network: weight per 30 deg between
    its rotation and the "network" start's, up to the model's symmetry (0 without that start)."""
    if not weight or "network" not in tried:
        return 0.0
    return weight * symmetric_geodesic_deg(tried[start], tried["network"], sym) / 30.0


def facing(T: np.ndarray, sym: Symmetry) -> np.ndarray:
    """Of the poses a symmetric model cannot tell apart, the one that faces the camera most."""
    return T if not sym.is_symmetric else make_transform(canonical_equivalent(T[:3, :3], sym), T[:3, 3])


def virtual_rotation(T_cam_from_canon: np.ndarray) -> np.ndarray:
    """The rotation seen by a virtual camera looking straight at the object's origin (the paper's
    (a, e, i) describe it): R_cam = R_ray @ R_virtual (workers/stages/fit.py)."""
    t = T_cam_from_canon[:3, 3]
    return rotation_between(np.array([0.0, 0.0, 1.0]), t / np.linalg.norm(t)).T @ T_cam_from_canon[:3, :3]


def work_from_original(img: DecodedImage) -> np.ndarray:
    """(3, 3) pixel map from the original upright image to the work image (pixel centres)."""
    sx, sy = img.scale_x, img.scale_y  # x' = (x + 0.5) s - 0.5
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])


def to_original(bbox, img: DecodedImage) -> tuple[float, float, float, float]:
    """A work-image box in original-image pixels."""
    x0, y0, x1, y1 = bbox
    sx, sy = img.scale_x, img.scale_y
    return ((x0 + 0.5) / sx - 0.5, (y0 + 0.5) / sy - 0.5, (x1 + 0.5) / sx - 0.5, (y1 + 0.5) / sy - 0.5)
