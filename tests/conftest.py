import os
import signal

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

# A suite started as a background job (`cmd &` in a script) inherits SIGINT ignored (POSIX), and
# so would every run it starts: the tests that send SIGINT need Python's Ctrl-C back.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
