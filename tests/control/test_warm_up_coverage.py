"""The warm-up compiles what the control loop runs: after ``warm_up()``, simulating the loop
compiles no kernel version (numba signature) that the warm-up did not.

numba compiles a kernel anew for every distinct argument type, and an array's type holds its
dtype, layout and read-only flag: a read-only goal image, a Fortran-ordered pose from Drake or a
sliced view passed where the warm-up passed a plain array is a second compile of seconds in the
middle of the first run (and a kernel that ``cache_complete()`` does not know is missing). The
kernel wrappers normalize their arrays (``_jit.c64``, ``_jit.mask``); this test runs every
built-in law on both arm interfaces in a fresh process and compares the dispatchers'
signatures before and after.
"""

import json
import os
import subprocess
import sys

import pytest

from projservo_drake.projective import _jit
from tests.paths import REPO, ROLL180

PROBE = r"""
import json, sys
from projservo_drake.control.kernels_warm_up import _dispatchers, warm_up
warm_up()
seen = {d.py_func.__name__: set(d.signatures) for d in _dispatchers()}
from pydrake.systems.analysis import Simulator
from projservo_drake import laws
from projservo_drake.diagram import build_closed_loop
from projservo_drake.identify import projective_model_for
from projservo_drake.scenario import load_scenario

new = {}
runs = [("kinematic", law) for law in laws.BUILTIN]
runs += [("dynamic", "direct_two"), ("dynamic", "stacked_pinv")]
for kind, law in runs:
    s = load_scenario(sys.argv[1], overrides=[f"arm_interface.kind={kind}",
                                              f"controller.name={law}"])
    model, _ = projective_model_for(s)
    loop = build_closed_loop(s, projective_model=model)
    sim = Simulator(loop.diagram)
    sim.Initialize()
    sim.AdvanceTo(float(sys.argv[2]))
    for d in _dispatchers():
        extra = set(d.signatures) - seen[d.py_func.__name__]
        if extra:
            new.setdefault(f"{kind}/{law}", []).append(
                [d.py_func.__name__, sorted(str(x) for x in extra)])
            seen[d.py_func.__name__] |= extra
print(json.dumps({"runs": len(runs), "new": new}))
"""


@pytest.mark.skipif(not _jit.ENABLED, reason="PROJSERVO_JIT=0: no kernel is compiled")
def test_the_loop_of_every_builtin_law_compiles_nothing_after_the_warm_up():
    env = dict(os.environ, PYTHONPATH=str(REPO), PROJSERVO_JIT="1")
    r = subprocess.run(
        [sys.executable, "-c", PROBE, ROLL180, "0.3"],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["runs"] == 14
    assert out["new"] == {}, f"kernels compiled in the loop after warm_up(): {out['new']}"


def test_kernel_arguments_are_normalized_to_one_array_type():
    import numpy as np

    a = np.arange(6.0).reshape(2, 3)
    assert _jit.c64(a) is a  # already the kernels' type: no copy
    ro = a.copy()
    ro.flags.writeable = False
    for x in (ro, np.asfortranarray(a), a[:, ::2], a.astype(np.float32), [[0.0, 1.0, 2.0]]):
        y = _jit.c64(x)
        assert y.dtype == np.float64 and y.flags.c_contiguous and y.flags.writeable
        np.testing.assert_array_equal(y, np.asarray(x, dtype=np.float64))
    assert not ro.flags.writeable  # the caller's array is left as it was
    m = np.array([True, False, True])
    assert _jit.mask(m) is m
    m_ro = m.copy()
    m_ro.flags.writeable = False
    for x in (m_ro, np.array([1, 0, 1]), [True, False, True]):
        y = _jit.mask(x)
        assert y.dtype == bool and y.flags.c_contiguous and y.flags.writeable
        np.testing.assert_array_equal(y, m)
