"""The quick recipe learns within a fixed step budget (about 1-2 minutes on 2 cores)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tqc_rl.cli import main
from tqc_rl.train.rundir import EVALUATIONS_FILE

# Measured on 2026-12-13 (2-core CPU, no GPU), seed 0: evaluation returns -1727 at 1000
# steps (swing-up not learnt yet), -759 at 4000, -108 at 5000. The threshold leaves room
# for other CPUs' floating-point differences.
BUDGET, THRESHOLD = 5000, -400.0


def test_quick_recipe_reaches_threshold(tmp_path: Path) -> None:
    argv = ["train", "quick", f"total_steps={BUDGET}", "logging.progress_bar=false"]
    assert main([*argv, f"logging.root={tmp_path}"]) == 0
    (run_dir,) = (tmp_path / "quick").iterdir()
    steps, means, _ = np.loadtxt(run_dir / EVALUATIONS_FILE, delimiter=",", ndmin=2).T
    assert steps[-1] == BUDGET
    assert means[0] < -1000, "the policy at 1000 steps should not swing up yet"
    assert means[-1] > THRESHOLD, f"evaluation returns {means.tolist()}"
