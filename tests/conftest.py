# The plugin must be imported before any detectron2 submodule that needs detectron2._C (see detic_memory/compat.py):
# pytest_configure imports it before any test module is collected.
import os

import pytest


def pytest_configure(config):
    """Import the plugin before any test module (and so before any detectron2 submodule; see
    detic_memory/compat.py), except in pytest-xdist's controller, which runs no test: its workers do."""
    if getattr(config.option, "numprocesses", None) and not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    import torch

    import detic_memory  # noqa: F401

    if os.environ.get("PYTEST_XDIST_WORKER"):
        # `make test-fast` runs two pytest-xdist workers on the machine's cores: each one computes on one thread
        # (and so does any process it starts), else the two would share the cores with twice as many threads.
        os.environ["OMP_NUM_THREADS"] = "1"
        torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items):
    """Without CUDA, the tests marked ``cuda`` (CUDA against CPU, tests/bench/test_cuda.py) are deselected, not skipped:
    pytest's summary counts them as deselected. tools/check_device.sh runs them where CUDA is."""
    import torch

    if torch.cuda.is_available():
        return
    cuda = [item for item in items if item.get_closest_marker("cuda") is not None]
    if cuda:
        config.hook.pytest_deselected(items=cuda)
        items[:] = [item for item in items if item.get_closest_marker("cuda") is None]


@pytest.fixture(scope="session")
def tiny_datasets(tmp_path_factory):
    """The root of helpers.generate_tiny_datasets (registered as helpers.TINY_TRAIN and helpers.TINY_VAL); also a
    DETIC_MEMORY_DATASETS root, where they are embodied_synthetic_train and embodied_synthetic_val."""
    import helpers

    return helpers.generate_tiny_datasets(tmp_path_factory.mktemp("tiny_datasets"))


@pytest.fixture(scope="session")
def tiny_clip(tmp_path_factory):
    """A small random CLIP model's weights file (helpers.write_tiny_clip), read by the same loader as real weights."""
    import helpers

    return helpers.write_tiny_clip(str(tmp_path_factory.mktemp("clip") / "tiny_clip.pt"))
