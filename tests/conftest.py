"""Session-wide test settings: no network for Drake, one model cache per run."""

import os

import pytest

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("MPLBACKEND", "Agg")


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
