"""Loss curves of a training log (<out>.log.jsonl) as a PNG, drawn with OpenCV (no plotting
library needed): one panel per loss, raw values faint, a moving average on top."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def last_run(rows: list[dict]) -> list[dict]:
    """The records of the newest run: a run started over (not resumed) appends to the same log
    from step 1 again, and its curve must not be drawn over the old one's."""
    starts = [i for i in range(1, len(rows)) if rows[i]["step"] <= rows[i - 1]["step"]]
    return rows[starts[-1]:] if starts else rows


def plot_losses(log_path: Path, out_png: Path, keys: list[str] | None = None, smooth: int = 50) -> Path:
    rows = [json.loads(line) for line in Path(log_path).read_text().splitlines() if line.strip()]
    if not rows:
        raise ValueError(f"{log_path} holds no log records")
    rows = last_run(rows)
    skip = {"step", "lr", "wall_s"}
    keys = keys or [k for k in rows[-1] if k not in skip]
    W, H, pad = 420, 220, 36
    panels = []
    steps = np.array([r["step"] for r in rows], float)
    for k in keys:
        y = np.array([r.get(k, np.nan) for r in rows], float)
        img = np.full((H, W, 3), 255, np.uint8)
        ok = np.isfinite(y)
        if not ok.any():
            continue
        lo, hi = np.percentile(y[ok], 1), np.percentile(y[ok], 99)
        hi = hi if hi > lo else lo + 1e-6
        ma = np.convolve(np.nan_to_num(y, nan=lo), np.ones(smooth) / smooth, mode="valid") if len(y) > smooth else y

        def xy(s, v):
            x = pad + (s - steps[0]) / max(1.0, steps[-1] - steps[0]) * (W - 2 * pad)
            return int(x), int(H - pad - (np.clip(v, lo, hi) - lo) / (hi - lo) * (H - 2 * pad))

        pts = np.array([xy(s, v) for s, v in zip(steps[ok], y[ok])], np.int32)
        cv2.polylines(img, [pts], False, (215, 215, 215), 1, cv2.LINE_AA)
        mpts = np.array([xy(s, v) for s, v in zip(steps[len(steps) - len(ma):], ma)], np.int32)
        cv2.polylines(img, [mpts], False, (180, 80, 20), 2, cv2.LINE_AA)
        if len(mpts) == 1:  # a one-step run: its one value as a dot
            cv2.circle(img, tuple(int(v) for v in mpts[0]), 3, (180, 80, 20), -1, cv2.LINE_AA)
        cv2.rectangle(img, (pad, pad), (W - pad, H - pad), (120, 120, 120), 1)
        cv2.putText(img, f"{k}  last {ma[-1]:.4g}", (pad, pad - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"{hi:.3g}", (2, pad + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (80, 80, 80), 1, cv2.LINE_AA)
        cv2.putText(img, f"{lo:.3g}", (2, H - pad), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (80, 80, 80), 1, cv2.LINE_AA)
        cv2.putText(img, f"step {int(steps[-1])}", (W - pad - 70, H - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 80, 80), 1,
                    cv2.LINE_AA)
        panels.append(img)
    if not panels:
        raise ValueError(f"{log_path} holds no finite values of {keys}")
    cols = 2
    while len(panels) % cols:
        panels.append(np.full((H, W, 3), 255, np.uint8))
    sheet = np.vstack([np.hstack(panels[i:i + cols]) for i in range(0, len(panels), cols)])
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), sheet)
    return out_png
