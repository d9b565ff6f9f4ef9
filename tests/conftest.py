"""Fixtures shared by the whole suite: where ``../shared`` lies (once), and the device the tests compute on.

``pytest --device cuda`` runs every test that takes the ``device`` fixture on the GPU (the torch path, which is
the GPU path); the default is the CPU. Data under ``../shared`` is optional: tests that need it skip, naming what
is missing (a user's clone has no ``../shared``).
"""

from __future__ import annotations

import pytest
import torch

from tests.support import SHARED


def pytest_addoption(parser):
    parser.addoption("--device", default="cpu", help="torch device the front-end tests compute on (cpu, cuda, cuda:1)")


@pytest.fixture(scope="session")
def device(request) -> torch.device:
    """The torch device given by ``--device`` (skips when it is a CUDA device and none is present)."""
    dev = torch.device(request.config.getoption("--device"))
    if dev.type == "cuda" and not torch.cuda.is_available():
        pytest.skip(f"--device {dev} given but torch sees no CUDA device")
    return dev


@pytest.fixture(scope="session")
def shared():
    """The ``../shared`` folder beside this checkout (skips when it is absent)."""
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} not found: ../shared is not beside this clone")
    return SHARED
