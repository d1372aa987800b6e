"""Scenario parsing and every rejection, through the CLI (exit 2, one line)."""

import json
import os
import re

import pytest

from projservo_drake.cli import main
from projservo_drake.errors import ScenarioError
from projservo_drake.scenario import dump_scenario, load_scenario

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "diagrams", "roll180.yaml")


def test_roll180_parses_with_its_values():
    s = load_scenario(ROLL180)
    assert s.name == "roll180"
    assert s.task.goal.angle_deg == 180.0
    assert s.sensor.rate_hz == 25.0 and s.sensor.latency_frames == 1
    assert s.plant_step_s == 0.001


def test_overrides_and_dump_round_trip(tmp_path):
    s = load_scenario(
        ROLL180, overrides=["sensor.noise_px=0.25", "controller.gains.direct_two.rotation=0.2"]
    )
    assert s.sensor.noise_px == 0.25 and s.controller.gains["direct_two"]["rotation"] == 0.2
    path = tmp_path / "resolved.yaml"
    path.write_text(dump_scenario(s))
    again = load_scenario(path)
    assert again == s


@pytest.mark.parametrize(
    "override, field",
    [
        ("sensor.bogus=1", "sensor.bogus"),
        ("sensor.rate_hz=abc", "sensor.rate_hz"),
        ("sensor.latency_frames=1.5", "sensor.latency_frames"),
        ("sensor.rate_hz=-5", "sensor.rate_hz"),
        ("sensor.noise_px=-0.1", "sensor.noise_px"),
        ("models.arm=/no/such/arm.urdf", "models.arm"),
        ("controller.name=no_such_law", "controller.name"),
        ("task.start_q_deg=[1,2,3]", "task.start_q_deg"),
        ("task.goal.frame=camera", "task.goal.frame"),
        ("duration_s=0", "duration_s"),
    ],
)
def test_rejections_name_the_field(override, field):
    with pytest.raises(ScenarioError) as e:
        load_scenario(ROLL180, overrides=[override])
    assert str(e.value).startswith(field + ":"), str(e.value)


@pytest.mark.parametrize(
    "args",
    [
        ["run", ROLL180, "--set", "sensor.bogus=1"],
        ["run", ROLL180, "--controller", "nope"],
        ["run", ROLL180, "--set", "sensor.rate_hz=-1"],
        ["run", "does_not_exist.yaml"],
        ["run", ROLL180, "--set", "models.tool=/missing.sdf"],
        # A goal the IK cannot reach: translate the face 3 m away.
        ["run", ROLL180, "--set", "task.goal.translation=[3.0, 0.0, 0.0]"],
    ],
)
def test_cli_user_errors_exit_2_with_one_line(args, capsys, tmp_path):
    out = tmp_path / "res"
    code = main(args + (["--out", str(out)] if args[1] != "does_not_exist.yaml" else []))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("projservo: error: "), err
    assert "Traceback" not in err[0]
    if args[1] != "does_not_exist.yaml" and out.exists():
        # An error found while building the loop is recorded, never half-written.
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["status"] == "error" and metrics["error"] in err[0]
        assert not (out / "log.npz").exists()


def test_malformed_yaml_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensor: [unclosed\n")
    assert main(["run", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_fused_visibility_margin_must_be_a_fraction():
    s = load_scenario(ROLL180, overrides=["trajectory.fused_visibility_margin=0.5"])
    assert s.trajectory.fused_visibility_margin == 0.5
    for bad in ("1.0", "-0.1"):
        with pytest.raises(ScenarioError, match="trajectory.fused_visibility_margin"):
            load_scenario(ROLL180, overrides=[f"trajectory.fused_visibility_margin={bad}"])


# Float literals YAML 1.1 reads as strings (no dot, or an unsigned exponent): in a numeric
# field they are numbers; the range checks then apply as usual.
@pytest.mark.parametrize(
    "text, value",
    [("1e9", 1e9), ("5e-1", 0.5), ("1E3", 1000.0), ("2.5e+2", 250.0), (" 3e1 ", 30.0)],
)
def test_a_float_literal_in_set_is_a_number(text, value):
    s = load_scenario(ROLL180, overrides=[f"arm_interface.kp={text}"])
    assert s.arm_interface.kp == value and isinstance(s.arm_interface.kp, float)


def test_float_literals_in_a_yaml_file_in_scalars_lists_and_gains(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "duration_s: 1e-05\n"
        "arm_interface: {kp: 1E3}\n"
        "task: {start_q_deg: [0, 3e1, 9e1, -3.5e1, -1e2, 2e1]}\n"
        "controller: {gains: {direct_two: {rotation: 2e-1}}}\n"
    )
    s = load_scenario(path)
    assert s.duration_s == 1e-05 and s.arm_interface.kp == 1000.0
    assert s.task.start_q_deg == [0.0, 30.0, 90.0, -35.0, -100.0, 20.0]
    assert s.controller.gains["direct_two"]["rotation"] == 0.2


@pytest.mark.parametrize(
    "item, says",
    [
        ("duration_s=1e20", "duration_s: must be in (0, 3600] s"),
        ("arm_interface.kp=1.0e308", "arm_interface.kp: must be in"),
        ("arm_interface.kp=nan", "arm_interface.kp: expected a number, got 'nan'"),
        ("arm_interface.kp=inf", "arm_interface.kp: expected a number, got 'inf'"),
        ("arm_interface.kp=1e400", "arm_interface.kp: expected a number, got '1e400'"),
        ("arm_interface.kp=1e", "arm_interface.kp: expected a number, got '1e'"),
        ("arm_interface.kp=e5", "arm_interface.kp: expected a number, got 'e5'"),
        ("sensor.latency_frames=1e0", "sensor.latency_frames: expected an integer"),
        ("name=1e3", None),  # a string field keeps the text
    ],
)
def test_float_literal_edges(item, says):
    if says is None:
        assert load_scenario(ROLL180, overrides=[item]).name == "1e3"
        return
    with pytest.raises(ScenarioError) as e:
        load_scenario(ROLL180, overrides=[item])
    assert str(e.value).startswith(says), str(e.value)


@pytest.mark.parametrize("overrides", ["sensor.rate_hz=10", None, 5, {"duration_s": 1}])
def test_overrides_that_are_not_a_list_of_strings_name_overrides(overrides):
    with pytest.raises(ScenarioError, match=r"^overrides: expected a list"):
        load_scenario(ROLL180, overrides=overrides)
    assert load_scenario(ROLL180, overrides=iter(["duration_s=1"])).duration_s == 1.0


def test_a_projective_model_of_the_wrong_type_names_projective_model(tmp_path):
    from projservo_drake.simulate import run_scenario

    s = load_scenario(ROLL180, overrides=["duration_s=1", "arm_interface.kind=kinematic"])
    with pytest.raises(ScenarioError, match=r"^projective_model: expected a ProjectiveArmModel"):
        run_scenario(s, projective_model="model.npz", out_dir=tmp_path / "out")
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["status"] == "error"


def test_gains_of_a_plugin_not_installed_here_do_not_stop_another_law():
    # A scenario shared by someone with a plugin this machine lacks: its gains are kept (for
    # --controller switches) and checked for their values; the law that runs is unaffected.
    g = "controller.gains.no_such_plugin_mod:Law"
    s = load_scenario(ROLL180, overrides=[f"{g}.lambda=1"])
    assert s.controller.name == "direct_two"
    with pytest.raises(ScenarioError, match=r"^controller\.gains\.no_such_plugin_mod:Law\.lambda"):
        load_scenario(ROLL180, overrides=[f"{g}.lambda=-1"])
    with pytest.raises(ScenarioError, match=r"^controller\.name: cannot import"):
        load_scenario(
            ROLL180, overrides=[f"{g}.lambda=1", "controller.name=no_such_plugin_mod:Law"]
        )
    # a misspelled built-in is no plugin: still refused
    with pytest.raises(ScenarioError, match=r"^controller\.gains\.direct_tow"):
        load_scenario(ROLL180, overrides=["controller.gains.direct_tow.rotation=1"])


@pytest.mark.parametrize(
    "section, field, value, says",
    [
        ("rig", "width", 640.5, "rig.width: expected an integer"),
        ("sensor", "latency_frames", 1.5, "sensor.latency_frames: expected an integer"),
        ("sensor", "seed", True, "sensor.seed: expected an integer"),
        ("sensor", "seed", 1.5, "sensor.seed: expected an integer"),
        ("convergence", "stop_when_converged", "no", "convergence.stop_when_converged: expected"),
        ("rig", "position", "1, 2, 3", "rig.position: expected a list"),
        ("rig", "position", [1.0, "x", 3.0], "rig.position: expected a list of numbers, item 1"),
        (None, "sensor", None, "sensor: expected a section"),
    ],
)
def test_a_scenario_changed_in_python_is_type_checked(section, field, value, says):
    import dataclasses

    from projservo_drake.scenario import validate

    s = load_scenario(ROLL180)
    if section is None:
        s = dataclasses.replace(s, **{field: value})
    else:
        sub = dataclasses.replace(getattr(s, section), **{field: value})
        s = dataclasses.replace(s, **{section: sub})
    with pytest.raises(ScenarioError, match="^" + re.escape(says)):
        validate(s)


def test_numpy_values_in_a_scenario_changed_in_python_are_taken_as_python_values():
    import dataclasses

    import numpy as np

    from projservo_drake.identify import cache_key
    from projservo_drake.scenario import dump_scenario, validate

    s = load_scenario(ROLL180)
    rig = dataclasses.replace(s.rig, position=np.array([1.45, 0.1, 0.95]), width=np.int64(640))
    s = dataclasses.replace(
        s, rig=rig, sensor=dataclasses.replace(s.sensor, noise_px=np.float32(0.5))
    )
    validate(s)
    assert s.rig.position == [1.45, 0.1, 0.95] and type(s.rig.width) is int
    assert s.sensor.noise_px == pytest.approx(0.5) and type(s.sensor.noise_px) is float
    assert cache_key(s) == cache_key(load_scenario(ROLL180, overrides=["sensor.noise_px=0.5"]))
    assert "width: 640" in dump_scenario(s)
