import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

import ptcore  # noqa: E402,F401  (chooses MuJoCo's offscreen GL platform before any test imports mujoco)
from ptcore import PolicyTransport
from ptcore.maps.selection import farthest_points

REPO = Path(__file__).resolve().parents[1]
REFERENCE = Path(os.environ.get("PT_REFERENCE_DATA", REPO.parent / "shared" / "reference-data"))


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    if not REFERENCE.is_dir():
        pytest.skip(f"reference data not found at {REFERENCE} (set PT_REFERENCE_DATA)")
    return REFERENCE


@pytest.fixture
def cleaning_grid_start(reference_dir):
    """The keypoint-selection tests' start on the real cleaning data: the 400-point source grid S, the
    263 demonstration positions X, and the exact GP map fitted on 16 well-spread nodes of S to target_0."""
    src = np.load(reference_dir / "robot" / "cleaning" / "source.npz")
    S, X = src["source_points"], src["demo_position"]
    T = np.load(reference_dir / "robot" / "cleaning" / "target_0.npz")["target_points"]
    start = farthest_points(S, 16)
    return S, X, PolicyTransport(method="gp").fit(S[start], T[start])


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


# Prefect keeps its state out of the user's home during tests (set before prefect is first imported)
os.environ.setdefault("PREFECT_HOME", tempfile.mkdtemp(prefix="pt-prefect-home-"))


@pytest.fixture(scope="session")
def prefect_server():
    """ONE Prefect test server for the whole session (prefect_test_harness); yields its API URL."""
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=180):
        os.environ["PREFECT_API_URL"] = PREFECT_API_URL.value()  # for the commands tests run as subprocesses
        try:
            yield PREFECT_API_URL.value()
        finally:
            os.environ.pop("PREFECT_API_URL", None)
