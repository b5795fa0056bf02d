"""Shared fixtures. Tests run on the CPU backend."""

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
# hypothesis' storage (example database, constants cache) under tests/, not the repo's top level;
# it is read lazily, so setting it here, before any test runs, is enough
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(Path(__file__).resolve().parent / ".hypothesis"))

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("JAXTRACK_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` (or $JAXTRACK_SHARED); skips the test when it is absent."""
    if not SHARED.is_dir():
        pytest.skip(f"shared data directory {SHARED} is absent (set JAXTRACK_SHARED to point at it)")
    return SHARED


def shared_path(*parts) -> Path:
    """A path under ../shared, skipping the calling test when it does not exist."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} is absent: this test needs the project's shared data")
    return p


def paper_method():
    """``(config overrides, Params)`` of the paper's method (``configs/paper.yaml``'s gating,
    merge handling and parameters): what the fixed-gate tests and the numpy reference
    pipeline (which implements the paper's gates only) are written against."""
    from jaxtrack.config import load_config

    s = load_config("paper")
    return dict(gating="fixed", split_merges=False), s.params


PAPER_CONFIG, PAPER_PARAMS = paper_method()
