"""The live node's soak (tools/benchmark_live.py --soak, embodied_bench/live_soak.py) run short: the node in its own
process fed a looped lap at a fixed rate, its map capped and evicting, autosaving; the figures it reports."""
import pytest

pytest.importorskip("rclpy", reason="ROS 2's Python client: make install installs it (requirements-ros2.txt)")

from embodied_bench.live_soak import run_live_soak  # noqa: E402

pytestmark = pytest.mark.slow  # a node process with torch and Detectron2, 40 s of frames


def test_a_short_live_soak_runs_the_node_capped_and_autosaving(ros_domain, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    figures = run_live_soak(400, rate=10.0, max_cells=1500, autosave_every=100, say=lambda *a: None)
    assert figures["node_exit_status"] == 0  # SIGINT: the node saved its memory and ended
    assert 0 < figures["most_cells"] <= 1500  # the lap views more than the cap: evicting, never above it
    marks = figures["marks"]
    assert [m["frame"] for m in marks] == list(range(40, 401, 40))  # every tenth of the frames published
    assert all(m["resident_bytes"] and m["resident_bytes"] > 100 * 2 ** 20 for m in marks)  # the node's, not ours
    assert marks[-1]["memory_file_bytes"] > 0  # autosaved along the run
    # most frames processed (a slow machine drops some: drop_policy latest), and the tenths' lags measured
    assert figures["processed"] >= 200 and figures["received_first_tenth"] > 0 and figures["received_last_tenth"] > 0
    assert figures["processed"] + sum(figures["dropped"].values()) <= 400
    assert 0 < figures["lag_first_tenth_ms"] < 10_000 and 0 < figures["lag_last_tenth_ms"] < 10_000
