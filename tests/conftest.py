import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

import ptcore  # noqa: E402,F401  (chooses MuJoCo's offscreen GL platform before any test imports mujoco)

REPO = Path(__file__).resolve().parents[1]
REFERENCE = Path(os.environ.get("PT_REFERENCE_DATA", REPO.parent / "shared" / "reference-data"))


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    if not REFERENCE.is_dir():
        pytest.skip(f"reference data not found at {REFERENCE} (set PT_REFERENCE_DATA)")
    return REFERENCE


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
