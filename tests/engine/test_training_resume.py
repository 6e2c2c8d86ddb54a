"""Exact resumption of an interrupted training (detic_memory.engine.resume): a run stopped mid-way and resumed ends
with the weights of a run never stopped, bit for bit, and its evaluations are those of the run never stopped."""
import json
import os
import subprocess
import sys
import time

import pytest
import torch

from detic_memory.data.samplers import EpisodeBatchSampler
from detic_memory.engine import EmbodiedTrainer, read_eval_records
from detic_memory.engine.resume import RESUME_FILE, resumable, resume_point
from detic_memory.engine.trainer import train_in_process

from helpers import REPO, TINY, tiny_cfg
from helpers import SYNTHETIC_BASE as BASE
from helpers import SYNTHETIC_IMPLICIT_OBJECT as IMPLICIT

# 6 iterations, evaluated every 2 (after iterations 1, 3, 5), no periodic checkpoint of Detectron2's own
SIX = ["SOLVER.MAX_ITER", "6", "SOLVER.CHECKPOINT_PERIOD", "1000", "TEST.EVAL_PERIOD", "2"]


class Interrupted(RuntimeError):
    pass


class StopsAtIteration4(EmbodiedTrainer):
    """A training killed as iteration 4 begins (after the resume state of iteration 3 was saved)."""

    def run_step(self):
        if self.iter == 4:
            raise Interrupted("stopped at iteration 4")
        super().run_step()


def weights(model):
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@pytest.mark.slow
def test_an_interrupted_training_resumed_ends_bit_for_bit_as_one_never_stopped(tiny_datasets, tmp_path):
    straight_cfg = tiny_cfg(BASE, tmp_path / "straight", *SIX)
    straight, straight_seconds = train_in_process(straight_cfg, "straight")
    expected = weights(straight)
    expected_evals = read_eval_records(str(tmp_path / "straight" / "metrics.json"))
    assert len(expected_evals) >= 2  # the evaluations that metrics.json kept, one of them after iteration 4

    folder = tmp_path / "resumed"
    cfg = tiny_cfg(BASE, folder, *SIX)
    with pytest.raises(Interrupted):
        train_in_process(cfg, "interrupted", StopsAtIteration4, resume_every=2)
    record = json.load(open(folder / RESUME_FILE))
    assert record["iteration"] == 3 and record["checkpoint"] == "resume_0000003.pth"
    assert sorted(p for p in os.listdir(folder) if p.startswith("resume_")) == ["resume_0000003.pth"]  # 1's removed
    assert not (folder / "model_final.pth").exists()
    # another config (here another learning rate) does not resume from it
    other = tiny_cfg(BASE, folder, *SIX, "SOLVER.BASE_LR", "0.002")
    assert resume_point(str(folder), other.dump()) is None and resume_point(str(folder), cfg.dump()) is not None

    resumed, seconds = train_in_process(cfg, "resumed", resume_every=2)
    got = weights(resumed)
    assert list(got) == list(expected)
    assert all(torch.equal(got[k], expected[k]) for k in expected), [k for k in expected
                                                                     if not torch.equal(got[k], expected[k])]
    # the resumed run's evaluations after iteration 3 are the uninterrupted run's (metrics.json: the last value of an
    # iteration wins), and the first one, made before the interruption, too
    assert read_eval_records(str(folder / "metrics.json")) == expected_evals
    assert seconds >= record["seconds"] > 0
    # finished: no resume state is left
    assert not (folder / RESUME_FILE).exists() and not [p for p in os.listdir(folder) if p.startswith("resume_")]
    assert (folder / "model_final.pth").exists()


def test_what_cannot_be_resumed_exactly_says_why(tiny_datasets, tmp_path):
    assert resumable(tiny_cfg(BASE, tmp_path)) is None
    assert "NUM_WORKERS is 2" in resumable(tiny_cfg(BASE, tmp_path, "DATALOADER.NUM_WORKERS", "2"))
    from embodied_bench.diagnostics import load_config as load_bench_config  # online writes: a benchmark switch

    online = tiny_cfg(IMPLICIT, tmp_path, "MODEL.MEMORY.WRITE_IN_TRAINING", "True", "MODEL.MEMORY.PRECOMPUTED_PATH", "",
                      load=load_bench_config)
    assert "WRITE_IN_TRAINING" in resumable(online)


def test_the_episode_sampler_skips_to_a_batch():
    dataset = [{"scene_id": s, "episode_id": e, "frame_index": f, "image_id": 100 * s + 10 * e + f}
               for s in range(3) for e in range(2) for f in range(4)]
    sampler = EpisodeBatchSampler(dataset, episodes_per_batch=2, frames_per_episode=2, shuffle=True, seed=7,
                                  num_replicas=1, rank=0)
    stream = iter(sampler)
    first = [next(stream) for _ in range(9)]  # more than one pass over the 6 episodes
    sampler.skip_batches(5)
    skipped = iter(sampler)
    assert [next(skipped) for _ in range(4)] == first[5:]
    # the skip applies to one iteration only
    assert next(iter(sampler)) == first[0]
    with pytest.raises(ValueError, match="count must be >= 0"):
        sampler.skip_batches(-1)


@pytest.mark.slow
def test_train_net_resume_every_goes_on_after_a_kill(tiny_datasets, tmp_path):
    """tools/train_net.py --resume-every: a run killed (SIGKILL) after its first saved state, started again with the
    same command, goes on from that state and ends with the weights of the same command never stopped."""
    env = dict(os.environ, DETIC_MEMORY_DATASETS=str(tiny_datasets), OMP_NUM_THREADS="1")

    def command(out, *flags):
        return [sys.executable, os.path.join(REPO, "tools", "train_net.py"), *flags, "--config-file", BASE, *TINY,
                "SOLVER.MAX_ITER", "40", "SOLVER.CHECKPOINT_PERIOD", "1000", "TEST.EVAL_PERIOD", "0",
                "OUTPUT_DIR", str(out)]

    def run(cmd):
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    straight = tmp_path / "straight"
    run(command(straight, "--resume-every", "2"))
    expected = torch.load(straight / "model_final.pth", map_location="cpu", weights_only=False)["model"]

    killed = tmp_path / "killed"
    proc = subprocess.Popen(command(killed, "--resume-every", "2"), cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while not (killed / RESUME_FILE).exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.01)
    finally:
        proc.kill()
        proc.wait()
    record = json.load(open(killed / RESUME_FILE))  # killed after iteration 1's state, long before iteration 39
    assert not (killed / "model_final.pth").exists()

    run(command(killed, "--resume-every", "2"))
    log = open(killed / "log.txt").read()
    assert f"resuming after iteration {record['iteration']} " in log
    got = torch.load(killed / "model_final.pth", map_location="cpu", weights_only=False)["model"]
    assert list(got) == list(expected)
    assert all(torch.equal(got[k], expected[k]) for k in expected)
    assert not (killed / RESUME_FILE).exists()


@pytest.mark.slow
def test_train_net_resume_every_refuses_what_it_cannot_resume(tiny_datasets, tmp_path):
    env = dict(os.environ, DETIC_MEMORY_DATASETS=str(tiny_datasets))

    def command(*flags, opts=()):
        return [sys.executable, os.path.join(REPO, "tools", "train_net.py"), "--resume-every", "2", *flags,
                "--config-file", BASE, *TINY, "OUTPUT_DIR", str(tmp_path), *opts]

    for cmd, message in ((command(opts=["DATALOADER.NUM_WORKERS", "2"]),
                          "cannot be resumed exactly: DATALOADER.NUM_WORKERS is 2"),
                         (command("--resume"), "leave out --resume")):
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-3000:]
        assert not (tmp_path / "model_final.pth").exists()
