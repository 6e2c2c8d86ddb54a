#!/usr/bin/env python
r"""Train and evaluate embodied detectors, Detectron2 style.

    # base detector (memory off), then the same detector with implicit object memory:
    python tools/train_net.py --config-file configs/synthetic/Detic-C2_R18_Synthetic.yaml
    python tools/precompute_memory.py --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml \
        MODEL.WEIGHTS output/synthetic/base/model_final.pth
    python tools/train_net.py --config-file configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml \
        MODEL.WEIGHTS output/synthetic/base/model_final.pth \
        MODEL.MEMORY.PRECOMPUTED_PATH output/synthetic/implicit_object/precomputed_memory.pth
    # evaluation only (the protocol from TEST.MEMORY_PROTOCOL: scene | episode | scene_x2):
    python tools/train_net.py --config-file ... --eval-only MODEL.WEIGHTS path/to/model.pth
    # exact resumption: the whole state saved every 250 iterations; the same command, run again after a stop,
    # goes on from it and ends with the weights of a run never stopped, bit for bit
    python tools/train_net.py --config-file ... --resume-every 250

``--resume`` is Detectron2's: the last checkpoint's weights, optimizer, scheduler and iteration, but other random
draws and episodes than the stopped run's. ``--resume-every N`` (one process, ``DATALOADER.NUM_WORKERS`` 0) saves
everything a step depends on instead (:mod:`detic_memory.engine.resume`) and resumes from it only when the config is
the same. ``--num-gpus N`` starts N workers per machine: GPUs with NCCL when CUDA is there, CPU processes with gloo
otherwise. ``--num-machines``, ``--machine-rank`` and ``--dist-url`` as in Detectron2.
Evaluation writes OUTPUT_DIR/results.json; tools/select_checkpoint.py picks a checkpoint by the paper's rule.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import detic_memory  # noqa: E402,F401  (first: registers the plugin, quiets Detectron2's import)

# isort: split
from detectron2.checkpoint import DetectionCheckpointer  # noqa: E402
from detectron2.engine import default_argument_parser  # noqa: E402
from detectron2.utils import comm  # noqa: E402

from detic_memory.engine import EmbodiedTrainer, launch, setup  # noqa: E402
from detic_memory.engine.resume import resumable  # noqa: E402
from detic_memory.engine.trainer import train_in_process  # noqa: E402


def main(args):
    cfg = setup(args)
    if args.eval_only:
        model = EmbodiedTrainer.build_model(cfg)
        DetectionCheckpointer(model, save_dir=cfg.OUTPUT_DIR).resume_or_load(cfg.MODEL.WEIGHTS, resume=args.resume)
        results = EmbodiedTrainer.test(cfg, model)
        comm.synchronize()
        return results
    if args.resume_every > 0:
        why_not = resumable(cfg)
        if why_not:
            raise SystemExit(f"--resume-every {args.resume_every}: this training cannot be resumed exactly: {why_not}")
        if args.resume:
            raise SystemExit("--resume-every resumes from its own saved state; leave out --resume")
        train_in_process(cfg, "train", resume_every=args.resume_every)
        return None
    trainer = EmbodiedTrainer(cfg)
    trainer.resume_or_load(resume=args.resume)
    return trainer.train()


def argument_parser():
    parser = default_argument_parser()
    parser.description = __doc__  # its examples, as written (Detectron2's parser keeps the line breaks)
    parser.add_argument("--resume-every", type=int, default=0, metavar="N",
                        help="save the whole training state every N iterations and go on exactly from the one "
                             "OUTPUT_DIR holds for this config (one process; 0: off)")
    return parser


def command_line(argv):
    args = argument_parser().parse_args(argv)
    print("Command Line Args:", args)
    launch(main, args.num_gpus, num_machines=args.num_machines, machine_rank=args.machine_rank,
           dist_url=args.dist_url, args=(args,))


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(command_line))
