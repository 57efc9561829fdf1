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
    """Panels of 420 x 220 px, two per row: step/lr/wall_s are not losses, an odd count is padded."""
    log = tmp_path / "x.log.jsonl"
    log.write_text("\n".join(json.dumps({"step": s, "lr": 1e-3, "wall_s": s, "total": 10 - s / 100,
                                         "bins": 5 - s / 200, "category": 2 - s / 300}) for s in range(1, 301)))
    img = cv2.imread(str(plot_losses(log, tmp_path / "all.png", smooth=10)))
    assert img.shape == (2 * 220, 2 * 420, 3)
    img = cv2.imread(str(plot_losses(log, tmp_path / "two.png", keys=["total", "bins"], smooth=10)))
    assert img.shape == (220, 2 * 420, 3)
    assert (img[:, 420:] < 250).any()  # the second panel is drawn, not padding


def test_a_one_step_run_plots_its_values_as_dots(tmp_path):
    """A run of one step (a smoke test, a resumed run's last step) still gets its picture; a log
    with no loss values at all is a clear error, not numpy's."""
    import numpy as np
    import pytest

    log = tmp_path / "one.log.jsonl"
    log.write_text(json.dumps({"step": 1, "lr": 1e-3, "wall_s": 1.0, "total": 2.5, "center": 0.5}))
    img = cv2.imread(str(plot_losses(log, tmp_path / "one.png")))
    assert img.shape == (220, 2 * 420, 3)
    dot = (np.abs(img.astype(int) - (180, 80, 20)).sum(-1) < 30).sum()
    assert dot > 10  # the value's dot in the moving average's colour
    empty = tmp_path / "none.log.jsonl"
    empty.write_text(json.dumps({"step": 1, "lr": 1e-3, "wall_s": 1.0}))
    with pytest.raises(ValueError, match="no finite values"):
        plot_losses(empty, tmp_path / "none.png")
