# The plugin must be imported before any detectron2 submodule that needs detectron2._C
# (see detic_memory/compat.py); importing it here makes every test module safe.
import detic_memory  # noqa: F401
import pytest

import helpers


@pytest.fixture(scope="session")
def tiny_datasets(tmp_path_factory):
    """The root of helpers.generate_tiny_datasets (registered as helpers.TINY_TRAIN and helpers.TINY_VAL); also a
    DETIC_MEMORY_DATASETS root, where they are embodied_synthetic_train and embodied_synthetic_val."""
    return helpers.generate_tiny_datasets(tmp_path_factory.mktemp("tiny_datasets"))


@pytest.fixture(scope="session")
def tiny_clip(tmp_path_factory):
    """A small random CLIP model's weights file (helpers.write_tiny_clip), read by the same loader as real weights."""
    return helpers.write_tiny_clip(str(tmp_path_factory.mktemp("clip") / "tiny_clip.pt"))
