"""A soak of the live ROS 2 node (``tools/benchmark_live.py --soak N``): the node as a robot runs it, in a process of
its own (``python -m detic_memory.ros2 --ros-args --params-file ...``), fed N frames of the soak's lap
(:func:`embodied_bench.soak.lap_frames`, 160 x 120, looped) by a camera player in this process. The player publishes
each frame as a camera driver and a SLAM do: colour, depth, CameraInfo and pose, best effort (``SENSOR_DATA``),
stamped with the wall clock when published, at a fixed ``rate`` frames a second whether the node keeps up or not. The
node runs with its defaults for a robot (``drop_policy latest``, a map every second), the detector's every detection
written, ``MODEL.MEMORY.MAX_CELLS`` low enough that the map evicts all along, and an autosave every
``autosave_every`` frames.

Reported: the node process's resident memory (``/proc/PID/statm``) at every tenth of the frames published (after the
warm-up, the first tenth, and at the end: the growth), the memory file's bytes at both, the lag of the node's
detections (from a frame's stamp to its detections arriving here: what a robot's planner waits) over the first and
last tenths (median, 95th percentile, their drift), the node's model time from ``/diagnostics`` at both, the frames
processed and dropped (by reason), and the memory's largest number of cells seen on ``/diagnostics`` (never above the
cap).
"""
from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional

import numpy as np
import yaml

from detic_memory.paths import resolve_project_path

from .live_cost import camera_publishers, frame_messages, use_local_ros_domain
from .soak import SOAK_CONFIG, H, W, lap_frames

__all__ = ["LIVE_SOAK_DESCRIPTION", "process_resident_bytes", "soak_parameters", "run_live_soak"]

LIVE_SOAK_DESCRIPTION = (
    "A soak of the live ROS 2 node (embodied_bench/live_soak.py): python -m detic_memory.ros2 in its own process, as a "
    "robot runs it (drop_policy latest, a map every second, autosaves), the synthetic R18 detector at 160x120 (random "
    "weights, every detection written) and MODEL.MEMORY.MAX_CELLS low enough that the map evicts all along; a camera "
    "player in the benchmark's process publishes the soak's 200-frame lap looped, best effort, each frame stamped with "
    "the wall clock, at a fixed rate. The lag is a frame's stamp to its detections arriving at the player. Goals: the "
    "node's resident memory growth after the warm-up under 50 MB, its lag not growing with the run.")


def process_resident_bytes(pid: int) -> Optional[int]:
    """Process ``pid``'s resident set size in bytes (Linux ``/proc/PID/statm``), or None where it cannot be read."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def soak_parameters(memory_path: str, max_cells: int, autosave_every: int) -> Dict:
    """The node's parameters for the soak: a robot's defaults (``drop_policy latest``, ``SENSOR_DATA`` inputs, a map
    every second), poses on ``pose``, the lap's camera being the pose's optical frame."""
    return {"config_file": resolve_project_path(SOAK_CONFIG),
            "opts": ["MODEL.DEVICE", "cpu", "MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                     "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MEMORY.MAX_CELLS", str(max_cells),
                     "MODEL.MEMORY.ON_FULL", "evict"],
            "stream_id": "patrol", "memory_path": memory_path, "autosave_every": int(autosave_every),
            "pose_type": "pose", "input_qos": "SENSOR_DATA", "drop_policy": "latest", "queue_size": 10,
            "map_period": 1.0}


def _median_ms(values: List[float]) -> Optional[float]:
    return round(1e3 * statistics.median(values), 2) if values else None


def _p95_ms(values: List[float]) -> Optional[float]:
    return round(1e3 * float(np.percentile(values, 95)), 2) if values else None


def run_live_soak(frames: int, rate: float = 10.0, max_cells: int = 2000, autosave_every: int = 1000,
                  period: int = 200, start_timeout: float = 300.0, say=print) -> Dict:
    """The soak (see the module's documentation) over ``frames`` frames published at ``rate`` a second; returns its
    figures. The node's process is ended (SIGINT: it saves its memory) and waited for, whatever happens."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import String

    if frames < max(100, 2 * period):
        raise ValueError(f"--soak {frames}: at least 100 frames and two laps")
    if rate <= 0:
        raise ValueError(f"--soak-rate {rate}: frames a second, above 0")
    lap = lap_frames(period)
    tenth = frames // 10
    use_local_ros_domain()  # the node's process and this one's player on the same domain
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (resolve_project_path("."),
                                                                 os.environ.get("PYTHONPATH")) if p))

    with tempfile.TemporaryDirectory() as folder:
        memory_path = os.path.join(folder, "patrol.pth")
        params_file = os.path.join(folder, "params.yaml")
        with open(params_file, "w") as f:
            yaml.safe_dump({"detic_memory": {"ros__parameters": soak_parameters(memory_path, max_cells,
                                                                                autosave_every)}}, f)
        log = open(os.path.join(folder, "node.log"), "w+")
        process = subprocess.Popen([sys.executable, "-m", "detic_memory.ros2", "--ros-args", "--params-file",
                                    params_file], env=env, stdout=log, stderr=subprocess.STDOUT)
        context = rclpy.Context()
        rclpy.init(context=context)
        player = rclpy.create_node("soak_camera", context=context)
        pubs = camera_publishers(player, qos_profile_sensor_data)
        stamps: Dict[int, int] = {}  # a published frame's stamp (ns): its index
        arrivals: List[tuple] = []  # (index, lag s) of each frame's detections, as they arrive
        diagnostics: List[Dict] = []

        def on_detections(msg):
            now = time.time_ns()
            stamp = json.loads(msg.data)["stamp"]
            ns = stamp["sec"] * 1_000_000_000 + stamp["nanosec"]
            if ns in stamps:
                arrivals.append((stamps[ns], (now - ns) / 1e9))

        def on_diagnostics(msg):
            for status in msg.status:
                if status.name.startswith("detic_memory"):
                    diagnostics.append({kv.key: kv.value for kv in status.values})

        player.create_subscription(String, "/detic_memory/detections", on_detections, 100)
        player.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(player)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        marks: List[Dict] = []
        try:
            end = time.monotonic() + start_timeout  # the node subscribes once its model is built
            while time.monotonic() < end and not all(p.get_subscription_count() for p in pubs.values()):
                if process.poll() is not None:
                    break
                time.sleep(0.1)
            if not all(p.get_subscription_count() for p in pubs.values()):
                log.seek(0)
                raise RuntimeError(f"the node did not subscribe within {start_timeout:.0f} s (exit status "
                                   f"{process.poll()}): {log.read()[-2000:]}")
            say(f"[soak-live] the node (pid {process.pid}) is subscribed; publishing {frames} frames at {rate:g}/s")
            start = time.monotonic()
            for n in range(frames):
                wait = start + n / rate - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                rgb, depth, K, pose = lap[n % period]
                stamp = time.time_ns()
                stamps[stamp] = n
                for name, msg in frame_messages(rgb, depth, K, pose, stamp).items():
                    pubs[name].publish(msg)
                if (n + 1) % tenth == 0 or n + 1 == frames:
                    mark = {"frame": n + 1, "resident_bytes": process_resident_bytes(process.pid),
                            "memory_file_bytes": os.path.getsize(memory_path) if os.path.exists(memory_path) else None,
                            "detections_received": len(arrivals), "diagnostics": dict(diagnostics[-1])
                            if diagnostics else {}}
                    marks.append(mark)
                    rss = mark["resident_bytes"]
                    say(f"[soak-live] frame {n + 1}/{frames}: the node's resident memory "
                        f"{'?' if rss is None else f'{rss / 2 ** 20:.1f}'} MiB, {len(arrivals)} frames' detections "
                        f"received, {time.monotonic() - start:.0f} s")
                if process.poll() is not None:
                    log.seek(0)
                    raise RuntimeError(f"the node ended (exit status {process.returncode}) at frame {n}: "
                                       f"{log.read()[-2000:]}")
            published_seconds = time.monotonic() - start
            end = time.monotonic() + 10  # the last frames' detections, and a /diagnostics after them
            count = len(diagnostics)
            while time.monotonic() < end and (len(diagnostics) <= count + 1):
                time.sleep(0.1)
        finally:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)  # the node saves its memory and ends
            try:
                process.wait(timeout=120)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            executor.shutdown()
            spinner.join(timeout=10)
            player.destroy_node()
            rclpy.try_shutdown(context=context)
            log.close()
        final = dict(diagnostics[-1]) if diagnostics else {}
        exit_status = process.returncode
    lag = [s for _, s in arrivals]
    first = [s for n, s in arrivals if n < tenth]
    last = [s for n, s in arrivals if n >= frames - tenth]
    warm, end_mark = marks[0], marks[-1]
    cells = [int(d["memory_cells"]) for d in diagnostics if "memory_cells" in d]
    figures = {
        "frames": frames, "period": period, "rate": rate, "image": f"{W}x{H}", "device": "cpu",
        "threads": int(env.get("OMP_NUM_THREADS") or 0) or None, "max_cells": max_cells,
        "autosave_every": autosave_every, "published_seconds": round(published_seconds, 1),
        "marks": marks, "after_warmup": warm, "end": end_mark,
        "frames_with_detections": len(arrivals), "processed": int(final.get("processed", len(arrivals))),
        "dropped": {k[len("dropped_"):]: int(v) for k, v in final.items() if k.startswith("dropped_")},
        "most_cells": max(cells, default=None),
        "lag_median_ms": _median_ms(lag), "lag_first_tenth_ms": _median_ms(first),
        "lag_last_tenth_ms": _median_ms(last), "lag_p95_first_tenth_ms": _p95_ms(first),
        "lag_p95_last_tenth_ms": _p95_ms(last),
        "model_ms_after_warmup": _float(warm["diagnostics"].get("model_p50_ms")),
        "model_ms_end": _float(final.get("model_p50_ms")), "node_exit_status": exit_status,
        "received_first_tenth": len(first), "received_last_tenth": len(last)}
    if first and last:
        figures["lag_drift_percent"] = round(100 * (statistics.median(last) / statistics.median(first) - 1), 2)
    if warm["resident_bytes"] is not None and end_mark["resident_bytes"] is not None:
        figures["resident_growth_mb"] = round((end_mark["resident_bytes"] - warm["resident_bytes"]) / 1e6, 3)
    return figures


def _float(value) -> Optional[float]:
    return None if value is None else float(value)
