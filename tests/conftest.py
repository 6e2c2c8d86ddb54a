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
