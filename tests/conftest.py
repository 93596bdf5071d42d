import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def rig():
    from pncli.plant.params import load_rig
    return load_rig()


@pytest.fixture(scope="session")
def geometry(rig):
    from pncli.kinematics import StewartGeometry
    return StewartGeometry(rig.geometry, rig.cylinder.stroke_m)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
