"""The corpus of bad inputs (tests/bad_inputs/): each gives its exit code and one line naming
the field, flag or file, through the CLI entry point in process; nothing is left half-written.

The cases are listed in ``tests/bad_inputs/cases.py`` (also run as subprocesses by
``tests/bad_inputs/survey.py``). None of them runs a simulation: every one is refused before
(the one good run lasts 0.2 s). A case that needs the identification's start (a rig that
sees too few markers, a home outside the joint limits) fails before the trial motions.
"""

import json
import os
import sys
from pathlib import Path

import pytest

from projservo_drake.cli import main

HERE = Path(__file__).resolve().parent / "bad_inputs"
sys.path.insert(0, str(HERE))
from cases import CASES  # noqa: E402

ROOT = HERE.parent.parent


def _unwritable(tmp: Path) -> str:
    if os.geteuid() == 0:
        probe = Path("/sys/projservo-probe")
        try:
            probe.mkdir()
        except OSError:
            return "/sys"
        probe.rmdir()
        pytest.skip("no unwritable folder for root on this machine")
    ro = tmp / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return str(ro)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("PROJSERVO_CACHE", str(tmp_path / "cache"))
    file = tmp_path / "a_file.txt"
    file.write_text("not a folder\n")
    subs = {
        "bad": str(HERE),
        "roll": str(ROOT / "diagrams" / "roll180.yaml"),
        "rendered": str(ROOT / "diagrams" / "roll180_rendered.yaml"),
        "tmp": str(tmp_path),
        "file": str(file),
        "ro": _unwritable(tmp_path) if any("{ro}" in a for a in case.argv) else "",
    }
    argv = [a.format(**subs) for a in case.argv]
    rc = main(argv)
    captured = capsys.readouterr()
    err = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert rc == case.code, (argv, err)
    assert "Traceback" not in captured.err
    if case.code == 0:
        return
    assert len(err) == 1, err
    prefix = "projservo: error: "
    assert err[0].startswith(prefix), err
    message = err[0][len(prefix) :]
    assert message.startswith(case.names), message
    assert case.says in message, message
    # Nothing half-written: no results folder, or (an error found while building the
    # loop, after run_scenario made it) one whose metrics.json records the error.
    out = tmp_path / "out"
    if out.exists():
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["status"] == "error", metrics
    assert file.read_text() == "not a folder\n"
