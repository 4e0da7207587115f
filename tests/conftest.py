"""What every test gets: the process-wide settings a run changes put back after each test, so no test depends on
which tests ran before it.

``ta_torch.experiment.run`` sets torch's thread count (``threads=1`` in the tests' tiny configs) and the seconds
between progress lines (``progress.every_s``) for the whole process; tests that call it in-process (test_app,
test_tensorboard, module fixtures among them) would otherwise leave both to every later test.
"""

from __future__ import annotations

import os

import pytest
import torch

from ta_torch.progress import DEFAULT_EVERY_S, configure

# Under pytest-xdist (``pytest -n auto``) the workers share the machine's cores: each worker's torch gets its share
# of them, so that workers x threads stays at the core count.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    torch.set_num_threads(max(1, torch.get_num_threads() // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))


@pytest.fixture(scope="module", autouse=True)
def restore_threads_after_module():
    """Torch's thread count as the module found it, once its tests and module fixtures are done."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def restore_process_settings():
    """Torch's thread count as the test found it (a module fixture's own choice included) and the default progress
    interval, after each test."""
    threads = torch.get_num_threads()
    yield
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    configure(DEFAULT_EVERY_S)
