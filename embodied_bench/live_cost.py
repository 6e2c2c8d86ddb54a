"""What the live ROS 2 node costs over :class:`~detic_memory.EmbodiedPredictor` called directly
(``tools/benchmark_live.py``).

The same synthetic frames go through both, at each image size, each run in a fresh process of its own (as a robot
runs the node: nothing else in the process has used torch): called directly, one after another (the time of each
call), and through the node (one camera, ``drop_policy never``, the default ``map_period``, spun as
``python -m detic_memory.ros2`` spins it) with a publisher node in the same process: each frame's colour, depth,
CameraInfo and pose published over DDS on the loopback, stamped with the wall clock when published, the next one
once the node has published the detections of the last. The node's latency of a frame is its own: from the stamp to
its detections published (what ``/diagnostics`` reports); the overhead is the node's median latency over the direct
call's median time. Both use the same random weights and start from an empty memory. The arms alternate,
``--repeats`` times; the median and range over the repeats are printed and written as JSON.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import statistics
import tempfile
import threading
import time
from typing import Dict

import numpy as np
import torch

from detic_memory.io import atomic_write_json

from .provenance import git_commit

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
OPTS = ["MODEL.DEVICE", "cpu", "MODEL.WEIGHTS", "", "MODEL.MEMORY.PROJ_INIT", "xavier"]
SIZES = ((160, 120), (640, 480))


def make_frames(size, count, seed=0):
    """``count`` frames of one synthetic walk at ``size`` (W, H): (rgb, depth, intrinsics, pose) each."""
    from detic_memory.data.streams import open_stream
    from embodied_bench.synthetic.generate import generate_split

    with tempfile.TemporaryDirectory() as folder:
        generate_split(folder, "test", 1, 1, count, tuple(size), seed=seed, progress=False)
        stream = open_stream(os.path.join(folder, "annotations.json"))
        return [(*frame.load(), frame.intrinsics, frame.pose) for frame in stream.frames]


def size_opts(size):
    w, h = size
    return ["INPUT.MIN_SIZE_TEST", str(min(w, h)), "INPUT.MAX_SIZE_TEST", str(max(w, h))]


def direct_times(frames, size):
    """Seconds of each EmbodiedPredictor call on the frames, in order, from an empty memory."""
    from detic_memory import EmbodiedPredictor
    from detic_memory.config import load_config

    torch.manual_seed(0)
    predictor = EmbodiedPredictor(load_config(CONFIG, OPTS + size_opts(size)))
    times = []
    for rgb, depth, K, pose in frames:
        start = time.perf_counter()
        predictor(rgb, depth, K, pose, stream_id="bench", episode_id=0)
        times.append(time.perf_counter() - start)
    return times


def use_local_ros_domain() -> None:
    """This process's ROS 2 traffic (and its children's, which inherit the environment) on the loopback: a random
    ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, where they are not set already."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(10, 200)))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def camera_publishers(node, qos) -> Dict[str, object]:
    """``node``'s publishers of a frame's messages (:func:`frame_messages`), on the live node's input topics."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image

    return {name: node.create_publisher(cls, name, qos) for name, cls in
            (("color/camera_info", CameraInfo), ("pose", PoseStamped), ("depth/image", Image), ("color/image", Image))}


def frame_messages(rgb, depth, K, pose, stamp: int, frame_id: str = "camera") -> Dict[str, object]:
    """One frame as a camera driver and a SLAM publish it, every message stamped ``stamp`` (ns): by the node's input
    topic, ``color/camera_info``, ``pose`` (``geometry_msgs/PoseStamped`` in ``map``), ``depth/image`` (32FC1 metres)
    and ``color/image`` (rgb8), in the order they are to be published (the colour last: it completes the frame)."""
    from geometry_msgs.msg import PoseStamped
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import Header

    from detic_memory.ros2.messages import image_message, time_of

    h, w = depth.shape
    header = Header(stamp=time_of(stamp), frame_id=frame_id)
    info = CameraInfo(header=header, width=w, height=h, k=[float(v) for v in np.asarray(K).reshape(-1)])
    msg = PoseStamped(header=Header(stamp=header.stamp, frame_id="map"))
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pose[:3, 3])
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in Rotation.from_matrix(pose[:3, :3]).as_quat())
    return {"color/camera_info": info, "pose": msg,
            "depth/image": Image(header=header, height=h, width=w, encoding="32FC1", step=4 * w,
                                 data=np.ascontiguousarray(depth, np.float32).tobytes()),
            "color/image": image_message(rgb, header)}


def node_latencies(frames, size, map_period=1.0):
    """The node's latency of each frame (its stamp to its detections published) and its predictor call's seconds,
    each frame published once the last one's detections are out."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from detic_memory.ros2.node import DeticMemoryNode

    use_local_ros_domain()
    context = rclpy.Context()
    rclpy.init(context=context)
    torch.manual_seed(0)
    params = {"config_file": CONFIG, "opts": OPTS + size_opts(size), "stream_id": "bench", "drop_policy": "never",
              "pose_type": "pose", "input_qos": "DEFAULT", "queue_size": 100, "map_period": float(map_period)}
    node = DeticMemoryNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    publisher = rclpy.create_node("bench_camera", context=context)
    pubs = camera_publishers(publisher, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=context)  # as python -m detic_memory.ros2 spins
    executor.add_node(node)
    executor.add_node(publisher)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        end = time.monotonic() + 10
        while time.monotonic() < end and not all(p.get_subscription_count() for p in pubs.values()):
            time.sleep(0.02)
        latencies = []
        for k, (rgb, depth, K, pose) in enumerate(frames):
            for name, msg in frame_messages(rgb, depth, K, pose, time.time_ns()).items():
                pubs[name].publish(msg)
            end = time.monotonic() + 60
            while time.monotonic() < end and node.processed <= k:
                time.sleep(0.005)  # the latency is the node's own count: this wait only paces the frames
            if node.processed <= k:
                raise RuntimeError(f"the node did not process frame {k}: {node.counts()}")
            latencies.append(node.latencies[-1])
        return latencies, list(node.model_seconds)
    finally:
        node.shutdown()
        executor.shutdown()
        thread.join(timeout=10)
        node.destroy_node()
        publisher.destroy_node()
        rclpy.try_shutdown(context=context)


def run_arm(arm, size, count):
    """One arm's seconds a frame after 2 warm-up frames, in this process: the direct calls', or the node's latencies
    and its predictor calls'."""
    frames = make_frames(size, count)
    if arm == "direct":
        return direct_times(frames, size)[2:]
    latencies, calls = node_latencies(frames, size)
    return latencies[2:], calls[2:]


def in_fresh_process(arm, size, count):
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(run_arm, arm, size, count).result()


def summary(values):
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().split("\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="frames a run (the first 2 of each are a warm-up)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES), help="W x H, comma-separated")
    ap.add_argument("--output", default=None, help="the JSON written (default docs/results/benchmarks/live_node.json; "
                                                   "with --soak, docs/results/soak_live.json)")
    ap.add_argument("--soak", type=int, default=0, metavar="N",
                    help="instead: a soak of the node in its own process, N frames of a lap published into it at "
                         "--soak-rate, evicting and autosaving all along (embodied_bench/live_soak.py)")
    ap.add_argument("--soak-rate", type=float, default=10.0, help="--soak's frames a second")
    ap.add_argument("--soak-max-cells", type=int, default=2000, help="--soak's MODEL.MEMORY.MAX_CELLS")
    ap.add_argument("--soak-autosave-every", type=int, default=1000, help="--soak's autosave_every")
    args = ap.parse_args(argv)
    if args.soak:
        soak_main(args)
        return 0
    args.output = args.output or os.path.join(REPO, "docs", "results", "benchmarks", "live_node.json")
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    results = {"commit": git_commit(), "threads": torch.get_num_threads(),
               "cpu_capability": torch.backends.cpu.get_cpu_capability(), "frames": args.frames,
               "repeats": args.repeats, "sizes": {}}
    for size in sizes:
        runs = []
        for repeat in range(args.repeats):
            direct = in_fresh_process("direct", size, args.frames)
            live, calls = in_fresh_process("node", size, args.frames)
            d, n = statistics.median(direct), statistics.median(live)
            own = statistics.median([a - b for a, b in zip(live, calls)])  # the node's own work, frame by frame
            runs.append({"direct_ms": 1e3 * d, "node_p50_ms": 1e3 * n,
                         "node_p95_ms": 1e3 * float(np.percentile(live, 95)), "overhead": n / d - 1,
                         "node_model_ms": 1e3 * statistics.median(calls), "node_own_ms": 1e3 * own,
                         "node_own_share": own / statistics.median(calls), "node_fps": 1 / statistics.mean(live)})
            print(f"[live] {size[0]}x{size[1]} run {repeat + 1}: direct {1e3 * d:.1f} ms, node p50 {1e3 * n:.1f} ms "
                  f"(overhead {100 * (n / d - 1):+.1f} %), of which the model {1e3 * statistics.median(calls):.1f} "
                  f"ms and the node's own work {1e3 * own:.1f} ms", flush=True)
        results["sizes"][f"{size[0]}x{size[1]}"] = {key: summary([r[key] for r in runs]) for key in runs[0]}
    for name, row in results["sizes"].items():
        o = row["overhead"]
        print(f"[live] {name}: direct {row['direct_ms']['median']:.1f} ms, node p50 {row['node_p50_ms']['median']:.1f} "
              f"ms, p95 {row['node_p95_ms']['median']:.1f} ms, {row['node_fps']['median']:.1f} frames/s; overhead "
              f"{100 * o['median']:+.1f} % (range {100 * o['min']:+.1f} to {100 * o['max']:+.1f} %); the node's own work "
              f"{row['node_own_ms']['median']:.1f} ms a frame, {100 * row['node_own_share']['median']:.1f} % of its "
              f"model call (range {100 * row['node_own_share']['min']:.1f} to {100 * row['node_own_share']['max']:.1f} %)")
    atomic_write_json(args.output, results)
    print(f"[live] wrote {args.output}")
    return 0


def soak_main(args) -> Dict:
    """``--soak N``: the live node's soak, its figures printed and written as an experiment result."""
    from .live_soak import LIVE_SOAK_DESCRIPTION, run_live_soak

    output = args.output or os.path.join(REPO, "docs", "results", "soak_live.json")
    command = " ".join(["tools/benchmark_live.py", "--soak", str(args.soak), "--soak-rate", f"{args.soak_rate:g}",
                        "--soak-max-cells", str(args.soak_max_cells), "--soak-autosave-every",
                        str(args.soak_autosave_every)])
    started = time.perf_counter()
    figures = run_live_soak(args.soak, rate=args.soak_rate, max_cells=args.soak_max_cells,
                            autosave_every=args.soak_autosave_every)
    result = dict(experiment="soak_live", kind="soak", rows=[], command=command, commit=git_commit(),
                  description=LIVE_SOAK_DESCRIPTION, seconds=round(time.perf_counter() - started, 1), **figures)
    warm, end = result["after_warmup"], result["end"]
    print(f"[soak-live] the node's resident memory {warm['resident_bytes'] / 2 ** 20:.1f} MiB after the warm-up, "
          f"{end['resident_bytes'] / 2 ** 20:.1f} MiB at the end ({result.get('resident_growth_mb', 0):+.1f} MB); lag "
          f"median {result['lag_first_tenth_ms']} ms over the first tenth, {result['lag_last_tenth_ms']} ms over the "
          f"last (drift {result.get('lag_drift_percent', 0):+.1f} %); {result['processed']} frames processed, dropped "
          f"{result['dropped']}; the map's largest {result['most_cells']} cells (cap {result['max_cells']})")
    atomic_write_json(output, result)
    print(f"[soak-live] wrote {output}")
    return result


if __name__ == "__main__":
    main()
