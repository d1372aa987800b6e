"""The examples and the notebook run as a user runs them (shortened where they take options)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _run(args, cwd, timeout=900):
    env = {**os.environ, "DRAKE_ALLOW_NETWORK": "meshcat", "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_custom_controller_example_runs_and_sweeps_the_users_law(tmp_path):
    out = tmp_path / "custom"
    proc = _run([str(EXAMPLES / "custom_controller.py"), "--out", str(out), "--n", "2"], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "my_laws:DampedStereoIBVS on roll180: converged" in proc.stdout
    assert (out / "roll180" / "metrics.json").is_file()
    table = [ln for ln in proc.stdout.splitlines() if ln.startswith("| my_laws:DampedStereoIBVS")]
    assert table and "| 2 | 100.0 % |" in table[0], proc.stdout


def test_custom_sensor_example_hides_a_marker_in_the_run_and_every_sweep_worker(tmp_path):
    env_path = os.environ.pop("PYTHONPATH", None)  # the example relies on sys.path alone
    try:
        proc = _run([str(EXAMPLES / "custom_sensor.py"), "--out", str(tmp_path / "s")], tmp_path)
    finally:
        if env_path is not None:
            os.environ["PYTHONPATH"] = env_path
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "marker 7 hidden from camera 1: converged (hidden: True)" in proc.stdout
    assert "sweep: 2 runs, marker 7 hidden from camera 1 in every run: True" in proc.stdout


def test_compose_diagram_example_halves_the_command(tmp_path):
    proc = _run([str(EXAMPLES / "compose_diagram.py")], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "halve_the_command" in proc.stdout
    assert "the arm received 0.50 x" in proc.stdout
    assert "converged at" in proc.stdout


def test_the_tour_notebook_executes_headless():
    nbformat = pytest.importorskip("nbformat")
    from nbclient import NotebookClient

    nb = nbformat.read(EXAMPLES / "tour.ipynb", as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(EXAMPLES)}}
    )
    client.execute()
    results = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "execute_result"
    ]
    text = "\n".join(o["data"]["text/plain"] for o in results)
    assert "'status': 'converged'" in text
    assert "('GentlePBVS', 'converged'" in text
    assert not any(o.get("output_type") == "error" for c in nb.cells for o in c.get("outputs", []))
