"""`projservo trajectories`: the generated trajectories of the roll180 task."""

import json
import os

import matplotlib.image
import numpy as np

from projservo_drake.cli import main

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "diagrams", "roll180.yaml")


def test_trajectories_command_draws_both_profiles_and_keeps_the_face_visible(tmp_path, capsys):
    out = tmp_path / "traj"
    # A task with a translation too, so that translation-first differs from linear.
    args = [
        "trajectories",
        ROLL180,
        "--out",
        str(out),
        "--set",
        "task.goal.translation=[0.05,0.05,-0.1]",
    ]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "linear: visibility held" in text and "translation-first: visibility held" in text
    summary = json.loads((out / "trajectories.json").read_text())
    assert summary["linear"]["visible"] and summary["translation-first"]["visible"]
    # The 180 degree roll splits into a hinge and a planar rotation of pi.
    assert abs(summary["partition"]["theta_p_deg"]) > 170
    for name in ("linear", "translation-first"):
        img = matplotlib.image.imread(out / f"trajectory_{name}.png")
        assert img.shape[0] > 300 and np.std(img[..., :3]) > 0.05
