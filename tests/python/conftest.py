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
