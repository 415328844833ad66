"""Shared pytest options."""


def pytest_addoption(parser):
    parser.addoption("--gphoto2-camera", default=None, metavar="NAME",
                     help="run the python-gphoto2 hardware tests against the camera whose model contains NAME")
