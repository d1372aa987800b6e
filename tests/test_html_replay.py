"""The --html replay in a real browser: the arm, the tool and the goal ghost where the default
view puts them; --html prints no server message; --meshcat without a terminal does not wait."""

import io
import logging
import os
import shutil
import subprocess

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest

from projservo_drake.cli import main
from projservo_drake.logs import load_log
from projservo_drake.scenario import load_scenario
from projservo_drake.visualization import VIEW_FOV_DEG, default_viewpoint

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "diagrams", "roll180.yaml")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
W, H = 800, 600
# A goal 15 cm beside the start, the face parallel: the ghost stands apart from the tool.
APART = ["--set", "task.goal.translation=[0.15, 0.0, 0.0]", "--set", "task.goal.angle_deg=0"]


def _require_chromium():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed in CI (.ci/run installs Debian's chromium)")
        pytest.skip("chromium not installed (apt-get install chromium); skipping browser check")


def _screenshot(html, tmp_path):
    shot = tmp_path / "shot.png"
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
        f"--window-size={W},{H}",
        "--virtual-time-budget=8000",
        f"--screenshot={shot}",
    ]
    for _ in range(2):  # a first start of chromium on a loaded machine can time out
        try:
            subprocess.run(
                [CHROMIUM, *flags, html.as_uri()], check=True, timeout=180, capture_output=True
            )
            break
        except subprocess.TimeoutExpired:
            continue
    return matplotlib.image.imread(shot)[..., :3]


def _project(p, eye, target):
    """Pixel of world point p in a W x H picture of a perspective camera at ``eye`` looking at
    ``target`` with the world's z up and a vertical field of view VIEW_FOV_DEG (three.js)."""
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = p - eye
    k = (H / 2) / np.tan(np.radians(VIEW_FOV_DEG) / 2)
    return np.array([W / 2 + k * (d @ r) / (d @ f), H / 2 - k * (d @ u) / (d @ f)])


def _window(mask, centre, radius):
    ys, xs = np.mgrid[: mask.shape[0], : mask.shape[1]]
    near = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius**2
    return mask & near


def test_html_replay_shows_the_tool_and_the_goal_ghost(tmp_path, caplog):
    _require_chromium()
    html = tmp_path / "replay.html"
    out = tmp_path / "run"
    args = ["run", ROLL180, "--duration", "0.5", "--out", str(out), "--html", str(html), *APART]
    with caplog.at_level(logging.INFO, logger="drake"):
        assert main(args) == 0
    assert not [r for r in caplog.records if "listening" in r.getMessage()]
    assert html.stat().st_size > 100_000
    img = _screenshot(html, tmp_path)
    assert img.shape[:2] == (H, W)

    # Where the default view puts the face centre at the start (the tool barely moves in
    # 0.5 s) and at the goal (the ghost).
    scenario = load_scenario(out / "scenario.yaml")
    log = load_log(out)
    eye, target = default_viewpoint(scenario.rig.position, scenario.rig.look_at)
    start = _project((log["X_WT_start"] @ log["X_TF"])[:3, 3], eye, target)
    goal = _project((log["X_WT_goal"] @ log["X_TF"])[:3, 3], eye, target)
    assert np.linalg.norm(start - [W / 2, H / 2]) < 60  # the view is aimed at the tool
    assert np.linalg.norm(goal - start) > 60

    hsv = matplotlib.colors.rgb_to_hsv(img)
    hue, sat, val = hsv[..., 0] * 360, hsv[..., 1], hsv[..., 2]
    # The tool: its saturated marker colours (red, blue, magenta, purple) around the start.
    vivid = (sat > 0.75) & (val > 0.35)
    bands = {"red": (350, 10), "blue": (215, 245), "magenta": (290, 330), "purple": (255, 285)}
    found = {}
    for name, (lo, hi) in bands.items():
        band = (hue >= lo) | (hue < hi) if lo > hi else (hue >= lo) & (hue < hi)
        found[name] = int(_window(vivid & band, start, 45).sum())
    assert sum(n >= 5 for n in found.values()) >= 3, f"tool markers near {start}: {found}"
    # The ghost: translucent green (a pale green no other part has), around the goal and
    # not around the start.
    ghost = (hue > 100) & (hue < 160) & (sat > 0.25) & (sat < 0.75) & (val > 0.4)
    at_goal, at_start = _window(ghost, goal, 45).sum(), _window(ghost, start, 25).sum()
    assert at_goal > 400, f"only {at_goal} ghost pixels near the goal {goal}"
    assert at_start < 0.2 * at_goal
    # The arm's links are orange (0.9, 0.55, 0.1).
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 0.6) & (g > 0.3) & (g < 0.75) & (b < 0.3) & (r - b > 0.4)
    assert orange.sum() > 2000, f"only {orange.sum()} arm-coloured pixels"


def test_meshcat_without_a_terminal_does_not_wait(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    args = ["run", ROLL180, "--duration", "0.2", "--out", str(tmp_path), "--meshcat"]
    args += ["--controller", "stacked_pinv_calibrated"]
    assert main(args) == 0
    assert "not waiting" in capsys.readouterr().err


def test_an_html_replay_into_a_new_folder_is_written_and_a_folder_is_refused_first(tmp_path):
    from projservo_drake.errors import UserError
    from projservo_drake.simulate import run_scenario

    s = load_scenario(
        os.path.join(os.path.dirname(__file__), "..", "diagrams", "roll180.yaml"),
        overrides=["duration_s=0.2", "arm_interface.kind=kinematic"],
    )
    with pytest.raises(UserError, match="^html: .* is a folder"):
        run_scenario(s, html=tmp_path, out_dir=tmp_path / "never")
    assert not (tmp_path / "never").exists()  # refused before any work
    html = tmp_path / "new" / "deeper" / "replay.html"
    run_scenario(s, html=html)
    assert html.is_file() and html.stat().st_size > 1000
