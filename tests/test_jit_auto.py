"""PROJSERVO_JIT=auto (the default): kernels when numba's cache holds them, else the numpy
reference in this process and one background compile for the next (projective/_jit.py).

Each case runs in a fresh interpreter: the setting is read once, at import."""

import json
import os
import subprocess
import sys

from projservo_drake.projective import _jit
from tests.paths import REPO

PROBE = """
import json, sys
from projservo_drake.projective import _jit
out = {"setting": _jit.SETTING, "enabled": _jit.ENABLED, "ready": _jit.cache_ready()}
if len(sys.argv) > 1:  # start the background compile twice, with a harmless command
    _jit._warm_up_command = lambda processes=1: [sys.executable, "-c", "pass"]
    first = _jit.compile_in_background()
    second = _jit.compile_in_background()
    out["first"] = first is not None
    out["second"] = second is not None
    if first is not None:
        out["first_rc"] = first.wait(timeout=60)
print(json.dumps(out))
"""


def probe(tmp_path, *, jit=None, cache=None, start=False) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("PROJSERVO_JIT", None)
    if jit is not None:
        env["PROJSERVO_JIT"] = jit
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    env["TMPDIR"] = str(tmp_path)  # the lock file lives there
    args = [sys.executable, "-c", PROBE] + (["start"] if start else [])
    r = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_auto_on_a_cold_cache_runs_the_reference_and_compiles_once_in_the_background(tmp_path):
    cold = tmp_path / "numba"
    cold.mkdir()
    out = probe(tmp_path, cache=cold, start=True)
    assert out["setting"] == "auto" and not out["ready"] and not out["enabled"]
    # One background process; a second request within 10 minutes is refused (the lock).
    assert out["first"] and out["first_rc"] == 0 and not out["second"]


def test_auto_on_the_sessions_warm_cache_runs_the_kernels(tmp_path):
    # tests/conftest.py compiled every kernel into the session's cache before any test.
    out = probe(tmp_path, start=True)
    assert out == {
        "setting": "auto",
        "enabled": True,
        "ready": True,
        "first": False,  # nothing to compile
        "second": False,
    }


def test_explicit_settings_never_start_a_background_compile(tmp_path):
    cold = tmp_path / "numba"
    cold.mkdir()
    on = probe(tmp_path, jit="1", cache=cold, start=True)
    assert on["setting"] == "1" and on["enabled"] and not on["ready"]
    assert not on["first"] and not on["second"]
    off = probe(tmp_path, jit="0", cache=cold, start=True)
    assert off["setting"] == "0" and not off["enabled"]
    assert not off["first"] and not off["second"]
    assert probe(tmp_path, jit="banana", cache=cold)["setting"] == "auto"


def test_child_processes_run_this_copy_of_the_package_whatever_the_working_directory(tmp_path):
    # A folder holding another "projservo_drake" (here one that cannot be imported) is the
    # working directory: the warm-up's children, a sweep's workers and its one-run processes
    # still import the parent's copy (python -c / -m would put the folder first on sys.path).
    from projservo_drake import batch

    decoy = tmp_path / "projservo_drake"
    decoy.mkdir()
    (decoy / "__init__.py").write_text("raise ImportError('the decoy copy was imported')\n")
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    probe = "import projservo_drake; print(projservo_drake.__file__)"
    for cmd in (
        _jit.child_command(probe),
        batch.module_command("projservo_drake.cli") + ["--version"],
    ):
        r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr[-2000:]
        assert "decoy" not in r.stdout + r.stderr
    ours = subprocess.run(
        _jit.child_command(probe), cwd=tmp_path, env=env, capture_output=True, text=True
    ).stdout.strip()
    assert ours == str(REPO / "projservo_drake" / "__init__.py")
    # (and the plain form does pick the decoy: the test can tell the two apart)
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True)
    assert r.returncode != 0


def test_the_cache_stamp_belongs_to_one_copy_of_the_package(monkeypatch, tmp_path):
    # numba keys its cache folder by the sources' path: the same sources elsewhere (another
    # checkout) must not read this copy's stamp as theirs.
    here = _jit._stamp_paths()
    copies = []
    for f in _jit._kernel_sources():
        c = tmp_path / f.parent.name / f.name
        c.parent.mkdir(exist_ok=True)
        c.write_bytes(f.read_bytes())
        copies.append(c)
    monkeypatch.setattr(_jit, "_kernel_sources", lambda: copies)
    assert [p.name for p in _jit._stamp_paths()] != [p.name for p in here]
