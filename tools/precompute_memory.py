#!/usr/bin/env python
"""Pre-compute the training scenes' memory with the base detector (the paper's training recipe, Section V.A).

    python tools/precompute_memory.py \
        --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml \
        MODEL.WEIGHTS output/synthetic/base/model_final.pth

The config is the memory config you will train (its memory type, tau_s and cell size decide what is written);
MODEL.WEIGHTS are the base detector's weights. The scenes of DATASETS.TRAIN (or --datasets) are walked in order,
memory persisting over each scene's episodes, and every scene's final memory is saved to --output (default
MODEL.MEMORY.PRECOMPUTED_PATH, else OUTPUT_DIR/precomputed_memory.pth), which training then reads.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import detic_memory  # noqa: E402,F401  (first: makes the python-only detectron2 importable)
from detectron2.checkpoint import DetectionCheckpointer  # noqa: E402
from detectron2.utils.logger import setup_logger  # noqa: E402

from detic_memory.config import memory_enabled  # noqa: E402
from detic_memory.engine import EmbodiedTrainer, load_config, precompute_memory  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config-file", required=True, metavar="FILE")
    parser.add_argument("--output", default="", help="memory file to write")
    parser.add_argument("--datasets", nargs="+", default=None, help="datasets to walk (default DATASETS.TRAIN)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("opts", nargs=argparse.REMAINDER, help="KEY VALUE config overrides")
    args = parser.parse_args(argv)
    setup_logger(name="detic_memory")
    cfg = load_config(args.config_file, args.opts)
    # MODEL.MEMORY.PRECOMPUTED_PATH names the file training will read: the one written here.
    output = args.output or cfg.MODEL.MEMORY.PRECOMPUTED_PATH or os.path.join(cfg.OUTPUT_DIR, "precomputed_memory.pth")
    if not memory_enabled(cfg):
        parser.error(f"{args.config_file}: MODEL.MEMORY.ENABLED is False; use the memory config you will train")
    if not cfg.MODEL.WEIGHTS:
        parser.error("MODEL.WEIGHTS is empty: give the base detector's checkpoint")
    model = EmbodiedTrainer.build_model(cfg)
    DetectionCheckpointer(model).load(cfg.MODEL.WEIGHTS)
    stats = precompute_memory(cfg, model, args.datasets or list(cfg.DATASETS.TRAIN), output,
                              progress=not args.no_progress)
    print(json.dumps(stats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
