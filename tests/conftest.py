"""Fixtures shared by the whole suite: the device the tests compute on (paths and skip markers: tests/support).

``pytest --device cuda`` runs every test that takes the ``device`` fixture on the GPU (the torch path, which is
the GPU path); the default is the CPU. ``-m pipeline`` selects the end-to-end tests (CI runs them a second time
with ``FRONTEND_EVAL_NATIVE=0``).
"""

from __future__ import annotations

import pytest
import torch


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
def street5(tmp_path_factory):
    """A 5-frame synthetic street at 128x416, seed 3 (depth ground truth, exact poses), rendered once for the suite:
    the dataset root the pseudo-label and multiview tests sweep."""
    from frontend_eval.datasets import synthetic

    root = tmp_path_factory.mktemp("street5")
    synthetic.generate("street", root, frames=5, seed=3, height=128, width=416)
    return root


@pytest.fixture(scope="module")
def one_torch_thread():
    """torch on one thread for a module's tests (tiny convolutions run fastest so, and stay fast on a busy 2-core
    machine); the thread count is restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
