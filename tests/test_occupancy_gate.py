"""MODEL.MEMORY.MIN_OCCUPANCY (and WRITE_REGION) from the config: the gated implicit object memory is built, and what
they cannot do is refused (the gate itself is checked by hand in test_memory_implicit_object.py)."""
import pytest
import torch

from detic_memory import build_model
from tests.test_oracle_write import cfg_with_oracle


def test_the_config_builds_the_gated_memory():
    cfg = cfg_with_oracle("")
    cfg.MODEL.MEMORY.MIN_OCCUPANCY = 0.4
    model = build_model(cfg)
    assert model.memory.min_occupancy == 0.4
    assert model.memory.init_state().aux_fields == {"object_views": torch.float32}
    assert build_model(cfg_with_oracle("")).memory.init_state().aux_fields == {}  # off: the paper's state


@pytest.mark.parametrize("key, memory_type, value, message", [
    ("MIN_OCCUPANCY", "implicit_object", 1.5, r"MIN_OCCUPANCY=1.5 must be in \[0, 1\]"),
    ("MIN_OCCUPANCY", "explicit_object", 0.4, r"MIN_OCCUPANCY=0.4 gates the implicit object memory's read; "
                                              r"MODEL.MEMORY.TYPE='explicit_object' has OCCUPANCY_THRESH"),
    ("MIN_OCCUPANCY", "implicit_pixel", 0.4, r"'implicit_pixel' has no object cells"),
    # (the write region itself is checked by hand in test_detic_models.py)
    ("WRITE_REGION", "implicit_object", "mask", r"WRITE_REGION='mask': expected one of \('auto', 'box'\)"),
    ("WRITE_REGION", "implicit_pixel", "box", r"WRITE_REGION='box' chooses the pixels the object memories write; "
                                              r"MODEL.MEMORY.TYPE='implicit_pixel' writes none per detection"),
])
def test_the_config_refuses_what_the_memory_cannot_do(key, memory_type, value, message):
    cfg = cfg_with_oracle("", zero_shot=True)
    cfg.MODEL.MEMORY.TYPE = memory_type
    cfg.MODEL.MEMORY[key] = value
    with pytest.raises(ValueError, match=message):
        build_model(cfg)
