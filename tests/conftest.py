"""Shared fixtures. Tests run on the CPU backend."""

import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
# XLA's CPU backend compiles the tests' programs with less optimisation: the suite's time is
# mostly compilation (the fused step for each configuration and image size; JAX_LOG_COMPILES=1
# shows each compilation and its time), and these flags cut it
# without changing the HLO under test, only how it is turned into machine code:
#   --xla_backend_optimization_level=0   LLVM at -O0 (one process, no cache: tests/test_tracks.py
#                                        126 -> 98 s, tests/test_pipeline.py 203 -> 168 s);
#   --xla_cpu_use_fusion_emitters=false  fusions through XLA's elemental IR emitter rather than its
#                                        MLIR fusion emitters (on top of level 0: test_tracks.py
#                                        96 -> 58 s, test_pipeline.py 179 -> 91 s; the default
#                                        step at 96x72x4 compiles in 14-17 s instead of 24 s;
#                                        whole suite back to back 1,310 -> 923 s).
# The command line, `jaxtrack bench` and users' programs keep XLA's defaults; a flag already in
# XLA_FLAGS is left as it is, and JAXTRACK_TESTS_XLA_OPT=1 keeps the defaults in the tests too.
# Workers and subprocesses inherit them.
TEST_XLA_FLAGS = {"xla_backend_optimization_level": "0", "xla_cpu_use_fusion_emitters": "false"}
if os.environ.get("JAXTRACK_TESTS_XLA_OPT", "") in ("", "0"):
    _flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = " ".join([_flags] + [f"--{k}={v}" for k, v in TEST_XLA_FLAGS.items()
                                                   if k not in _flags]).strip()
# Compiled programs: the command line keeps them in ~/.cache (jaxtrack.compile_cache); tests
# keep them in one fresh directory per test run instead, made by the run's top process and
# shared by it, its pytest-xdist workers (they inherit the environment) and every `jaxtrack`
# subprocess a test starts (JAXTRACK_COMPILE_CACHE). A program the suite compiles in
# several tests or processes (the fused step of one configuration) is then compiled once
# per run; nothing leaks from one run into the next or from a user's own cache, and the
# directory goes when the run ends (pytest_unconfigure below).
if "PYTEST_XDIST_WORKER" not in os.environ:
    os.environ["JAXTRACK_TESTS_XLA"] = tempfile.mkdtemp(prefix="jaxtrack-tests-xla-")
TEST_COMPILE_CACHE = Path(os.environ["JAXTRACK_TESTS_XLA"])
if os.environ.get("JAXTRACK_NO_COMPILE_CACHE", "") in ("", "0"):
    os.environ["JAXTRACK_COMPILE_CACHE"] = str(TEST_COMPILE_CACHE)
# hypothesis' storage (example database, constants cache) under tests/, not the repo's top level;
# it is read lazily, so setting it here, before any test runs, is enough
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", str(Path(__file__).resolve().parent / ".hypothesis"))

import pytest  # noqa: E402

from jaxtrack import compile_cache  # noqa: E402

compile_cache.enable()  # this process too (a no-op under JAXTRACK_NO_COMPILE_CACHE=1)


def pytest_collection_modifyitems(config, items):
    """The files that hold slow tests run first. pytest-xdist hands whole files to the
    workers in collection order (``--dist loadfile --no-loadscope-reorder``, pyproject.toml;
    its default order, by number of tests, put the four notebook tests late), so a slow file
    collected late would run alone at the end while the other workers idle; longest first is
    the classic cure.
    A stable sort: the order within each group (and so each file's own order) is kept."""
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow)


def pytest_unconfigure(config):
    """The run's compilation cache goes when the run ends (in the top process: never in a
    worker, whose siblings may still be reading it)."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        shutil.rmtree(TEST_COMPILE_CACHE, ignore_errors=True)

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


def box_recording(t=24, h=24, w=32, speed=0.6, wrap=None):
    """A host ``Recording``: one camera 2 m above the base looking down at a box (6 x 6 px,
    1.6 m away) moving along x by ``speed`` px per frame (back to the start every ``wrap``
    frames); depth rendered analytically, 0 elsewhere (no return)."""
    import numpy as np

    from jaxtrack.cameras import look_at
    from jaxtrack.dataset import Recording

    fx = 20.0
    intr = np.array([[fx, fx, (w - 1) / 2, (h - 1) / 2]], np.float32)
    ext = look_at([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], up=(0, 1, 0))[None]
    v, u = np.mgrid[0:h, 0:w]
    depth = np.zeros((t, 1, h, w), np.float32)
    for k in range(t):
        box = (np.abs(u - (6 + speed * (k % wrap if wrap else k))) < 3) & (np.abs(v - h / 2) < 3)
        depth[k, 0] = np.where(box, 1.6, 0.0)
    return Recording(stamps=np.arange(t) / 45.0, joint_names=("j1",), joints=np.zeros((t, 1), np.float32),
                     depth=depth, intrinsics=intr, extrinsics=ext, camera_frames=("cam",), base_frame="base_link",
                     start_ns=1_000_000_000)


def small_scenario(name, size, **top):
    """Scenario ``name`` of ``configs/scenarios`` with images of ``size`` (width, height) and
    top-level keys replaced by ``top`` (the rig's fields of view are kept)."""
    from jaxtrack.sim import parse_scenario
    from jaxtrack.sim.scenarios import _read_yaml, scenario_path

    path = scenario_path(name)
    data = _read_yaml(path)
    data["cameras"] = dict(data["cameras"], width=size[0], height=size[1])
    data.update(top)
    sc = parse_scenario(data, where=f"{path}: ", name=name)
    sc.source = str(path)
    return sc
