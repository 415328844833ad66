"""Shared pytest options and test hygiene."""

import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--gphoto2-camera", default=None, metavar="NAME",
                     help="run the python-gphoto2 hardware tests against the camera whose model contains NAME")


@pytest.fixture(autouse=True)
def _environment_restored():
    """Each test starts from the session's environment: an in-process Dask cluster (the batch tests)
    sets ``MALLOC_TRIM_THRESHOLD_``, ``OMP_NUM_THREADS``, ``PYTHONHASHSEED`` and more in ``os.environ``,
    and every later test's child processes would inherit them."""
    saved = dict(os.environ)
    yield
    if dict(os.environ) != saved:
        os.environ.clear()
        os.environ.update(saved)
