"""The corpus of bad inputs: each case, the exit code it must give and what its one line names.

Used by ``tests/test_bad_inputs.py`` (in process, through ``projservo_drake.cli.main``) and by
``survey.py`` (each case as a ``projservo`` subprocess, printing a table of exit codes).

Placeholders in ``argv``: ``{bad}`` this folder, ``{roll}`` ``diagrams/roll180.yaml``,
``{rendered}`` ``diagrams/roll180_rendered.yaml``,
``{tmp}`` a fresh temporary folder, ``{file}`` an existing regular file, ``{ro}`` a folder
nobody may write in (``/sys`` for root on Linux, else a ``chmod 555`` folder).
"""

from dataclasses import dataclass

OUT = ("--out", "{tmp}/out")


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple
    # Expected exit code.
    code: int = 2
    # The one-line error after "projservo: error: " starts with this (a field, flag or file).
    names: str = ""
    # And contains this (a detail: "line 4", the file name ...).
    says: str = ""


def _run(name, names, says="", *, extra=()):
    return Case(name, ("run", f"{{bad}}/{name}.yaml", *extra, *OUT), 2, names, says)


def _model(name, says=""):
    return Case(
        f"model_{name}",
        (
            "run",
            "{roll}",
            "--set",
            f"identification.model={{bad}}/models/{name}.npz",
            *OUT,
        ),
        2,
        "identification.model",
        says or f"{name}.npz",
    )


CASES = [
    # --- the file itself
    _run("empty", "scenario", "empty"),
    _run("comments_only", "scenario", "empty"),
    _run("top_level_list", "scenario", "mapping"),
    _run("top_level_scalar", "scenario", "mapping"),
    _run("duplicate_key", "sensor.noise_px", "line 5"),
    _run("duplicate_section", "sensor", "line 4"),
    _run("syntax_error", "scenario", "line 4"),
    _run("tab_indent", "scenario", "line 3"),
    _run("unclosed_bracket", "scenario", "line"),
    _run("binary", "scenario", "binary"),
    _run("latin1", "scenario", "UTF-8"),
    _run("deeply_nested", "scenario", "deep"),
    _run("deeply_nested_mapping", "scenario", "deep"),
    _run("alias_bomb", "scenario", "alias"),
    Case("directory", ("run", "{bad}", *OUT), 2, "scenario", "directory"),
    Case("missing_file", ("run", "{bad}/no_such.yaml", *OUT), 2, "scenario", "not found"),
    # --- types and keys
    _run("unknown_key", "sensor.noise"),
    _run("null_section", "sensor"),
    _run("list_section", "sensor"),
    _run("string_for_number", "sensor.rate_hz"),
    _run("string_in_list", "rig.position"),
    _run("two_numbers", "rig.position"),
    _run("bool_for_number", "duration_s"),
    _run("name_not_string", "name"),
    _run("null_gains", "controller.gains.direct_two"),
    _run("scalar_gains", "controller.gains"),
    _run("scalar_law_gains", "controller.gains.direct_two"),
    # --- numbers: finite and in range
    _run("nan_goal_translation", "task.goal.translation"),
    _run("nan_home_q", "identification.home_q_deg"),
    _run("inf_rate", "sensor.rate_hz"),
    _run("inf_move_s", "identification.move_s"),
    _run("inf_duration", "duration_s"),
    _run("huge_duration", "duration_s"),
    _run("inf_kp", "arm_interface.kp"),
    _run("nan_hold", "convergence.hold_s"),
    _run("inf_hold", "convergence.hold_s"),
    _run("inf_t_star", "trajectory.t_star_s"),
    _run("inf_gain", "controller.gains.direct_two.rotation"),
    _run("negative_seed", "sensor.seed"),
    _run("negative_fault_seed", "faults.seed"),
    _run("negative_identification_seed", "identification.seed"),
    _run("huge_seed", "sensor.seed"),
    _run("huge_latency", "sensor.latency_frames"),
    _run("huge_image", "rig.width"),
    _run("many_trials", "identification.trial_angles_deg"),
    _run("tiny_plant_step", "plant_step_s"),
    _run("huge_angle", "task.goal.angle_deg"),
    _run("huge_noise", "sensor.noise_px"),
    # --- geometry and the models (found when the world is built)
    _run("rig_position_equals_look_at", "rig.look_at"),
    _run("rig_straight_down", "rig.look_at", "vertical"),
    _run("rig_looks_away", "rig", "markers"),
    _run("face_markers_too_many", "models.face_markers", "8"),
    _run("unknown_arm_base", "models.arm_base", "base_link"),
    _run("unknown_flange", "models.arm_flange", "flange"),
    _run("unknown_tool_body", "models.tool_body", "tool"),
    _run("start_outside_limits", "task.start_q_deg", "joint 1"),
    _run("home_outside_limits", "identification.home_q_deg", "joint 3"),
    # --- model files given by the user
    _model("empty", "empty"),
    _model("truncated"),
    _model("random", "not an .npz"),
    _model("text", "not an .npz"),
    _model("plain_npy", "not an .npz"),
    _model("wrong_shape", "H_hat"),
    _model("nan", "H_hat"),
    _model("missing_key", "F"),
    _model("pickled", "summary"),
    Case(
        "model_is_directory",
        ("run", "{roll}", "--set", "identification.model={bad}/models", *OUT),
        2,
        "identification.model",
    ),
    # --- flags
    Case("set_empty_key", ("run", "{roll}", "--set", "=5", *OUT), 2, "--set", "empty key"),
    Case("set_no_equals", ("run", "{roll}", "--set", "duration_s", *OUT), 2, "--set"),
    Case("set_empty_part", ("run", "{roll}", "--set", "sensor..noise_px=1", *OUT), 2, "--set"),
    Case(
        "set_into_scalar", ("run", "{roll}", "--set", "rig.position.x=1", *OUT), 2, "rig.position"
    ),
    Case("set_section_scalar", ("run", "{roll}", "--set", "sensor=5", *OUT), 2, "sensor"),
    Case(
        "set_nan_translation",
        ("run", "{roll}", "--set", "task.goal.translation=[.nan, 0, 0]", *OUT),
        2,
        "task.goal.translation",
    ),
    # finite but huge: their squares overflow (Drake's axis normalization, numpy's norms)
    Case(
        "set_huge_axis",
        ("run", "{roll}", "--set", "task.goal.axis=[1e200, 0, 0]", *OUT),
        2,
        "task.goal.axis",
        "1e+06",
    ),
    Case(
        "set_huge_rig_position",
        ("run", "{roll}", "--set", "rig.position=[1e300, 0, 0]", *OUT),
        2,
        "rig.position",
        "10000",
    ),
    Case(
        "set_huge_goal_translation",
        ("run", "{roll}", "--set", "task.goal.translation=[0, 1e154, 0]", *OUT),
        2,
        "task.goal.translation",
    ),
    Case(
        "set_tiny_trial_angles",
        (
            "identify",
            "{roll}",
            "--set",
            "identification.trial_angles_deg=[1e-9, -1e-9]",
            "--out",
            "{tmp}/model.npz",
        ),
        2,
        "identification.trial_angles_deg",
        "0.001 <= |angle| < 90 deg",
    ),  # fmt: skip
    # rendered markers too small for the detector: the line says so (the geometry is fine)
    Case(
        "rendered_markers_too_small",
        (
            "identify",
            "{rendered}",
            "--set",
            "rig.width=160",
            "--set",
            "rig.height=120",
            "--set",
            "rig.focal_px=200",
            "--quiet",
            "--out",
            "{tmp}/model.npz",
        ),
        2,
        "identification",
        "try a larger image or focal",
    ),
    Case("controller_empty", ("run", "{roll}", "--controller", "", *OUT), 2, "--controller"),
    Case(
        "duration_twice",
        ("run", "{roll}", "--duration", "5", "--set", "duration_s=3", *OUT),
        2,
        "--duration",
    ),
    Case("duration_nan", ("run", "{roll}", "--duration", "nan", *OUT), 2, "duration_s"),
    Case("duration_negative", ("run", "{roll}", "--duration", "-1", *OUT), 2, "duration_s"),
    Case("argparse_unknown_flag", ("run", "{roll}", "--bogus", *OUT), 2, "unrecognized"),
    Case("argparse_no_scenario", ("run",), 2, "the following arguments"),
    Case("argparse_no_command", (), 2, "the following arguments"),
    Case(
        "argparse_bad_int",
        ("sweep", "{roll}", "--tasks", "roll", "--n", "abc", "--controllers", "pbvs", *OUT),
        2,
        "argument --n",
    ),
    Case(
        "sweep_negative_seed",
        ("sweep", "{roll}", "--tasks", "roll", "--n", "1", "--controllers", "pbvs", "--seed", "-1")
        + OUT,
        2,
        "--seed",
    ),
    Case(
        "sweep_nan_timeout",
        ("sweep", "{roll}", "--tasks", "roll", "--n", "1", "--controllers", "pbvs")
        + ("--timeout", "nan", *OUT),
        2,
        "--timeout",
    ),
    Case(
        "benchmark_zero_workers",
        ("benchmark", "{roll}", "--workers", "0", *OUT),
        2,
        "argument --workers",
    ),
    # --- output places: an existing file, an unwritable folder (checked before any work)
    Case("run_out_is_file", ("run", "{roll}", "--out", "{file}"), 2, "--out", "file"),
    Case("run_out_unwritable", ("run", "{roll}", "--out", "{ro}/out"), 2, "--out"),
    Case("run_out_under_file", ("run", "{roll}", "--out", "{file}/out"), 2, "--out"),
    Case("run_html_unwritable", ("run", "{roll}", "--html", "{ro}/x.html", *OUT), 2, "--html"),
    Case("identify_out_is_dir", ("identify", "{roll}", "--out", "{tmp}"), 2, "--out"),
    Case("identify_out_unwritable", ("identify", "{roll}", "--out", "{ro}/m.npz"), 2, "--out"),
    Case("identify_out_under_file", ("identify", "{roll}", "--out", "{file}/m.npz"), 2, "--out"),
    Case("trajectories_out_is_file", ("trajectories", "{roll}", "--out", "{file}"), 2, "--out"),
    Case("diagram_out_unwritable", ("diagram", "{roll}", "--out", "{ro}/loop.svg"), 2, "--out"),
    Case("benchmark_out_is_file", ("benchmark", "{roll}", "--out", "{file}"), 2, "--out"),
    Case(
        "sweep_out_is_file",
        ("sweep", "{roll}", "--tasks", "roll", "--n", "1", "--controllers", "pbvs")
        + ("--out", "{file}"),
        2,
        "--out",
    ),
    Case(
        "sweep_out_unwritable",
        ("sweep", "{roll}", "--tasks", "roll", "--n", "1", "--controllers", "pbvs")
        + ("--out", "{ro}/sweep"),
        2,
        "--out",
    ),
    # --- found by QA: limits that depend on another field
    Case(
        "rate_slower_than_a_trial",
        ("run", "{roll}", "--set", "sensor.rate_hz=0.5", *OUT),
        2,
        "sensor.rate_hz",
        "identification.move_s + settle_s",
    ),
    Case(
        "default_delay_at_1khz",
        ("run", "{roll}", "--set", "sensor.rate_hz=1000", *OUT),
        2,
        "controller.delay_s",
        "[0, 0.001) s",
    ),
    Case(
        "diagram_unknown_format",
        ("diagram", "{roll}", "--out", "{tmp}/loop.xyz"),
        2,
        "--out",
        ".xyz",
    ),
    # --- a good run, to show the corpus's harness lets one through (no identification)
    Case(
        "good_run",
        ("run", "{roll}", "--controller", "pbvs", "--duration", "0.2", *OUT),
        0,
    ),
]
