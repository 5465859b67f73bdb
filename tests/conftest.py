import os

import pytest

import isoflow

os.environ.setdefault("ISOFLOW_ARCH", "cpu")
isoflow.init(os.environ["ISOFLOW_ARCH"])


@pytest.fixture
def stage():
    return isoflow.Stage()
