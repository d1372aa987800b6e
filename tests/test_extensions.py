"""A scenario's ``extend`` list: diagram extensions of one's own in every process that runs it.

A user's module (written to a temporary folder, imported through PYTHONPATH as a user's would
be) inserts a sensor model after the sensor with ``diagram.insert_after``: camera 1 stops
seeing marker 7. The logged observations show it in ``projservo run`` and in every run of a
two-worker sweep; bad extensions are one line naming ``extend[i]``.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.paths import REPO

ROLL180 = str(REPO / "diagrams" / "roll180.yaml")
FAST = ["--set", "arm_interface.kind=kinematic", "--duration", "1.5"]

USER = '''
import numpy as np
from pydrake.systems.framework import LeafSystem

from projservo_drake.diagram import insert_after


class HideMarker(LeafSystem):
    """Camera 1 does not see marker k (a sensor model of one's own)."""

    def __init__(self, n_markers, k):
        super().__init__()
        size = 6 * n_markers + 1
        self._i = (k, n_markers + k, 4 * n_markers + k)  # u1, v1, valid1 of marker k
        self.DeclareVectorInputPort("observations_in", size)
        self.DeclareVectorOutputPort("observations", size, self._calc)

    def _calc(self, context, output):
        x = self.get_input_port().Eval(context).copy()
        u, v, valid = self._i
        x[u] = x[v] = np.nan
        x[valid] = 0.0
        output.SetFromVector(x)


def hide_marker_7(builder, loop):
    N = loop.world.tool.n_markers
    insert_after(builder, loop.sensor.GetOutputPort("observations"), HideMarker(N, 7))


class NaNAfter(LeafSystem):
    """Passes the command on, NaN from t = 0.5 s (a user's filter with a bug)."""

    def __init__(self, n):
        super().__init__()
        self.DeclareVectorInputPort("command_in", n)
        self.DeclareVectorOutputPort("command", n, self._calc)

    def _calc(self, context, output):
        x = self.get_input_port().Eval(context).copy()
        output.SetFromVector(x * np.nan if context.get_time() > 0.5 else x)


def nan_to_the_arm(builder, loop):
    n = loop.world.plant.num_positions()
    insert_after(builder, loop.controller.GetOutputPort("joint_velocity_command"), NaNAfter(n))


def boom(builder, loop):
    raise RuntimeError("the user's callback failed")


NOT_A_FUNCTION = 3
'''


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("user_extensions")
    (d / "userext.py").write_text(USER)
    return d


def _cli(args, user_dir, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(user_dir), str(REPO)]))
    return subprocess.run(
        [sys.executable, "-m", "projservo_drake.cli", *args],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _marker_7_hidden_in_camera_1(run_dir) -> bool:
    log = np.load(run_dir / "log.npz")
    obs = log["observations"]  # (6 N + 1, frames)
    N = (obs.shape[0] - 1) // 6
    captured = obs[-1] >= 0
    assert captured.sum() > 10
    v1, v2 = obs[4 * N : 5 * N, captured], obs[5 * N : 6 * N, captured]
    # marker 7 gone from camera 1 only; every other marker and camera as the sensor gave them
    return bool((v1[7] == 0).all() and (v2[7] == 1).all() and (v1[:7] == 1).all())


def test_an_extension_in_the_scenario_runs_in_projservo_run(user_dir, tmp_path):
    out = tmp_path / "run"
    proc = _cli(
        ["run", ROLL180, *FAST, "--set", 'extend=["userext:hide_marker_7"]', "--out", str(out)],
        user_dir,
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert _marker_7_hidden_in_camera_1(out)
    assert "userext:hide_marker_7" in (out / "scenario.yaml").read_text()
    # without it, the same run sees marker 7 (the test can tell the two apart)
    plain = tmp_path / "plain"
    assert _cli(["run", ROLL180, *FAST, "--out", str(plain)], user_dir, tmp_path).returncode == 0
    assert not _marker_7_hidden_in_camera_1(plain)


def test_an_extension_reaches_every_run_of_a_two_worker_sweep(user_dir, tmp_path):
    out = tmp_path / "sweep"
    args = ["sweep", ROLL180, "--tasks", "random", "--n", "1", "--controllers", "direct_two,pbvs"]
    proc = _cli(
        [*args, *FAST, "--set", 'extend=["userext:hide_marker_7"]', "--workers", "2",
         "--out", str(out), "--quiet"],
        user_dir,
        tmp_path,
    )  # fmt: skip
    assert proc.returncode in (0, 1), proc.stderr  # 1: no run converged in 1.5 s
    runs = sorted(p.parent for p in (out / "runs").rglob("log.npz"))
    assert len(runs) == 2
    for run in runs:
        status = json.loads((run / "metrics.json").read_text())["status"]
        assert status != "error", run
        assert _marker_7_hidden_in_camera_1(run), run


@pytest.mark.parametrize(
    "value, says",
    [
        ('["no_such_module_q9:f"]', "extend[0]: cannot import the module of the extension"),
        ('["userext:nope"]', "extend[0]: the extension: module userext has no nope"),
        ('["userext:NOT_A_FUNCTION"]', "extend[0]: userext:NOT_A_FUNCTION is not callable"),
        ('["not a path"]', "extend[0]: expected an import path"),
        (
            '["userext:hide_marker_7", "userext:boom"]',
            "extend[1]: userext:boom raised RuntimeError",
        ),
    ],
)
def test_a_bad_extension_is_one_line_naming_it(value, says, user_dir, tmp_path):
    out = tmp_path / "out"
    proc = _cli(["run", ROLL180, *FAST, "--set", f"extend={value}", "--out", str(out)], user_dir,
                tmp_path)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("projservo: error: " + says), proc.stderr
    assert "Traceback" not in proc.stderr
    if "raised" in says:  # failed while building: the results folder says so
        assert json.loads((out / "metrics.json").read_text())["status"] == "error"


def test_insert_after_refuses_a_system_of_another_size():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Gain

    from projservo_drake.diagram import insert_after
    from projservo_drake.errors import ScenarioError

    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(np.ones(3)))
    sinks = [b.AddSystem(Gain(2.0, 3)) for _ in range(2)]
    for g in sinks:
        b.Connect(src.get_output_port(), g.get_input_port())
    with pytest.raises(ScenarioError, match="has size 2"):
        insert_after(b, src.get_output_port(), Gain(1.0, 2))
    mid = insert_after(b, src.get_output_port(), Gain(0.5, 3))
    feeds = {k[0].get_name(): v[0].get_name() for k, v in b.connection_map().items()}
    assert feeds == {sinks[0].get_name(): mid.get_name(), sinks[1].get_name(): mid.get_name(),
                     mid.get_name(): src.get_name()}  # fmt: skip


@pytest.mark.parametrize("kind", ["kinematic", "dynamic"])
def test_a_nan_an_extension_sends_to_the_arm_is_one_line_with_the_log(kind, user_dir, tmp_path):
    out = tmp_path / "out"
    args = ["run", ROLL180, "--set", f"arm_interface.kind={kind}", "--duration", "1.5"]
    proc = _cli([*args, "--set", 'extend=["userext:nan_to_the_arm"]', "--out", str(out)],
                user_dir, tmp_path)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "the arm received a non-finite joint command" in lines[0]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "error" and "non-finite joint command" in metrics["error"]
    assert (out / "log.npz").is_file() and "Drake" in (out / "error.txt").read_text()


def _double_wire(builder, loop):
    """Wires a second source into the arm's command input (Drake refuses: already wired)."""
    from pydrake.systems.primitives import ConstantVectorSource

    src = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(src.get_output_port(), loop.arm.command)


@pytest.mark.parametrize(
    "extend, says",
    [
        (_double_wire, "extend: _double_wire: Drake refused it: "),
        (lambda builder: None, "extend: <lambda> must take two arguments"),
        (42, "extend: int is not callable"),
        (lambda b, loop: 1 / 0, "extend: <lambda> raised ZeroDivisionError"),
    ],
)
def test_the_python_extend_argument_is_checked_as_the_scenarios_list(extend, says, tmp_path):
    import projservo_drake as ps
    from projservo_drake.errors import ScenarioError

    s = ps.load_scenario(ROLL180, overrides=["duration_s=0.5", "arm_interface.kind=kinematic"])
    with pytest.raises(ScenarioError) as e:
        ps.run_scenario(s, extend=extend, out_dir=tmp_path)
    assert str(e.value).startswith(says), e.value
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "error"
