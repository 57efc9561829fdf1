"""photo bytes -> Result: decode -> detect -> pose -> retrieve -> rerank / place (fit, refine) -> assemble.

`Pipeline.estimate` is the one entry the CLI, the worker process and the benchmark call. A
Pipeline loads the catalog and the render cache once; keep one per process.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from app.errors import CadposeError, ErrorCode
from app.schemas import EstimateOptions, ImageSize, Intrinsics, JobStage, PoseAlternative, Result, Rotation, Scorer
from app.settings import Settings, get_settings
from cad_store.cache import ModelViews, RenderCache
from cad_store.catalog import Catalog
from cad_store.frames import rotation_to_angles, view_rotation
from cad_store.render import get_renderer
from workers.config import DEFAULT_CONFIG, PipelineConfig
from workers.stages.assemble import assemble_object, round_matrix
from workers.stages.decode import DecodedImage, decode_image
from workers.stages.detect import Detector, Instance, make_detector, mask_iou
from workers.stages.fit import FitResult
from workers.stages.fragments import touching_pairs, united
from workers.stages.place import Placement, Placer, facing, to_original, virtual_rotation
from workers.stages.pose import RotationHypothesis, estimate_rotation
from workers.stages.rerank import APPEARANCE, logit, probability, rerank
from workers.stages.retrieve import CandidateScore, category_evidence, make_query, retrieve

MODEL_VERSIONS = {"pose": "silhouette-search-1"}


@dataclass
class ObjectEstimate:
    """Everything one object's stages produced (the benchmark reads more than the Result)."""

    instance: Instance
    hypotheses: list[RotationHypothesis]
    ranked: list[CandidateScore]  # under the requested scorer
    rankings: dict  # Scorer -> ranked list (the benchmark compares SM-AT and SM-NI)
    best: CandidateScore
    model: ModelViews
    R_virtual: np.ndarray
    fit: FitResult
    silhouette_iou: float
    confidence: float  # calibrated probability that the model is right
    alternatives: list = field(default_factory=list)  # (CandidateScore, FitResult) placed, best first


@dataclass
class Estimate:
    result: Result
    objects: list[ObjectEstimate] = field(default_factory=list)
    image: DecodedImage | None = None  # the decoded photo (overlays reuse it)


class Pipeline:
    def __init__(
        self,
        settings: Settings | None = None,
        config: PipelineConfig = DEFAULT_CONFIG,
        catalog: Catalog | None = None,
        cache: RenderCache | None = None,
        detector: Detector | None = None,
    ):
        self.settings = settings or get_settings()
        # networks first: torchvision must be imported before the renderer's EGL context exists
        self.detector = detector or make_detector(self.settings)
        self.config = config
        self.pose_net = self._load_pose_net()
        self.catalog = catalog or Catalog.from_settings(self.settings)
        self.cache = cache or RenderCache(self.settings.cache_dir)
        self._renderer = get_renderer()
        self.rank_all_scorers = False  # the benchmark ranks by every scorer, whichever is requested
        self._catalog_watch = self.catalog.watcher()
        self.identity = None
        self._fallback = None  # config.fallback_detector's, made when first needed
        if self.pose_net is not None and config.identity:
            from workers.stages.identify import IdentityStage

            self.identity = IdentityStage(self.settings.cache_dir, self.pose_net, self.ensure_render_model)
        self.reload()

    def reload(self) -> int:
        """Onboard uploaded models, load those that became ready, drop removed ones.
        Returns how many models changed. Costs ~10 us when nobody changed the catalog (the worker
        calls it before every job), ~1.5 ms of listing otherwise."""
        from app.schemas import CadModelStatus
        from workers.onboard import onboard_pending

        if not self._catalog_watch.changed():
            return 0
        onboard_pending(self.catalog, self.cache)
        ready = self.catalog.list(status=CadModelStatus.ready)
        gone = set(self.cache.models) - {m.cad_id for m in ready}
        for cad_id in gone:
            self.cache.unload(cad_id)
            self._renderer.drop_model(cad_id)
        n = self.cache.load(ready) + len(gone)
        if self.settings.preload_meshes:  # a job never waits on a first-use mesh load
            for cad_id in self.cache.models:
                self.ensure_render_model(cad_id)
        if self.identity is not None:
            self.identity.refresh(self.cache.models)
        return n

    def _load_pose_net(self):
        """The rotation network when its weights exist (CADPOSE_POSE_WEIGHTS or the shipped file)."""
        from workers.stages.pose_net import PoseNetStage, default_weights

        if not self.config.pose_net:
            return None
        path = self.settings.pose_weights or default_weights()
        if not Path(path).is_file():
            if self.settings.pose_weights:
                raise FileNotFoundError(f"CADPOSE_POSE_WEIGHTS: no file at {path}")
            return None
        return PoseNetStage(path, device=self.settings.device, runtime=self.settings.net_runtime)

    def model_versions(self) -> dict[str, str]:
        pose = MODEL_VERSIONS["pose"]
        if self.pose_net:  # the network names the category; with pose_prior it also narrows the search
            pose += ("+prior-" if self.config.pose_prior else "+category-") + self.pose_net.version
        versions = {**MODEL_VERSIONS, "pose": pose, "detector": self.detector.version,
                    "render_cache": self.cache.params.key(), "pipeline": self.config.version()}
        if self.identity is not None:
            versions["identity"] = self.identity.version
        return versions

    def ensure_render_model(self, cad_id: str) -> None:
        """Register the model's mesh with this process's renderer (once)."""
        if not self._renderer.has_model(cad_id):
            prepared = self.catalog.load_prepared(self.catalog.get(cad_id))
            self._renderer.add_model(cad_id, prepared.parts)

    def estimate(self, data: bytes, options: EstimateOptions | None = None, on_stage=None) -> Result:
        return self.estimate_detailed(data, options, on_stage).result

    def estimate_detailed(self, data: bytes, options: EstimateOptions | None = None, on_stage=None) -> Estimate:
        """on_stage: optional callable(JobStage) told when each stage starts (the worker's job record)."""
        options = options or EstimateOptions()
        stage = on_stage or (lambda _s: None)
        t_start = time.perf_counter()
        timings = {"decode": 0.0, "detect": 0.0, "pose": 0.0, "retrieve": 0.0, "fit": 0.0}

        t = time.perf_counter()
        img = decode_image(data, self.settings)
        timings["decode"] = _ms(t)
        W, H = img.original_width, img.original_height
        K_known, source = self._known_intrinsics(options, img)
        categories = self._categories(options.category)

        stage(JobStage.detect)
        t = time.perf_counter()
        hint = img.box_to_work(options.bbox) if options.bbox is not None else None
        n = options.max_objects if hint else max(options.max_objects, self.config.detect_candidates)
        instances = self.detector.detect(img.rgb, max_objects=n, hint_bbox=hint, wanted=options.max_objects)
        timings["detect"] = _ms(t)

        # the catalog verifies the detector: each proposal's silhouette is searched against the
        # cached views, and the proposals that look most like a catalog model are kept
        stage(JobStage.pose)
        t = time.perf_counter()
        verified = self._verify(img, instances, categories, options)
        if hint is None:  # an object cut in two gets a chance as one (workers/stages/fragments.py)
            verified = self._with_unions(img, instances, verified, categories, options, n)
        timings["pose"] += _ms(t)
        if not verified and hint is None and self.config.fallback_detector:
            # the network saw nothing the catalog recognises: the classical proposals get a chance
            t = time.perf_counter()
            instances = self._fallback_detector().detect(img.rgb, max_objects=n, wanted=options.max_objects)
            timings["detect"] += _ms(t)
            t = time.perf_counter()
            verified = self._verify(img, instances, categories, options)
            timings["pose"] += _ms(t)

        found: list[ObjectEstimate] = []
        if verified:
            stage(JobStage.retrieve)
        contenders = contest(verified, options.max_objects, self.config)
        K_photo = K_known
        for k, (inst, hyps, pred, also) in enumerate(contenders):
            # a contender is fitted on its own: the focal length of an object it may replace is no evidence
            est = self._complete_object(img, inst, hyps, pred, also, options,
                                        K_known if k < options.max_objects else K_photo, timings, stage)
            if est is not None:
                found.append(est)
                if K_known is None:  # later objects share the first object's focal length
                    K_known = est.fit.K
        found.sort(key=lambda o: -o.best.score(options.scorer))
        found = distinct(found, self.config.duplicate_overlap)[: options.max_objects]

        if found:
            K = found[0].fit.K
        elif K_known is not None:
            K = K_known
        else:
            f = 0.5 * max(W, H) / np.tan(np.deg2rad(self.config.f_prior_fov_deg) / 2)
            K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
        objects = [self._assemble(img, o, options) for o in found]
        timings["total"] = _ms(t_start)
        result = Result(
            image=ImageSize(width=W, height=H),
            intrinsics=Intrinsics(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                                  width=W, height=H),
            intrinsics_source=source,
            objects=objects,
            timings_ms={k: round(v, 2) for k, v in timings.items()},
            model_versions=self.model_versions(),
        )
        return Estimate(result, found, img)

    # -- helpers -----------------------------------------------------------------------------
    def _verify(self, img: DecodedImage, instances: list[Instance], categories: list[str], options: EstimateOptions):
        """The detections whose silhouette the catalog recognises, each with its rotation
        hypotheses and the network's ViewPrior, most convincing first."""
        cfg = self.config
        verified = []
        for inst in instances:
            pred = self.pose_net.predict(img.rgb, inst.bbox, cfg.prior_top_bins, cfg.prior_radius,
                                         mirror=cfg.pose_net_mirror,
                                         mask=inst.mask if self.identity is not None else None) if self.pose_net else None
            inst = self._fuse_categories(inst, pred)
            cats = categories if options.category else self._detected_categories(inst, categories)
            also = [] if options.category else [c for c in self._identity_categories(pred) if c in categories and c not in cats]
            confident = pred is not None and cfg.pose_prior and pred.mass >= cfg.prior_min_mass
            prior = pred if confident else None
            hyps = estimate_rotation(inst.mask, self.cache, cats, cfg, prior)
            if also:  # each searched alone: no new category set (silhouette index) for every union
                hyps = sorted(hyps + [h for c in also for h in estimate_rotation(inst.mask, self.cache, [c], cfg, prior)],
                              key=lambda h: -h.iou)
            if hyps and hyps[0].iou >= cfg.min_silhouette_iou:
                verified.append((inst, hyps, pred, also))  # even an unsure network's rotation is a start (measured)
        # silhouette agreement alone favours boxy background regions; weigh in the objectness
        verified.sort(key=lambda v: -_verification_score(v))
        return verified

    def _with_unions(self, img, instances: list[Instance], verified: list, categories, options, n: int) -> list:
        """verified plus the union of each pair of touching proposals. Asked for one object, every
        verified union competes (the fused score decides, measured); asked for several, a union
        must beat both parts' best silhouette IoU by config.fragment_margin (a part that failed
        verification counts 0), or two neighbours, each a whole model, would answer as one."""
        cfg = self.config
        pairs = touching_pairs(instances, cfg.fragment_gap, n)
        if not pairs:
            return verified
        part_iou = {id(v[0].mask): v[1][0].iou for v in verified}  # verification keeps each mask object
        unions = []
        for i, j in pairs:
            for v in self._verify(img, [united(instances[i], instances[j])], categories, options):
                parts = max(part_iou.get(id(instances[i].mask), 0.0), part_iou.get(id(instances[j].mask), 0.0))
                if options.max_objects == 1 or v[1][0].iou >= parts + cfg.fragment_margin:
                    unions.append(v)
        return sorted(verified + unions, key=lambda v: -_verification_score(v))

    def _fallback_detector(self):
        if self._fallback is None:
            from workers.stages.detect_classical import ClassicalDetector

            self._fallback = ClassicalDetector()
        return self._fallback

    def _known_intrinsics(self, options: EstimateOptions, img: DecodedImage):
        W, H = img.original_width, img.original_height
        if options.intrinsics is not None:
            k = options.intrinsics
            if (k.width and k.width != W) or (k.height and k.height != H):
                raise CadposeError(
                    ErrorCode.invalid_intrinsics,
                    f"intrinsics are for {k.width}x{k.height} but the upright image is {W}x{H}; send them for the "
                    "upright image at its original resolution",
                )
            if not (-0.5 <= k.cx <= W - 0.5 and -0.5 <= k.cy <= H - 0.5):
                raise CadposeError(ErrorCode.invalid_intrinsics, f"principal point ({k.cx}, {k.cy}) lies outside the {W}x{H} image")
            return np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1.0]]), "client"
        if img.exif_intrinsics is not None:
            k = img.exif_intrinsics
            return np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1.0]]), "exif"
        return None, "estimated"

    def _categories(self, hint: str | None) -> list[str]:
        available = self.cache.categories()
        if not available:
            raise CadposeError(ErrorCode.catalog_empty, "no CAD model is ready yet; add models or wait for the render cache")
        if hint is None:
            return available
        slug = hint.strip().lower()
        if slug not in available:
            raise CadposeError(ErrorCode.unknown_category, f"category '{hint}' is not in the catalog; known: {', '.join(available)}")
        return [slug]

    def _fuse_categories(self, inst: Instance, pred) -> Instance:
        """The instance with its category belief combined with the rotation network's
        (config.category_fusion: "detector" keeps the detector's, "pose" takes the network's,
        "product" multiplies the two where both name a category)."""
        mode = self.config.category_fusion
        if pred is None or not pred.category_probs or mode == "detector":
            return inst
        probs = dict(pred.category_probs)
        if mode == "product" and inst.category_probs:
            probs = {c: p * inst.category_probs.get(c, 0.0) for c, p in probs.items()}
        total = sum(probs.values())
        if total <= 0:
            return inst
        probs = {c: p / total for c, p in probs.items()}
        return replace(inst, category=max(probs, key=probs.get), category_probs=probs)

    def _identity_categories(self, pred) -> list[str]:
        """The categories the identity cue finds likely (its models' probabilities summed, at least
        config.identity_category_min): the detector and the network's category head name the
        wrong category for some objects the identity cue names right."""
        if self.identity is None or pred is None or self.config.identity_category_min > 1:
            return []
        per_cat = self.identity.category_probs(pred.embedding, {c: m.category for c, m in self.cache.models.items()})
        return [c for c, p in sorted(per_cat.items(), key=lambda kv: -kv[1]) if p >= self.config.identity_category_min]

    def _detected_categories(self, inst: Instance, available: list[str]) -> list[str]:
        """The categories worth searching for this instance: the detector's likely ones (prob >=
        detector_category_min, best first, at most max_categories) plus every category the
        detector cannot name (models uploaded later); all of them when it has no opinion."""
        probs = inst.category_probs or ({inst.category: 1.0} if inst.category else None)
        if not probs:
            return available
        cfg = self.config
        vocab = set(getattr(self.detector, "categories", None) or probs)
        known = [c for c in sorted(probs, key=lambda c: -probs[c]) if c in available]
        likely = [c for c in known if probs[c] >= cfg.detector_category_min][: cfg.max_categories] or known[:1]
        return likely + [c for c in available if c not in vocab]

    def _complete_object(self, img, inst: Instance, hyps, pred, also, options, K_known, timings,
                         stage) -> ObjectEstimate | None:
        """Retrieve and fit one verified object (hyps: its rotation hypotheses, best first; pred:
        the rotation network's ViewPrior or None; also: the identity cue's categories, retrieved
        whatever their silhouettes); stage: the job-stage callback (told `fit` when the chosen
        candidate is refined)."""
        cfg = self.config
        best_per_cat: dict[str, float] = {}
        for h in hyps:
            best_per_cat.setdefault(h.category, h.iou)
        chosen_cats = [c for c, v in best_per_cat.items() if v >= hyps[0].iou - cfg.category_margin][
            : cfg.max_categories]
        chosen_cats += [c for c in also if c in best_per_cat and c not in chosen_cats]

        t = time.perf_counter()
        query = make_query(img.rgb, inst.mask, inst.bbox, self.cache.params.crop_size, self.cache.params.feature_kind)
        if cfg.feature_category and options.category is None and len(best_per_cat) > 1:
            evidence = category_evidence(query, hyps, self.cache, cfg)
            if evidence and evidence[0][1] > 0:
                chosen_cats = [evidence[0][0]]
        own_hyp: dict[str, RotationHypothesis] = {}
        for h in hyps:  # sorted best first: each model's best silhouette hypothesis
            own_hyp.setdefault(h.cad_id, h)
        rankings = {s: [replace(c, sil_iou=own_hyp[c.cad_id].iou if c.cad_id in own_hyp else 0.0) for c in lst]
                    for s, lst in retrieve(query, hyps, self.cache, chosen_cats, cfg).items()}
        if self.identity is not None:  # each candidate's log p(model | crop), when all are known to it
            ids = {c.cad_id for lst in rankings.values() for c in lst}
            lp = self.identity.log_probs(pred.embedding if pred is not None else None, sorted(ids))
            if lp:
                rankings = {s: [replace(c, identity=lp[c.cad_id]) for c in lst] for s, lst in rankings.items()}
        timings["retrieve"] += _ms(t)
        if not rankings[Scorer.sm_at]:
            return None

        placer = Placer(self._renderer, self.cache, cfg, self.ensure_render_model, img, inst, K_known)
        placements: dict[str, Placement] = {}

        network = {} if pred is None else {"network": view_rotation(*pred.angles)}

        def place(c: CandidateScore) -> CandidateScore:
            """c placed from its feature view, its model's best silhouette view or the network's
            rotation, whichever fits the mask best (the feature view alone can be the object's
            back; docs/BENCHMARKS.md "Placement starts")."""
            h = own_hyp.get(c.cad_id)
            starts = dict(network)
            if h is not None:
                starts["silhouette"] = view_rotation(h.azimuth, h.elevation, h.inplane)
                if c.inliers == 0:  # no feature view at all
                    c = replace(c, view=h.view, inplane=h.inplane)
            t0 = time.perf_counter()
            placements[c.cad_id] = placer.place(c, starts)
            timings["fit"] += _ms(t0)
            return placements[c.cad_id][0]

        if options.scorer == Scorer.fused or self.rank_all_scorers:
            rankings[Scorer.fused] = rerank(rankings[Scorer.sm_at], place, cfg.fused_weights, cfg.rerank_top,
                                            cfg.confidence_calibration, cfg.rerank_extend_top, cfg.rerank_extend_below)
        ranked = rankings[options.scorer]
        best = ranked[0]
        if options.scorer != Scorer.fused and best.inliers == 0 and hyps[0].cad_id in own_hyp:
            # no feature evidence at all: trust the silhouette search's model
            best = next((c for c in ranked if c.cad_id == hyps[0].cad_id), best)
        if best.cad_id not in placements:
            place(best)
        model = self.cache.models[best.cad_id]
        chosen = placements.pop(best.cad_id)
        alternatives = list(placements.values())
        w = cfg.fused_weights
        # calibrated on unpolished placements; the fused ranking knows the answer's share among the placed
        fused = {c.cad_id: c.fused for c in rankings.get(Scorer.fused, [])}
        confidence = fused.get(best.cad_id, probability(chosen[0], w, cfg.confidence_calibration))
        stage(JobStage.fit)
        t0 = time.perf_counter()
        if options.max_objects == 1:  # its looks choose the start again (on crowded photos they misled: measured)
            chosen = placer.restart(chosen)
        placed, fit = placer.polish(chosen)
        timings["fit"] += _ms(t0)
        best = replace(best, view=placed.view, inplane=placed.inplane, refined_iou=placed.refined_iou,
                       **{k: getattr(placed, k) for k in APPEARANCE})
        fit = replace(fit, T_cam_from_canon=facing(fit.T_cam_from_canon, model.symmetry))
        alternatives = [(c, replace(f, T_cam_from_canon=facing(f.T_cam_from_canon, self.cache.models[c.cad_id].symmetry)))
                        for c, f in sorted(alternatives, key=lambda a: -logit(a[0], w))]
        return ObjectEstimate(inst, hyps, ranked, rankings, best, model, virtual_rotation(fit.T_cam_from_canon),
                              fit, placed.refined_iou, confidence, alternatives[: cfg.max_alternatives])

    def rendered_iou(self, cad_id: str, T_cam_from_canon: np.ndarray, K: np.ndarray, mask: np.ndarray,
                     image_size: tuple[int, int], max_side: int = 400) -> float:
        """IoU of the model's silhouette rendered at pose/K (for an image of image_size (W, H)) with
        `mask` (any resolution of that image); rendered at <= max_side px."""
        self.ensure_render_model(cad_id)
        W, H = image_size
        s = min(1.0, max_side / max(W, H))
        rw, rh = max(1, round(W * s)), max(1, round(H * s))
        Ks = K.astype(np.float64).copy()
        Ks[0, 0], Ks[1, 1] = K[0, 0] * rw / W, K[1, 1] * rh / H
        Ks[0, 2], Ks[1, 2] = (K[0, 2] + 0.5) * rw / W - 0.5, (K[1, 2] + 0.5) * rh / H - 0.5
        _, depth = self._renderer.render(cad_id, T_cam_from_canon, Ks, rw, rh, color=False)
        m = cv2.resize(mask.astype(np.uint8), (rw, rh), interpolation=cv2.INTER_NEAREST) > 0
        return mask_iou(m, depth > 0)

    def _assemble(self, img: DecodedImage, o: ObjectEstimate, options: EstimateOptions):
        mask_orig = cv2.resize(o.instance.mask.astype(np.uint8), (img.original_width, img.original_height),
                               interpolation=cv2.INTER_NEAREST) > 0
        w, cal = self.config.fused_weights, self.config.confidence_calibration
        fused = {c.cad_id: c.fused for c in o.rankings.get(Scorer.fused, [])}  # each with its share
        alternatives = [
            PoseAlternative(cad_id=c.cad_id, name=c.name, score=round(fused.get(c.cad_id, probability(c, w, cal)), 4),
                            silhouette_iou=round(float(c.refined_iou), 4),
                            pose=round_matrix(f.T_cam_from_canon @ self.cache.models[c.cad_id].T_canon_from_model),
                            rotation=Rotation(**dict(zip(("azimuth", "elevation", "inplane"), (
                                round(x, 3) for x in rotation_to_angles(virtual_rotation(f.T_cam_from_canon)))))))
            for c, f in o.alternatives
        ]
        return assemble_object(
            o.best, o.ranked, options.scorer, o.fit.T_cam_from_canon, o.model.T_canon_from_model,
            rotation_to_angles(o.R_virtual), to_original(o.instance.bbox, img), mask_orig,
            score=o.best.score(options.scorer), confidence=o.confidence,
            silhouette_iou=o.silhouette_iou, alternatives=alternatives, symmetry_order=o.model.symmetry.order,
        )


def _verification_score(v) -> float:
    """A verified proposal's (instance, hypotheses, ...) rank: its best silhouette IoU x objectness."""
    return v[1][0].iou * v[0].score


def contest(verified: list, max_objects: int, cfg: PipelineConfig) -> list:
    """The verified proposals (best first) that get retrieved and fitted: the first max_objects,
    plus up to cfg.contest_extra more (cfg.contest_extra_several when several objects are asked
    for) whose verification score is at least cfg.contest_ratio of the first's; the estimate keeps
    the max_objects best scored. Verification alone ranks a flat occluder shaped like a chair above
    the object behind it, and an object's two parts above their union; the fused score, which
    also weighs features, appearance and identity, tells them apart (docs/BENCHMARKS.md)."""
    chosen = verified[:max_objects]
    extra = cfg.contest_extra if max_objects == 1 else cfg.contest_extra_several
    if extra > 0 and len(verified) > max_objects:
        lead = _verification_score(verified[0])
        chosen += [v for v in verified[max_objects: max_objects + extra]
                   if _verification_score(v) >= cfg.contest_ratio * lead]
    return chosen


def distinct(found: list, overlap: float = 0.8) -> list:
    """The objects (best first) that are not mostly another's pixels (sharing more than `overlap`
    of the smaller mask with a better one): a proposal and the union holding it
    (workers/stages/fragments.py), or two contenders on one object, answer once. Occluded
    neighbours share less (their refined masks may grow into each other a little)."""
    kept = []
    for o in found:
        m = o.instance.mask
        n = np.count_nonzero(m)
        if all(np.count_nonzero(m & k.instance.mask) <= overlap * min(n, np.count_nonzero(k.instance.mask)) for k in kept):
            kept.append(o)
    return kept


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


_DEFAULT: Pipeline | None = None


def estimate(image_bytes: bytes, options: EstimateOptions | None = None, pipeline: Pipeline | None = None) -> Result:
    """Module-level entry: uses (and creates once) the process's default Pipeline."""
    global _DEFAULT
    if pipeline is None:
        if _DEFAULT is None:
            _DEFAULT = Pipeline()
        pipeline = _DEFAULT
    return pipeline.estimate(image_bytes, options)
