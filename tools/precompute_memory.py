#!/usr/bin/env python
r"""Pre-compute the training scenes' memory with the base detector (the paper's training recipe, Section V.A).

    python tools/precompute_memory.py \
        --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml \
        MODEL.WEIGHTS output/synthetic/base/model_final.pth

The config is the memory config you will train (its memory type, tau_s and cell size decide what is written);
MODEL.WEIGHTS are the base detector's weights. The scenes of DATASETS.TRAIN (or --datasets) are walked in order,
memory persisting over each scene's episodes, and every scene's final memory is saved to --output (default
MODEL.MEMORY.PRECOMPUTED_PATH, else OUTPUT_DIR/precomputed_memory.pth), which training then reads.

``--num-gpus N`` splits the scenes among N workers per machine (GPUs with NCCL when CUDA has N of them, CPU
processes with gloo otherwise; ``--num-machines``, ``--machine-rank`` and ``--dist-url`` as in Detectron2): each
walks its own whole scenes and writes a shard beside --output, and rank 0 merges the shards into --output, the same
file one process writes. With several machines, --output must be in a folder that every machine sees. A failed
worker fails the run (exit status 1, the worker's error on stderr) and leaves --output as it was.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import detic_memory  # noqa: E402,F401  (first: registers the plugin, quiets Detectron2's import)

# isort: split
from detectron2.checkpoint import DetectionCheckpointer  # noqa: E402
from detectron2.utils import comm  # noqa: E402
from detectron2.utils.logger import setup_logger  # noqa: E402
from torch.multiprocessing.spawn import ProcessException  # noqa: E402

from detic_memory.config import load_config  # noqa: E402
from detic_memory.engine import EmbodiedTrainer, launch, precompute_memory  # noqa: E402
from detic_memory.engine.precompute import shard_path  # noqa: E402
from detic_memory.modeling import memory_enabled  # noqa: E402


def output_path(cfg, output=""):
    """--output, else MODEL.MEMORY.PRECOMPUTED_PATH (the file training will read), else OUTPUT_DIR's default."""
    return output or cfg.MODEL.MEMORY.PRECOMPUTED_PATH or os.path.join(cfg.OUTPUT_DIR, "precomputed_memory.pth")


def file_state(path):
    """(modification time in ns, size) of the file at ``path``, None if there is none: what tells a written file."""
    try:
        stat = os.stat(path)
    except FileNotFoundError:
        return None
    return stat.st_mtime_ns, stat.st_size


def worker(config_file, opts, output, datasets, progress):
    """One worker's part (every worker runs it): build the model, load the base weights, walk its scenes."""
    if comm.get_world_size() > 1:  # a spawned worker (one process: main's logger is set up already)
        setup_logger(name="detic_memory", distributed_rank=comm.get_rank())
    cfg = load_config(config_file, opts)
    model = EmbodiedTrainer.build_model(cfg)
    DetectionCheckpointer(model).load(cfg.MODEL.WEIGHTS)
    stats = precompute_memory(cfg, model, datasets or list(cfg.DATASETS.TRAIN), output, progress=progress)
    if comm.is_main_process():
        print(json.dumps(stats), flush=True)
    return stats


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config-file", required=True, metavar="FILE")
    parser.add_argument("--output", default="", help="memory file to write")
    parser.add_argument("--datasets", nargs="+", default=None, help="datasets to walk (default DATASETS.TRAIN)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--num-gpus", type=int, default=1, help="workers per machine (GPUs, or CPU processes)")
    parser.add_argument("--num-machines", type=int, default=1)
    parser.add_argument("--machine-rank", type=int, default=0, help="this machine's rank in [0, --num-machines)")
    parser.add_argument("--dist-url", default="auto",
                        help="the workers' rendezvous (tcp://HOST:PORT or file://PATH); 'auto': a free local port")
    parser.add_argument("opts", nargs=argparse.REMAINDER, help="KEY VALUE config overrides")
    args = parser.parse_args(argv)
    setup_logger(name="detic_memory")
    cfg = load_config(args.config_file, args.opts)
    output = output_path(cfg, args.output)
    if not memory_enabled(cfg):
        parser.error(f"{args.config_file}: MODEL.MEMORY.ENABLED is False; use the memory config you will train")
    if not cfg.MODEL.WEIGHTS:
        parser.error("MODEL.WEIGHTS is empty: give the base detector's checkpoint")
    if args.num_gpus < 1 or args.num_machines < 1:
        parser.error("--num-gpus and --num-machines must be at least 1")
    if args.num_machines > 1 and args.dist_url == "auto":
        parser.error("--dist-url auto picks a port on this machine: with several machines give a URL they all reach "
                     "(tcp://HOST:PORT)")
    world = args.num_gpus * args.num_machines
    job = (args.config_file, list(args.opts), output, args.datasets, not args.no_progress)
    before = file_state(output)
    try:
        launch(worker, args.num_gpus, num_machines=args.num_machines, machine_rank=args.machine_rank,
               dist_url=args.dist_url, args=job)
    except ProcessException as e:
        for rank in range(world):  # the shards the other workers wrote (those this machine sees)
            if os.path.isfile(shard_path(output, rank, world)):
                os.remove(shard_path(output, rank, world))
        if file_state(output) != before:  # rank 0 merges only once every shard is written: the file is whole
            outcome = f"{output} was written, every worker's scenes merged, before the worker failed"
        else:
            outcome = f"{output} was not written (left as it was)"
        print(f"precompute_memory.py: worker {e.error_index} of {args.num_gpus} on this machine failed; {outcome}. "
              f"The worker's error:\n{e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
