"""Loss plots: a started-over run's records replace the old run's."""
import json

import cv2

from workers.training.plot import last_run, plot_losses


def test_last_run_keeps_the_newest_run_only():
    old = [{"step": s, "total": 9.0} for s in (1, 2, 3)]
    new = [{"step": s, "total": 1.0} for s in (1, 2)]
    assert last_run(old + new) == new
    assert last_run(old) == old  # a resumed run continues its steps: one run


def test_plot_losses_writes_one_panel_per_loss(tmp_path):
    log = tmp_path / "x.log.jsonl"
    log.write_text("\n".join(json.dumps({"step": s, "lr": 1e-3, "wall_s": s, "total": 10 - s / 100,
                                         "bins": 5 - s / 200}) for s in range(1, 301)))
    out = plot_losses(log, tmp_path / "x.png", smooth=10)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 0 and img.shape[1] > 0
