"""`cadpose bench compare-overlays`: the same photos estimated with two pipeline settings, drawn
side by side (left: with the overrides, right: the default), with the true outline in white."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from app.schemas import EstimateOptions, Intrinsics
from workers.bench.make import load_test_set
from workers.config import DEFAULT_CONFIG
from workers.overlay import overlay_image


def compare_overlays(set_dir: Path, overrides: dict, out: Path, n: int = 4, start: int = 0, width: int = 480) -> Path:
    from workers.pipeline import Pipeline

    pipeline = Pipeline()
    samples = [s for s in load_test_set(set_dir)[start:] if s["objects"]][:n]
    rows = []
    for s in samples:
        data = Path(s["path"]).read_bytes()
        K = np.asarray(s["K"], float)
        options = EstimateOptions(intrinsics=Intrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2]))
        gt = cv2.imread(str(s["mask_path"]), 0) > 0
        pair = []
        for config in (replace(DEFAULT_CONFIG, **overrides), DEFAULT_CONFIG):
            pipeline.config = config
            est = pipeline.estimate_detailed(data, options)
            pic = overlay_image(pipeline, data, est.result, image=est.image)
            g = cv2.resize(gt.astype(np.uint8), (pic.shape[1], pic.shape[0]), interpolation=cv2.INTER_NEAREST)
            contours, _ = cv2.findContours(g, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(pic, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
            h = round(pic.shape[0] * width / pic.shape[1])
            pair.append(cv2.resize(pic, (width, h), interpolation=cv2.INTER_AREA))
        rows.append(np.hstack(pair))
    sheet = np.vstack([cv2.resize(r, (2 * width, round(r.shape[0] * 2 * width / r.shape[1]))) for r in rows])
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return out
