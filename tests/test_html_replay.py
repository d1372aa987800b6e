"""The --html replay opens in a real browser and shows the arm."""

import os
import shutil
import subprocess

import pytest

from projservo_drake.cli import main

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "diagrams", "roll180.yaml")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _require_chromium():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed in CI (.ci/run installs Debian's chromium)")
        pytest.skip("chromium not installed (apt-get install chromium); skipping browser check")


def test_html_replay_shows_the_arm(tmp_path):
    _require_chromium()
    html = tmp_path / "replay.html"
    args = ["run", ROLL180, "--duration", "0.5", "--out", str(tmp_path), "--html", str(html)]
    assert main(args) == 0
    assert html.stat().st_size > 100_000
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
        "--window-size=800,600",
        "--virtual-time-budget=8000",
        f"--screenshot={shot}",
    ]
    subprocess.run([CHROMIUM, *flags, html.as_uri()], check=True, timeout=120, capture_output=True)
    import matplotlib.image

    img = matplotlib.image.imread(shot)[..., :3]
    # The arm's links are orange (0.9, 0.55, 0.1): count pixels of that hue.
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 0.6) & (g > 0.3) & (g < 0.75) & (b < 0.3) & (r - b > 0.4)
    assert orange.sum() > 500, f"only {orange.sum()} arm-coloured pixels: blank page?"
    assert img.std() > 0.02
