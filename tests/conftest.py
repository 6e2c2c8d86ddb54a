# The plugin must be imported before any detectron2 submodule that needs detectron2._C
# (see detic_memory/compat.py); importing it here makes every test module safe.
import pytest
import torch

import detic_memory  # noqa: F401

import helpers


def pytest_collection_modifyitems(config, items):
    """Without CUDA, the tests marked ``cuda`` (CUDA against CPU, tests/bench/test_cuda.py) are deselected, not skipped:
    pytest's summary counts them as deselected. tools/check_device.sh runs them where CUDA is."""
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
    return helpers.generate_tiny_datasets(tmp_path_factory.mktemp("tiny_datasets"))


@pytest.fixture(scope="session")
def tiny_clip(tmp_path_factory):
    """A small random CLIP model's weights file (helpers.write_tiny_clip), read by the same loader as real weights."""
    return helpers.write_tiny_clip(str(tmp_path_factory.mktemp("clip") / "tiny_clip.pt"))
