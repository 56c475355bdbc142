# SPDX-License-Identifier: GPL-3.0-or-later
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHARED = os.path.join(os.path.dirname(ROOT), "shared")


@pytest.fixture
def shared_data():
    """Path of ../shared/data (real third-party data, read in place), or a skip saying why."""
    path = os.path.join(SHARED, "data")
    if not os.path.isdir(path):
        pytest.skip(f"real test data not present: {path} is missing (it sits beside the project)")
    return path


@pytest.fixture
def cmu_motion(shared_data):
    """The shared CMU walk (131_01.bvh: start, walk, stop; 120 Hz), read in place."""
    return os.path.join(shared_data, "cmu_bvh", "131_01.bvh")


@pytest.fixture
def meri(shared_data):
    """The shared MVNX fixture (Meri-020.mvnx: MVN 4.2, format 3, full body), read in place."""
    path = os.path.join(shared_data, "mvnx_parser_fixture", "Meri-020.mvnx")
    if not os.path.isfile(path):
        pytest.skip(f"real test data not present: {path} is missing")
    return path


@pytest.fixture(scope="session")
def loa1():
    import microcap
    return microcap.load_skeleton()


def pytest_configure(config):
    config.addinivalue_line("markers", "xdist_group(name): run these tests on one xdist worker")


@pytest.hookimpl(tryfirst=True)  # before xdist reads the marks
def pytest_collection_modifyitems(config, items):
    """scripts/test.sh runs this suite on two workers (pytest-xdist, --dist loadgroup). A module's
    tests that share a module-scoped fixture go to one worker, so the fixture (a simulated take,
    a Slurm cluster) is built once and never twice at the same time."""
    for item in items:
        defs = getattr(item, "_fixtureinfo", None)
        if defs is None:
            continue
        if any(d.scope == "module" for fixture in defs.name2fixturedefs.values() for d in fixture):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
