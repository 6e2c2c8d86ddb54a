"""``make demo`` (``tools/demo.py``): a base detector and the same detector with implicit object memory, side by side, on the
embedded synthetic benchmark. Everything runs here, on CPU, with the project's own training code:

1. generates small synthetic splits (cached under ``datasets/synthetic/demo_*``): training scenes, an
   in-distribution test scene and an out-of-distribution (OOD: other textures, lighting and layouts) scene;
2. trains the CPU-sized DETIC-style base detector from scratch
   (``configs/synthetic/Detic-C2_R18_Synthetic.yaml``: CenterNet2 R18-FPN, zero-shot CLIP classifier) for
   ``--base-iters`` + ``--memory-iters`` iterations, its learning rate divided by 10 after ``--base-iters``;
3. pre-computes the training scenes' memory with the base detector as it was at ``--base-iters``
   (``tools/precompute_memory.py``'s code);
4. fine-tunes that checkpoint with implicit object memory for ``--memory-iters`` iterations
   (``configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml``, tau_s 0.3, all layers at the base
   run's final learning rate, with ``--memory-weight`` lambda: 1, the value chosen on validation scenes by
   ``tools/run_experiments.py main`` -- the paper's 5 did worse there, see docs/results.md), so both models of the
   table have trained equally long;
5. evaluates both on the test and OOD scenes, memory persisting over each scene's episodes (the paper's protocol;
   the memory model is also scored with memory reset every episode), prints the AP50 table and the per-frame
   time of each model;
6. writes detection overlays (ground truth | base | with memory) and the memory drawn as a semantic map
   (Section VI), next to a map built from ground truth, under ``output/demo/``.

The same steps with the command-line tools are printed at the end. Logs: ``output/demo/log.txt``.

torch runs on ``--threads`` CPU threads (default 2), set before any torch work, whatever the number of cores: the
summation order of its kernels, and so the trained weights and the table, follow the thread count, so a machine
with one core or with 64 prints the same table (the time per frame differs).
"""
import argparse
import json
import os
import statistics
import time
import warnings

# Deprecation notices of torch that detectron2 0.6 / CenterNet2 trigger; the demo's terminal shows results only.
warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.* is deprecated")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from detectron2.checkpoint import DetectionCheckpointer  # noqa: E402
from detectron2.data import DatasetCatalog, MetadataCatalog  # noqa: E402
from tqdm import tqdm  # noqa: E402

from detic_memory.config import load_config
from detic_memory.data import build_embodied_test_loader, register_all_embodied_synthetic  # noqa: E402
from detic_memory.data.format import decode_segmentation, read_depth, read_rgb  # noqa: E402
from detic_memory.engine import EmbodiedTrainer, evaluation_memory, precompute_memory, train_in_process
from detic_memory.engine.logs import log_to_file  # noqa: E402
from detic_memory.evaluation import EmbodiedAP50Evaluator  # noqa: E402
from detic_memory.io import atomic_write  # noqa: E402
from detic_memory.maps.semantic_map import cell_classes
from detic_memory.memory import ImplicitObjectMemory, ObjectObservations  # noqa: E402
from detic_memory.modeling.object_embeddings import last_box_stage  # noqa: E402
from detic_memory.paths import PROJECT_ROOT as REPO  # noqa: E402
from detic_memory.visualization import draw_boxes, draw_instances, legend, map_picture

from .synthetic.generate import generate_split_cached  # noqa: E402

BASE_CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic.yaml")
MEMORY_CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
DEFAULT_THREADS = 2
# read by the processes a run may start (detic_memory's launcher and tools keep OMP_NUM_THREADS when it is set)
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
# name -> (generator split, scenes, seed offset)
SPLITS = {"train": ("train", None, 0), "test": ("test", 2, 1000), "ood": ("ood", 2, 2000)}


def fix_threads(threads):
    """torch's intra-op threads set to ``threads`` here and, through the environment, in any process started from
    here. DataLoader workers (none at the configs' DATALOADER.NUM_WORKERS 0) run one thread each: torch sets that."""
    if threads < 1:
        raise SystemExit(f"--threads must be at least 1, got {threads}")
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    torch.set_num_threads(threads)


def make_splits(args):
    names = {}
    for name, (split, scenes, seed_offset) in SPLITS.items():
        folder = os.path.join(REPO, "datasets", "synthetic", f"demo_{name}")
        scenes = scenes or args.train_scenes
        print(f"[demo] the synthetic {name} split {os.path.relpath(folder, REPO)}")
        if not generate_split_cached(folder, split, scenes, args.episodes, args.frames, (args.width, args.height),
                                     args.seed + seed_offset):
            print("[demo]   (cached)")
        names[name] = f"embodied_synthetic_demo_{name}"
    register_all_embodied_synthetic(os.path.join(REPO, "datasets"))
    return names


def common_opts(args, datasets, output_dir, iterations, steps=(), checkpoint_period=10 ** 9):
    size = ["INPUT.MIN_SIZE_TRAIN", f"({args.height},)", "INPUT.MAX_SIZE_TRAIN", str(args.width),
            "INPUT.MIN_SIZE_TEST", str(args.height), "INPUT.MAX_SIZE_TEST", str(args.width)]
    return size + ["DATASETS.TRAIN", f"('{datasets['train']}',)", "DATASETS.TEST", "()", "TEST.EVAL_PERIOD", "0",
                   "SOLVER.MAX_ITER", str(iterations), "SOLVER.STEPS", str(tuple(steps)),
                   "SOLVER.CHECKPOINT_PERIOD", str(checkpoint_period), "SEED", str(args.seed), "OUTPUT_DIR", output_dir,
                   "MODEL.DEVICE", "cuda" if torch.cuda.is_available() else "cpu"]


def train(config_file, opts, description):
    cfg = load_config(config_file, opts)
    model, seconds = train_in_process(cfg, description)
    return cfg, model, seconds


def ground_truth_map(dataset, scene_id, memory_like, class_embeddings):
    """Scene ``scene_id`` as the memory would hold it with perfect detections: its ground-truth masks written
    with the text embedding of their class (the reference picture beside the detector's memory)."""
    memory = ImplicitObjectMemory(feature_dim=class_embeddings.shape[1], cell_size=memory_like.cell_size,
                                  up_axis=memory_like.up_axis, max_depth=memory_like.max_depth, score_thresh=0.0)
    state = memory.init_state()
    for d in (d for d in DatasetCatalog.get(dataset) if d["scene_id"] == scene_id):
        depth = torch.from_numpy(read_depth(d["depth_file_name"], d["depth_scale"]))
        anns = d["annotations"]
        if not anns:
            masks = torch.zeros(0, d["height"], d["width"], dtype=torch.bool)
        else:
            masks = torch.stack([torch.from_numpy(decode_segmentation(a["segmentation"], d["height"], d["width"])
                                                  .astype(bool)) for a in anns])
        labels = torch.tensor([a["category_id"] for a in anns], dtype=torch.long)
        obs = ObjectObservations(features=class_embeddings[labels], scores=torch.ones(len(labels)), masks=masks)
        memory.write([state], depth[None], torch.tensor(d["intrinsics"])[None].float(),
                     torch.tensor(d["pose"])[None].float(), [obs])
    return state


def evaluate(model, cfg, dataset, protocol, output_dir, keep=()):
    """AP50 of ``model`` on ``dataset`` under ``protocol``; also per-frame times, the kept frames' detections
    and (memory on) the final memory state of the scene."""
    evaluator = EmbodiedAP50Evaluator(dataset, output_dir=output_dir, protocol=protocol, distributed=False)
    evaluator.reset()
    loader = build_embodied_test_loader(cfg, dataset, protocol=protocol)
    times, kept, state, scene_id = [], {}, None, None
    model.eval()
    with evaluation_memory(model) as store, torch.no_grad():
        for batch in tqdm(loader, desc=f"  {dataset[len('embodied_synthetic_demo_'):]:<5} {protocol:<8}",
                          unit="frame", leave=False):
            start = time.perf_counter()
            outputs = model(batch)
            times.append(time.perf_counter() - start)
            evaluator.process(batch, outputs)
            if batch[0]["image_id"] in keep:
                kept[batch[0]["image_id"]] = outputs[0]["instances"].to("cpu")
        if store is not None:
            scene_id = store.stream_ids[-1]
            state = store.get(scene_id)
    result = evaluator.evaluate()["bbox"]
    return result["AP50"], statistics.median(times[1:] or times), kept, (scene_id, state)


def overlay_rows(dataset, frames, names, base_kept, memory_kept, min_score):
    rows = []
    by_id = {d["image_id"]: d for d in DatasetCatalog.get(dataset)}
    for image_id in frames:
        d = by_id[image_id]
        rgb = read_rgb(d["file_name"])
        gt = [a["bbox"] for a in d["annotations"]]
        gt = [[x, y, x + w, y + h] for x, y, w, h in gt]
        panels = [draw_boxes(rgb, gt, [a["category_id"] for a in d["annotations"]], names, title="ground truth")]
        for title, kept in (("base", base_kept), ("with memory", memory_kept)):
            panels.append(draw_instances(rgb, kept[image_id], names, min_score=min_score,
                                         title=f"{title} (score>={min_score})"))
        rows.append(np.concatenate(panels, axis=1))
    return np.concatenate(rows, axis=0)


def main(argv=None):
    parser = argparse.ArgumentParser(description="make demo: base vs implicit object memory on synthetic scenes")
    parser.add_argument("--train-scenes", type=int, default=8)
    parser.add_argument("--episodes", type=int, default=5, help="episodes per scene")
    parser.add_argument("--frames", type=int, default=10, help="frames per episode")
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--base-iters", type=int, default=650,
                        help="iterations of the base detector before the memory fine-tuning starts from it")
    parser.add_argument("--memory-iters", type=int, default=150,
                        help="iterations of fine-tuning with memory; the base detector of the table trains as many "
                             "more without memory, so both have seen the same number of iterations")
    parser.add_argument("--memory-weight", type=float, default=1.0,
                        help="lambda of Eq. 8 (default 1: chosen on validation scenes in docs/results.md; the paper: 5)")
    parser.add_argument("--normalize-object-features", action=argparse.BooleanOptionalAction, default=False,
                        help="MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES: write each z_o L2-normalised")
    parser.add_argument("--score-thresh", type=float, default=0.3, help="tau_s of Eq. 4 (the paper: 0.3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", default=os.path.join(REPO, "output", "demo"))
    parser.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                        help="torch's CPU threads, also for the processes the demo starts (default %(default)s): "
                             "fixed so that the table is the same whatever the machine's number of cores; "
                             "another count sums in another order and trains slightly other weights")
    args = parser.parse_args(argv)
    fix_threads(args.threads)
    start = time.time()
    os.makedirs(args.output, exist_ok=True)
    log_to_file(os.path.join(args.output, "log.txt"))
    torch.manual_seed(args.seed)

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"[demo] torch on {torch.get_num_threads()} CPU threads (--threads), {cores} cores available")
    print("[demo] 1/6 synthetic data")
    datasets = make_splits(args)
    names = list(MetadataCatalog.get(datasets["test"]).thing_classes)

    base_dir = os.path.join(args.output, "base")
    memory_dir = os.path.join(args.output, "implicit_object")
    total = args.base_iters + args.memory_iters
    print(f"[demo] 2/6 training the base detector ({total} iterations of 2 episodes x 2 frames; the memory "
          f"fine-tuning starts from iteration {args.base_iters})")
    base_cfg, base_model, base_seconds = train(
        BASE_CONFIG, common_opts(args, datasets, base_dir, total, steps=(args.base_iters,),
                                 checkpoint_period=args.base_iters), "  base")
    base_weights = os.path.join(base_dir, f"model_{args.base_iters - 1:07d}.pth")

    print("[demo] 3/6 pre-computing the training scenes' memory with the base detector")
    memory_file = os.path.join(memory_dir, "precomputed_memory.pth")
    recipe = ["MODEL.MEMORY.WEIGHT", str(float(args.memory_weight)),  # floats stay floats for yacs ("1.0", not "1")
              "MODEL.MEMORY.SCORE_THRESH", str(float(args.score_thresh)),
              "MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES", str(bool(args.normalize_object_features))]
    opts = common_opts(args, datasets, memory_dir, args.memory_iters) + ["MODEL.WEIGHTS", base_weights] + recipe
    pre_cfg = load_config(MEMORY_CONFIG, opts)
    pre_model = EmbodiedTrainer.build_model(pre_cfg)
    DetectionCheckpointer(pre_model).load(base_weights)
    stats = precompute_memory(pre_cfg, pre_model, [datasets["train"]], memory_file)
    del pre_model

    print(f"[demo] 4/6 fine-tuning it with implicit object memory ({args.memory_iters} iterations, "
          f"{' '.join(recipe)})")
    memory_cfg, memory_model, memory_seconds = train(
        MEMORY_CONFIG, opts + ["MODEL.MEMORY.PRECOMPUTED_PATH", memory_file], "  memory")

    print("[demo] 5/6 evaluating (memory persisting over each scene's episodes)")
    table, timing, pictures = [], {}, {}
    for split in ("test", "ood"):
        dataset = datasets[split]
        frames = [d["image_id"] for d in DatasetCatalog.get(dataset)]
        keep = (frames[len(frames) // 2], frames[-1])
        ap_base, t_base, base_kept, _ = evaluate(base_model, base_cfg, dataset, "scene", base_dir, keep)
        ap_mem, t_mem, mem_kept, state = evaluate(memory_model, memory_cfg, dataset, "scene", memory_dir, keep)
        ap_episode, _, _, _ = evaluate(memory_model, memory_cfg, dataset, "episode",
                                       os.path.join(memory_dir, "episode_protocol"))
        table.append((split, ap_base, ap_mem, ap_episode))
        timing[split] = (t_base, t_mem)
        pictures[split] = (dataset, keep, base_kept, mem_kept, state)

    print("[demo] 6/6 pictures")
    from PIL import Image

    _, predictor = last_box_stage(memory_model.roi_heads)
    text = predictor.cls_score.class_embeddings.detach().cpu()
    written = []
    for split, (dataset, keep, base_kept, mem_kept, state) in pictures.items():
        path = os.path.join(args.output, f"detections_{split}.png")
        Image.fromarray(overlay_rows(dataset, keep, names, base_kept, mem_kept, 0.3)).save(path)
        written.append(path)
        scene_id, state = state
        cells, labels = cell_classes(state.to("cpu"), text)
        truth = ground_truth_map(dataset, scene_id, memory_model.memory, text)
        gt_cells, gt_labels = cell_classes(truth, text)
        cell_size = float(memory_model.memory.cell_size)
        drawn = [map_picture(c, lab, names, cell_size, title=title) for c, lab, title in
                 ((cells, labels, "memory of the detector"), (gt_cells, gt_labels, "from ground truth"))]
        height = max(m.shape[0] for m in drawn)
        pad = [np.pad(m, ((0, height - m.shape[0]), (0, 8), (0, 0)), constant_values=255) for m in drawn]
        path = os.path.join(args.output, f"semantic_map_{split}.png")
        Image.fromarray(np.concatenate(pad, axis=1)).save(path)
        written.append(path)
        pictures[split] = legend(names, labels[labels >= 0].tolist())

    print("\nAP50 (COCO AP at IoU 0.5, %) on the synthetic scenes, memory persisting over each scene's episodes:")
    print(f"{'split':<6} {'base':>8} {'+ implicit object memory':>26} {'(memory reset every episode)':>30}")
    for split, ap_base, ap_mem, ap_episode in table:
        print(f"{split:<6} {ap_base:>8.2f} {ap_mem:>26.2f} {ap_episode:>30.2f}")
    print("\nMedian time per frame (includes the memory read and write):")
    for split, (t_base, t_mem) in timing.items():
        print(f"  {split:<5} base {1000 * t_base:.0f} ms | with memory {1000 * t_mem:.0f} ms | ratio {t_mem / t_base:.3f}")
    print(f"\nTraining: base {base_seconds:.0f} s, with memory {memory_seconds:.0f} s; precomputed memory of "
          f"{stats['streams']} training scenes ({stats['cells']} cells) in {stats['seconds']:.0f} s")
    for split in ("test", "ood"):
        print(f"  classes in the {split} scene's memory map: {pictures[split] or 'none'}")
    print("Pictures: " + ", ".join(os.path.relpath(p, REPO) for p in written))
    print("Results: " + ", ".join(os.path.relpath(os.path.join(d, "results.json"), REPO) for d in (base_dir, memory_dir)))
    summary = {"ap50": [dict(zip(("split", "base", "implicit_object_memory", "implicit_object_memory_episode_reset"), r))
                        for r in table],
               "ms_per_frame": {s: {"base": 1000 * a, "memory": 1000 * b} for s, (a, b) in timing.items()},
               "threads": args.threads, "seconds": round(time.time() - start, 1)}
    atomic_write(os.path.join(args.output, "summary.json"), lambda f: f.write(json.dumps(summary, indent=1).encode()))
    print("\nThe same with the command-line tools:")
    print(f"  python tools/train_net.py --config-file {os.path.relpath(BASE_CONFIG, REPO)}")
    print(f"  python tools/precompute_memory.py --config-file {os.path.relpath(MEMORY_CONFIG, REPO)} {' '.join(recipe)}")
    print(f"  python tools/train_net.py --config-file {os.path.relpath(MEMORY_CONFIG, REPO)} {' '.join(recipe)}")
    print(f"  python tools/train_net.py --config-file {os.path.relpath(MEMORY_CONFIG, REPO)} --eval-only "
          f"{' '.join(recipe)} MODEL.WEIGHTS output/synthetic/implicit_object/model_final.pth "
          "DATASETS.TEST \"('embodied_synthetic_test',)\"")
    print("\nThe detector with memory on a recording, and in Python (the README's snippet):")
    print(f"  python tools/run_stream.py --config-file {os.path.relpath(os.path.join(memory_dir, 'config.yaml'), REPO)} "
          f"--input {os.path.relpath(os.path.join(REPO, 'datasets', 'synthetic', 'demo_test'), REPO)} "
          f"--output output/stream/demo_test MODEL.WEIGHTS "
          f"{os.path.relpath(os.path.join(memory_dir, 'model_final.pth'), REPO)}")
    print("\nThis demo is one seed at a small size. The full experiment (128 training scenes, a control arm fine-tuned "
          "as long, 3 seeds, the sweeps and the oracle bound) and its numbers: docs/results.md, made by "
          "`python tools/run_experiments.py main`; what limits the gain, lever by lever: "
          "`python tools/run_experiments.py levers`.")
    print(f"[demo] done in {time.time() - start:.0f} s")
