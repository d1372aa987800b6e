"""``projservo plot``: the standard figures of a built-in and a plugin law's run folders."""

import json
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from projservo_drake.cli import main
from projservo_drake.scenario import load_scenario
from projservo_drake.simulate import run_scenario

ROOT = Path(__file__).parent.parent
ROLL180 = ROOT / "diagrams" / "roll180.yaml"
FIGURES = (
    "image_trajectories.png",
    "task_errors.png",
    "image_errors.png",
    "joints.png",
    "visibility.png",
    "centre_path.png",
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """2 s of roll180 with directTWO and with the example plugin law (examples/my_laws.py)."""
    base = tmp_path_factory.mktemp("plots")
    scenario = load_scenario(ROLL180, overrides=["duration_s=2.0"])
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        run_scenario(scenario, out_dir=base / "direct_two")
        run_scenario(scenario, out_dir=base / "plugin", controller="my_laws:DampedStereoIBVS")
    finally:
        sys.path.remove(str(ROOT / "examples"))
    return base / "direct_two", base / "plugin"


def _image(path):
    return matplotlib.image.imread(path)[..., :3]


def _has_colour(img, rgb, tol=0.04):
    return int(np.count_nonzero(np.all(np.abs(img - np.array(rgb)) < tol, axis=-1)))


def test_plot_one_plugin_run_writes_every_standard_figure(runs, tmp_path, capsys):
    _, plugin = runs
    assert json.loads((plugin / "metrics.json").read_text())["controller"] == (
        "my_laws:DampedStereoIBVS"
    )
    assert main(["plot", str(plugin), "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(Path(p).name for p in printed) == sorted(FIGURES)
    for name in FIGURES:
        img = _image(tmp_path / name)
        assert img.std() > 0.05, f"{name} looks blank"


def test_plot_overlays_several_runs(runs, tmp_path):
    direct, plugin = runs
    assert main(["plot", str(direct), str(plugin), "--out", str(tmp_path / "both")]) == 0
    assert main(["plot", str(direct), "--out", str(tmp_path / "one")]) == 0
    # The direct law's run has the generator's log: its projective control errors too.
    assert (tmp_path / "both" / "control_errors_direct_two.png").is_file()
    assert not list((tmp_path / "both").glob("control_errors_my_laws*"))
    # One row of image panels per run.
    h_both = _image(tmp_path / "both" / "image_trajectories.png").shape[0]
    h_one = _image(tmp_path / "one" / "image_trajectories.png").shape[0]
    assert h_both == pytest.approx(2 * h_one, rel=0.1)
    # Overlays: both runs' colours (matplotlib C0 blue, C1 orange) in the same axes.
    for name in ("visibility.png", "task_errors.png", "centre_path.png"):
        both, one = _image(tmp_path / "both" / name), _image(tmp_path / "one" / name)
        blue, orange = (0.122, 0.467, 0.706), (1.0, 0.498, 0.055)
        assert _has_colour(both, blue) > 200 and _has_colour(both, orange) > 200, name
        assert _has_colour(one, orange) < 20, name


def test_plot_names_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "metrics.json").write_text("{}")
    assert main(["plot", str(tmp_path), "--out", str(tmp_path / "p")]) == 2
    assert "RUN_DIR: " in capsys.readouterr().err


# ----------------------------------------------------------------------------- short or odd runs


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory):
    """directTWO on the kinematic arm: 1 ms (one logged sample) and 0.3 s whose guidance log
    is then marked invalid at every frame (as when the goal was never seen)."""
    from projservo_drake.logs import RunLog, load_log, save_log

    base = tmp_path_factory.mktemp("short")
    kinematic = ["arm_interface.kind=kinematic"]
    tiny = load_scenario(ROLL180, overrides=[*kinematic, "duration_s=0.001"])
    run_scenario(tiny, out_dir=base / "tiny")
    short = load_scenario(ROLL180, overrides=[*kinematic, "duration_s=0.3"])
    run_scenario(short, out_dir=base / "no_guidance")
    log = load_log(base / "no_guidance")
    guidance = np.array(log["guidance"])
    guidance[log.rows("guidance").index("status")] = 1  # no frame valid
    save_log(base / "no_guidance" / "log.npz", RunLog({**log, "guidance": guidance}, log.schema))
    return base / "tiny", base / "no_guidance"


def test_plot_of_a_run_with_one_sample_draws_every_figure(short_runs, tmp_path, capsys):
    tiny, _ = short_runs
    assert np.asarray(np.load(tiny / "log.npz")["t"]).size == 1
    assert main(["plot", str(tiny), "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "warning" not in captured.err, captured.err
    names = sorted(Path(p).name for p in captured.out.split())
    assert names == sorted([*FIGURES, "control_errors_direct_two.png"])


def test_plot_of_a_direct_run_without_a_valid_guidance_frame(short_runs, tmp_path, capsys):
    _, no_guidance = short_runs
    assert main(["plot", str(no_guidance), "--out", str(tmp_path)]) == 0
    assert "warning" not in capsys.readouterr().err
    img = _image(tmp_path / "control_errors_direct_two.png")
    assert img.std() > 0.05  # the truth is drawn


def test_a_figure_that_cannot_be_drawn_is_skipped_with_one_warning(
    short_runs, tmp_path, capsys, monkeypatch
):
    from projservo_drake.analysis import figures

    def broken(*args, **kwargs):
        raise ValueError("zero-size array\nsecond line")

    monkeypatch.setattr(figures, "visibility", broken)
    tiny, _ = short_runs
    assert main(["plot", str(tiny), "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f"warning: visibility.png of {tiny} not drawn: ValueError: zero-size array"
    ]
    written = {Path(p).name for p in captured.out.split()}
    assert "visibility.png" not in written and not (tmp_path / "visibility.png").exists()
    assert written == {*FIGURES, "control_errors_direct_two.png"} - {"visibility.png"}


def _damaged_copy(run, folder, name, data: bytes):
    import shutil

    shutil.copytree(run, folder)
    (folder / name).write_bytes(data)
    return folder


def test_a_damaged_metrics_json_is_one_line_naming_it(short_runs, tmp_path, capsys):
    tiny, _ = short_runs
    bad = _damaged_copy(tiny, tmp_path / "R", "metrics.json", b"{bad\n")
    assert main(["plot", str(bad), "--out", str(tmp_path / "P")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"projservo: error: {bad / 'metrics.json'}: not readable run metrics")
    assert "JSONDecodeError" in err[0]
    assert not list((tmp_path / "P").glob("*.png"))


def test_a_truncated_log_is_one_line_naming_it_among_several_runs(short_runs, tmp_path, capsys):
    tiny, no_guidance = short_runs
    log = (tiny / "log.npz").read_bytes()
    assert len(log) > 1000
    bad = _damaged_copy(tiny, tmp_path / "R2", "log.npz", log[:1000])
    assert main(["plot", str(no_guidance), str(bad), "--out", str(tmp_path / "P")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"projservo: error: {bad / 'log.npz'}: not a readable run log (")
    assert "BadZipFile" in err[0] and "warning" not in err[0]
    assert not list((tmp_path / "P").glob("*.png"))  # nothing drawn, not even the good run
