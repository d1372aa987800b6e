"""Session-wide test settings: no network for Drake, one model cache per run, kernels compiled
once."""

import os

import pytest
from hypothesis import settings

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("MPLBACKEND", "Agg")
# The suite compiles the kernels once (below) and runs them, in this process and in the
# subprocesses it starts; PROJSERVO_JIT=0 in the environment still runs it on the reference.
os.environ.setdefault("PROJSERVO_JIT", "1")
# As the package's compiling children (projective._jit._child_env): numba's error messages,
# which it builds for every typing template it tries, without colorama's markup.
os.environ.setdefault("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", "1")

# Property tests draw fresh examples on a developer's machine; under CI (the
# variable .ci/run sets) they draw the same examples every run, so that a
# stop's CI result depends on the code, not on the day's seeds.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="session", autouse=True)
def _model_cache(tmp_path_factory):
    """Identified models are cached in a fresh folder shared by the whole session."""
    old = os.environ.get("PROJSERVO_CACHE")
    os.environ["PROJSERVO_CACHE"] = str(tmp_path_factory.mktemp("model_cache"))
    yield
    if old is None:
        os.environ.pop("PROJSERVO_CACHE", None)
    else:
        os.environ["PROJSERVO_CACHE"] = old


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels():
    """Compile the control loop's kernels (or load numba's cache) once, before any test: the
    simulations that tests start as subprocesses then all load the cache instead of compiling
    side by side (two processes compile them on a cold cache). Nothing to do with
    PROJSERVO_JIT=0."""
    from projservo_drake.projective import _jit

    if _jit.ENABLED:
        from projservo_drake.control.kernels_warm_up import warm_up

        warm_up(processes=2)
