"""A user's own law, without editing the package: import paths, registration, entry points.

Every path a law can take: ``projservo run --controller module:Class`` from a folder outside
the repository, a sweep's child processes (local pool and a Dask LocalCluster), an in-process
``register_controller``, an installed package's entry point, a plain LeafSystem wrapped by the
adapter, and broken plugins refused with exit 2 and one line before anything is simulated.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import projservo_drake as ps
from projservo_drake import laws
from projservo_drake.errors import ScenarioError
from projservo_drake.sweep.runner import COLUMNS

REPO = Path(__file__).resolve().parent.parent
ROLL180 = str(REPO / "diagrams" / "roll180.yaml")

# A law of the user's own: stacked IBVS on the identified projective model, damped.
MYLAW = textwrap.dedent(
    '''
    import numpy as np

    import projservo_drake as ps
    from projservo_drake.projective.kinematics import image_jacobians, point_jacobians


    class MyLaw(ps.ControllerBlock):
        """Damped stacked IBVS on the identified projective model."""

        default_gains = {"lambda": 0.6, "damping": 20.0}
        needs_projective_model = True

        def compute(self, obs, goal, q):
            model = self.setup.projective_model
            H_bar, ops = model.kinematics.forward_and_operators(q)
            M = H_bar @ np.nan_to_num(model.M_home)
            J_M = point_jacobians(ops, M)
            rows, errs = [], []
            for P, v, vg, m, g in (
                (model.stereo.P1, obs.valid1, goal.valid1, obs.m1, goal.m1),
                (model.stereo.P2, obs.valid2, goal.valid2, obs.m2, goal.m2),
            ):
                use = v & vg
                rows.append(image_jacobians(P, M[:, use], J_M[use]).reshape(-1, 6))
                errs.append((m[:, use] - g[:, use]).T.ravel())
            J, e = np.vstack(rows), np.concatenate(errs)
            if len(e) < 8:
                raise ps.ControlFault(ps.ControllerStatus.MARKERS_MISSING)
            mu2 = self.gains["damping"] ** 2
            return -self.gains["lambda"] * np.linalg.solve(J.T @ J + mu2 * np.eye(6), J.T @ e)
    '''
)

BROKEN = {
    # an import error inside the plugin's module
    "import_error": ("import no_such_module_xyz\n", "ModuleNotFoundError"),
    # a System without the command output
    "missing_ports": (
        "from pydrake.systems.framework import LeafSystem\n"
        "class Law(LeafSystem):\n"
        "    def __init__(self, *, setup, config):\n"
        "        super().__init__()\n"
        "        self.DeclareVectorInputPort('observations', 6 * setup.n_markers + 1)\n",
        "joint_velocity_command",
    ),
    # a constructor that is neither (setup=, config=) nor ()
    "wrong_constructor": (
        "import projservo_drake as ps\n"
        "class Law(ps.ControllerBlock):\n"
        "    def __init__(self, gain):\n"
        "        pass\n",
        "constructor",
    ),
    # not a System at all
    "not_a_system": ("class Law:\n    pass\n", "not a Drake System"),
    # a block without its law (the base's compute raises at the first frame)
    "no_compute": (
        "import projservo_drake as ps\n"
        "class Law(ps.ControllerBlock):\n"
        "    default_gains = {'lambda': 0.5}\n",
        "does not implement compute",
    ),
}


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("user_code")
    (d / "mylaw.py").write_text(MYLAW)
    for name, (source, _) in BROKEN.items():
        (d / f"broken_{name}.py").write_text(source)
    return d


def _env(plugin_dir):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(plugin_dir), env.get("PYTHONPATH", "")])
    env["DRAKE_ALLOW_NETWORK"] = "meshcat"
    return env


def _cli(args, plugin_dir, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "projservo_drake.cli", *args],
        cwd=plugin_dir,  # outside the repository
        env=_env(plugin_dir),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_projservo_run_takes_a_plugin_by_import_path(plugin_dir):
    out = plugin_dir / "run_mylaw"
    proc = _cli(["run", ROLL180, "--controller", "mylaw:MyLaw", "--out", str(out)], plugin_dir)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "mylaw:MyLaw"
    assert metrics["status"] == "converged", metrics
    assert metrics["nan_commands"] == 0
    assert metrics["projective_model"]["source"] in ("cache", "identified")


@pytest.mark.parametrize("backend", [["--workers", "2"], ["--dask-local", "2"]])
def test_a_sweep_runs_a_plugin_in_every_child_process(plugin_dir, backend):
    out = plugin_dir / f"sweep{backend[0]}"
    args = ["sweep", ROLL180, "--tasks", "random", "--n", "4"]
    args += ["--controllers", "mylaw:MyLaw,direct_two", "--out", str(out), "--quiet", *backend]
    args += ["--set", "arm_interface.kind=kinematic"]
    proc = _cli(args, plugin_dir)
    assert proc.returncode == 0, proc.stderr
    from projservo_drake.sweep.runner import read_rows

    rows = read_rows(out / "runs.csv")
    assert len(rows) == 8
    by_law = {}
    for r in rows:
        by_law.setdefault(r["law"], []).append(r)
    assert set(by_law) == {"mylaw:MyLaw", "direct_two"}
    for law, rs in by_law.items():
        assert [r["status"] for r in rs] == ["converged"] * 4, (law, [r["error"] for r in rs])
    # The same columns, filled the same way, as a built-in law's rows.
    assert set(COLUMNS) <= set(rows[0])
    mine = by_law["mylaw:MyLaw"][0]
    assert mine["projective_model_source"] == "cache"
    assert Path(mine["out_dir"]).name == "mylaw.MyLaw"


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_a_broken_plugin_is_exit_2_with_one_line_before_any_run(plugin_dir, name, tmp_path):
    target = f"broken_{name}:Law"
    expected = BROKEN[name][1]
    proc = _cli(["run", ROLL180, "--controller", target, "--out", str(tmp_path / "r")], plugin_dir)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("projservo: error: controller"), lines
    assert target in lines[0] and expected in lines[0], lines
    assert not (tmp_path / "r" / "log.npz").exists()
    # In a sweep too: refused before the first run (no runs.csv).
    out = tmp_path / "sweep"
    args = ["sweep", ROLL180, "--tasks", "random", "--n", "2", "--controllers"]
    proc = _cli([*args, f"direct_two,{target}", "--out", str(out), "--quiet"], plugin_dir)
    assert proc.returncode == 2, proc.stderr
    assert target in proc.stderr.strip().splitlines()[-1]
    assert not (out / "runs.csv").exists()


def test_an_unknown_law_names_the_built_ins():
    with pytest.raises(ScenarioError) as e:
        laws.load_class("no_such_law")
    assert str(e.value).startswith("controller.name: unknown controller 'no_such_law'")
    assert "direct_two" in str(e.value)


def test_register_controller_reaches_the_processes_a_sweep_starts(plugin_dir, monkeypatch):
    monkeypatch.syspath_prepend(str(plugin_dir))
    import mylaw

    laws.register_controller("my_ibvs", mylaw.MyLaw)
    try:
        assert laws.load_class("my_ibvs") is mylaw.MyLaw
        env = laws.plugin_environment(["my_ibvs", "direct_two"])
        assert env == {laws.ENV_VAR: "my_ibvs=mylaw:MyLaw"}
        # A child process resolves the name from the environment alone.
        code = "from projservo_drake import laws; print(laws.load_class('my_ibvs').__name__)"
        proc = subprocess.run(
            [sys.executable, "-c", code],
            env={**_env(plugin_dir), **env},
            capture_output=True,
            text=True,
        )
        assert proc.stdout.strip() == "MyLaw", proc.stderr
        with pytest.raises(ScenarioError, match="built-in"):
            laws.register_controller("direct_two", mylaw.MyLaw)
    finally:
        laws.unregister_controller("my_ibvs")


def test_a_law_defined_in_main_cannot_be_swept():
    Local = type("Local", (ps.ControllerBlock,), {"__module__": "__main__"})
    laws.register_controller("local_law", Local)
    try:
        with pytest.raises(ScenarioError, match="importable module"):
            laws.check_importable("local_law")
    finally:
        laws.unregister_controller("local_law")


def test_an_installed_package_offers_a_law_by_entry_point(plugin_dir, tmp_path):
    site = tmp_path / "site"
    dist = site / "mylaws_pkg-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mylaws-pkg\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[{laws.ENTRY_POINT_GROUP}]\nep_law = mylaw:MyLaw\n")
    env = _env(plugin_dir)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env["PYTHONPATH"]])
    code = "from projservo_drake import laws; c = laws.load_class('ep_law'); print(c.__module__)"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.stdout.strip() == "mylaw", proc.stderr


def _short(*extra):
    return ps.load_scenario(
        ROLL180,
        overrides=[
            "task.goal.angle_deg=20",
            "duration_s=6",
            "arm_interface.kind=kinematic",
            *extra,
        ],
    )


class _PlainLaw:
    """Built lazily: a LeafSystem that is not a ControllerBlock (the adapter's job)."""

    @staticmethod
    def make(command):
        from pydrake.systems.framework import BasicVector, LeafSystem

        class Plain(LeafSystem):
            def __init__(self, *, setup, config):
                super().__init__()
                self.DeclareVectorInputPort("joint_positions", 6)
                self.DeclareVectorOutputPort(
                    "joint_velocity_command", BasicVector(6), lambda c, o: o.SetFromVector(command)
                )

        return Plain


def test_a_plain_leaf_system_gets_the_blocks_hold_latch_and_speed_limit():
    from projservo_drake.status import ControllerStatus

    fast = np.full(6, 10.0)  # rad/s: far above the arm's limits
    result = ps.run_scenario(_short("duration_s=1"), controller=_PlainLaw.make(fast))
    m = result.metrics
    q = result.log["monitor_command"]
    assert m["nan_commands"] == 0
    v_limit = np.abs(q).max(axis=0)
    assert np.all(v_limit[v_limit > 0] <= 10.0)
    # Uniform scaling: every joint at the same fraction of the command's direction.
    moving = q[:, -1]
    np.testing.assert_allclose(moving / moving[0], np.ones(6), rtol=1e-9)
    assert m["max_joint_speed_rad_s"] <= np.radians(180) + 1e-6
    nan = ps.run_scenario(_short("duration_s=1"), controller=_PlainLaw.make(np.full(6, np.nan)))
    assert "the controller 'Plain' returned non-finite values" in nan.metrics["error"]
    assert nan.status == "stopped_unsafe"
    assert nan.metrics["controller_status"] == ControllerStatus.NAN_INPUT.name.lower()
    assert nan.metrics["nan_commands"] == 0
    assert np.all(nan.log["monitor_command"] == 0)


def test_the_built_diagram_starts_at_the_scenarios_start_in_a_plain_simulator():
    from pydrake.systems.analysis import Simulator

    s = ps.load_scenario(ROLL180, overrides=["controller.name=stacked_pinv_calibrated"])
    loop = ps.build_closed_loop(s)
    sim = Simulator(loop.diagram)
    ctx = sim.get_context()
    q = loop.world.plant.GetPositions(loop.world.plant.GetMyContextFromRoot(ctx))
    np.testing.assert_allclose(q, np.radians(s.task.start_q_deg))
    sim.AdvanceTo(1.0)
    q1 = loop.world.plant.GetPositions(loop.world.plant.GetMyContextFromRoot(sim.get_context()))
    # The law moves the arm from its start; it did not jump to q = 0.
    assert 1e-3 < np.abs(q1 - q).max() < 0.5


def test_extend_inserts_a_users_system_between_controller_and_arm():
    from pydrake.systems.primitives import Gain, LogVectorOutput

    logs = {}

    def extend(builder, loop):
        qdot = loop.controller.GetOutputPort("joint_velocity_command")
        builder.Disconnect(qdot, loop.arm.command)
        half = builder.AddSystem(Gain(0.5, 6))
        builder.Connect(qdot, half.get_input_port())
        builder.Connect(half.get_output_port(), loop.arm.command)
        logs["half"] = LogVectorOutput(half.get_output_port(), builder, 0.04)

    s = _short("controller.name=stacked_pinv_calibrated")
    loop = ps.build_closed_loop(s, extend=extend)
    from pydrake.systems.analysis import Simulator

    sim = Simulator(loop.diagram)
    sim.AdvanceTo(2.0)
    ctx = sim.get_context()
    cmd = loop.monitor_log.FindLog(ctx).data()[loop.monitor.layout.slices["command"]]
    state = loop.monitor_log.FindLog(ctx).data()[loop.monitor.layout.slices["joint_speed"]]
    # The arm (kinematic: exact) moves at half the law's command.
    np.testing.assert_allclose(state[:, 5:], np.abs(0.5 * cmd[:, 5:]), atol=1e-12)
    assert np.abs(cmd).max() > 0


def test_a_subclass_of_direct_two_keeps_its_guard_metric(plugin_dir, monkeypatch):
    from projservo_drake.systems.controllers.direct import DirectTwo

    class Mine(DirectTwo):
        default_gains = {"translation": 0.6, "rotation": 0.6}

    result = ps.run_scenario(_short("duration_s=12"), controller=Mine)
    assert result.metrics["controller"] == "Mine"
    assert result.metrics["guarded_frames"] is not None
    assert result.status == "converged"


RAISES = """
import numpy as np
from pydrake.systems.framework import LeafSystem

import projservo_drake as ps


class Raises(ps.ControllerBlock):
    # A law with a bug: a KeyError after a second of motion.
    default_gains = {"lambda": 0.5}

    def compute(self, obs, goal, q):
        if self.t > 1.0:
            return self.gains["lamda"] * np.ones(6)
        return np.zeros(6)

    @property
    def t(self):
        return self._t

    def compute_step(self, context, discrete_state, obs, goal, q):
        self._t = context.get_time()
        return super().compute_step(context, discrete_state, obs, goal, q)


class Exits(Raises):
    # A law that ends the process (sys.exit): the run must still stop the arm and keep its log.
    def compute(self, obs, goal, q):
        if self.t > 1.0:
            raise SystemExit(3)
        return np.zeros(6)


class LeafRaises(LeafSystem):
    # A plain System whose command output raises once the first frame is in.
    def __init__(self, *, setup, config):
        super().__init__()
        n, N = setup.n_joints, setup.n_markers
        self.DeclareVectorInputPort("observations", 6 * N + 1)
        self.DeclareVectorOutputPort("joint_velocity_command", n, self._calc)

    def _calc(self, context, output):
        raise RuntimeError("boom in the output")
"""


@pytest.mark.parametrize("law", ["raises:Raises", "raises:Exits", "raises:LeafRaises"])
def test_an_exception_in_a_law_stops_the_arm_and_keeps_the_results(law, plugin_dir):
    (plugin_dir / "raises.py").write_text(RAISES)
    out = plugin_dir / ("run_" + law.replace(":", "_"))
    args = ["run", ROLL180, "--controller", law, "--out", str(out), "--duration", "2"]
    proc = _cli([*args, "--set", "arm_interface.kind=kinematic"], plugin_dir)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "stopped_unsafe", metrics
    assert metrics["controller_status"] == "internal_error"
    assert metrics["nan_commands"] == 0 and (out / "log.npz").is_file()
    lines = [line for line in proc.stderr.splitlines() if "raised" in line]
    assert len(lines) == 1 and "the arm is stopped" in lines[0], proc.stderr
    raised = {"Raises": "KeyError", "Exits": "SystemExit", "LeafRaises": "RuntimeError"}
    assert raised[law.partition(":")[2]] in lines[0]
    assert "Traceback" not in proc.stderr
    # The same line in metrics.json (a sweep's row and run folder keep it from there).
    assert metrics["error"] == lines[0].removeprefix("projservo: ")


def test_a_block_needing_the_generator_without_the_model_is_a_user_error(plugin_dir):
    (plugin_dir / "needsgen.py").write_text(
        "import numpy as np\n"
        "import projservo_drake as ps\n"
        "class NeedsGen(ps.ControllerBlock):\n"
        "    needs_generator = True\n"
        "    def compute(self, obs, goal, q):\n"
        "        return np.zeros(6)\n"
    )
    out = plugin_dir / "run_needsgen"
    proc = _cli(
        ["run", ROLL180, "--controller", "needsgen:NeedsGen", "--out", str(out)], plugin_dir
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("projservo: error: controller.name: ")
    assert "needs_projective_model" in lines[0]
    assert json.loads((out / "metrics.json").read_text())["status"] == "error"


BAD_OUTPUT = """
import numpy as np

import projservo_drake as ps


class WrongShape(ps.ControllerBlock):
    def compute(self, obs, goal, q):
        return np.zeros(3)


class Complex(ps.ControllerBlock):
    def compute(self, obs, goal, q):
        return np.full(6, 1e-3 + 1e-3j)


class Nothing(ps.ControllerBlock):
    def compute(self, obs, goal, q):
        return None


class NonFinite(ps.ControllerBlock):
    def compute(self, obs, goal, q):
        return np.full(6, np.nan)


class Booleans(ps.ControllerBlock):
    def compute(self, obs, goal, q):
        return np.ones(6, bool)  # not a velocity (np.asarray(..., float) would make 1 rad/s)
"""


@pytest.mark.parametrize(
    "law, says",
    [
        ("WrongShape", "shape (3,) (expected (6,))"),
        ("Complex", "complex"),
        ("Nothing", "None"),
        ("NonFinite", "non-finite values"),
        ("Booleans", "booleans"),
    ],
)
def test_a_malformed_command_stops_the_arm_and_says_why(law, says, plugin_dir):
    (plugin_dir / "bad_output.py").write_text(BAD_OUTPUT)
    out = plugin_dir / f"run_bad_{law}"
    args = ["run", ROLL180, "--controller", f"bad_output:{law}", "--out", str(out)]
    proc = _cli([*args, "--duration", "1", "--set", "arm_interface.kind=kinematic"], plugin_dir)
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "stopped_unsafe" and metrics["controller_status"] == "nan_input"
    assert metrics["nan_commands"] == 0
    lines = [line for line in proc.stderr.splitlines() if "returned" in line]
    assert len(lines) == 1 and says in lines[0] and "the arm is stopped" in lines[0]
    assert "Warning" not in proc.stderr  # no ComplexWarning: complex values are refused
    assert metrics["error"] == lines[0].removeprefix("projservo: ")


def test_a_sweep_row_keeps_the_line_of_a_law_that_stopped_the_arm(plugin_dir):
    # A worker's stderr is not kept: the law's line reaches the row through metrics.json.
    (plugin_dir / "raises.py").write_text(RAISES)
    out = plugin_dir / "sweep_raises"
    args = ["sweep", ROLL180, "--tasks", "random", "--n", "2", "--controllers", "raises:Raises"]
    args += [
        "--out",
        str(out),
        "--quiet",
        "--duration",
        "2",
        "--set",
        "arm_interface.kind=kinematic",
    ]
    proc = _cli(args, plugin_dir)
    assert proc.returncode == 0, proc.stderr
    from projservo_drake.sweep.runner import read_rows

    rows = read_rows(out / "runs.csv")
    assert [r["status"] for r in rows] == ["stopped_unsafe"] * 2
    for r in rows:
        assert "raised KeyError: 'lamda'" in r["error"] and "the arm is stopped" in r["error"]


def test_a_control_fault_takes_a_status_or_its_code_and_refuses_ok():
    from projservo_drake.status import ControllerStatus

    assert ps.ControlFault(2).status == ControllerStatus(2) != ControllerStatus.OK
    assert str(ps.ControlFault(ControllerStatus.SINGULAR)) == "singular"
    with pytest.raises(ValueError, match="OK is not a fault"):
        ps.ControlFault(ControllerStatus.OK)
    with pytest.raises(ValueError, match="unknown status"):
        ps.ControlFault(999)


class _FaultOk(ps.ControllerBlock):
    def compute(self, obs, goal, q):
        raise ps.ControlFault(ps.ControllerStatus.OK)


def test_a_law_raising_a_fault_with_status_ok_stops_the_arm_as_a_law_bug(capsys):
    result = ps.run_scenario(_short("duration_s=1"), controller=_FaultOk)
    assert result.status == "stopped_unsafe"
    assert result.metrics["controller_status"] == "internal_error"
    assert result.metrics["nan_commands"] == 0
    assert "OK is not a fault" in capsys.readouterr().err


def test_the_python_api_names_a_wrong_first_argument_and_a_factory_that_returns_no_system():
    from projservo_drake.errors import ScenarioError

    for f in (ps.run_scenario, ps.build_closed_loop):
        with pytest.raises(ScenarioError, match="^scenario: expected a Scenario .* got str"):
            f(ROLL180)
    from projservo_drake.identify import projective_model_for

    with pytest.raises(ScenarioError, match="^scenario: expected a Scenario"):
        projective_model_for(ROLL180)
    with pytest.raises(ScenarioError, match="^controller: the factory .* returned NoneType"):
        ps.run_scenario(_short("duration_s=1"), controller=lambda setup, config: None)


class _Still(ps.ControllerBlock):
    """Commands nothing (a class passed to run_scenario as such)."""

    def compute(self, obs, goal, q):
        return np.zeros(6)


def test_a_class_passed_as_controller_is_what_the_results_folder_records(tmp_path):
    r = ps.run_scenario(_short("duration_s=0.5"), controller=_Still, out_dir=tmp_path / "ok")
    assert r.metrics["controller"] == "_Still"
    again = ps.load_scenario(str(tmp_path / "ok" / "scenario.yaml"))
    assert again.controller.name == "tests.test_plugins:_Still"  # the folder reproduces it
    # A run that fails before it simulates names the class too, not the scenario's law.
    import dataclasses

    from projservo_drake.errors import ScenarioError

    bad = dataclasses.replace(_short(), duration_s=-1.0)
    with pytest.raises(ScenarioError, match="^duration_s"):
        ps.run_scenario(bad, controller=_Still, out_dir=tmp_path / "bad")
    m = json.loads((tmp_path / "bad" / "metrics.json").read_text())
    assert m["status"] == "error" and m["controller"] == "_Still"


class _NoCompute(ps.ControllerBlock):
    pass


class _BadGains(ps.ControllerBlock):
    default_gains = {"k": "fast"}

    def compute(self, obs, goal, q):
        return np.zeros(6)


@pytest.mark.parametrize(
    "cls, says",
    [
        (_NoCompute, "does not implement compute"),
        (_BadGains, "default_gains must map names to finite numbers"),
        (dict, "is not a Drake System"),
    ],
)
def test_a_class_passed_in_python_gets_the_checks_of_a_named_law(cls, says, tmp_path):
    from projservo_drake.errors import ScenarioError

    with pytest.raises(ScenarioError, match="^controller: .*" + says):
        ps.run_scenario(_short("duration_s=0.5"), controller=cls, out_dir=tmp_path)
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "error"
