"""Checkpoint selection: the rule, metrics.json parsing, checkpoint file names and the CLI end to end."""
import json
import math
import os
import subprocess
import sys

import pytest

from detic_memory.engine.checkpoint_selection import (
    Selection,
    checkpoint_path,
    read_eval_records,
    select_checkpoint,
)

from helpers import REPO, load_tool

TOOL = os.path.join(REPO, "tools", "select_checkpoint.py")


# --- the rule -------------------------------------------------------------------------------------------

def test_best_is_last_but_an_earlier_one_is_within_tolerance():
    assert select_checkpoint([(999, 40.0), (1999, 41.8), (2999, 42.0)]) == Selection(1999, 41.8, 2999, 42.0)


def test_earliest_of_several_within_tolerance():
    records = [(999, 39.0), (1999, 41.75), (2999, 41.9), (3999, 42.0), (4999, 41.95)]
    assert select_checkpoint(records) == (1999, 41.75, 3999, 42.0)


def test_exactly_tolerance_below_counts_as_within():
    # 41.6 - 41.3 is 0.30000000000000426 in floating point: still "exactly 0.3".
    assert select_checkpoint([(999, 41.3), (1999, 41.6)]).iteration == 999
    assert select_checkpoint([(999, 41.29), (1999, 41.6)]).iteration == 1999


def test_none_within_tolerance_selects_the_best():
    assert select_checkpoint([(999, 30.0), (1999, 45.0), (2999, 40.0)]) == (1999, 45.0, 1999, 45.0)


def test_ties_take_the_earliest():
    assert select_checkpoint([(999, 40.0), (1999, 42.0), (2999, 42.0)]) == (1999, 42.0, 1999, 42.0)
    assert select_checkpoint([(999, 42.0), (1999, 42.0)], tolerance=0.0) == (999, 42.0, 999, 42.0)


def test_later_checkpoints_within_tolerance_do_not_matter_and_order_of_records_is_free():
    assert select_checkpoint([(2999, 41.9), (999, 35.0), (1999, 42.0)]) == (1999, 42.0, 1999, 42.0)


def test_tolerance_is_a_parameter():
    records = [(999, 41.0), (1999, 42.0)]
    assert select_checkpoint(records, tolerance=1.0).iteration == 999
    assert select_checkpoint(records, tolerance=0.5).iteration == 1999


def test_non_finite_values_are_ignored():
    assert select_checkpoint([(999, math.nan), (1999, 10.0)]) == (1999, 10.0, 1999, 10.0)
    with pytest.raises(ValueError, match="finite"):
        select_checkpoint([(999, math.nan)])


def test_empty_records_and_negative_tolerance_raise():
    with pytest.raises(ValueError):
        select_checkpoint([])
    with pytest.raises(ValueError, match="tolerance"):
        select_checkpoint([(999, 1.0)], tolerance=-0.1)


# --- metrics.json ---------------------------------------------------------------------------------------

def _write_lines(path, entries):
    path.write_text("".join((e if isinstance(e, str) else json.dumps(e)) + "\n" for e in entries))
    return str(path)


def _training_line(iteration):
    return {"iteration": iteration, "total_loss": 1.0 / (iteration + 1), "lr": 0.02, "data_time": 0.01}


def test_read_eval_records_skips_training_lines(tmp_path):
    path = _write_lines(tmp_path / "metrics.json", [
        _training_line(19),
        _training_line(39),
        {**_training_line(99), "bbox/AP": 20.0, "bbox/AP50": 38.5},  # eval merged with the writer's line
        _training_line(119),
        {"iteration": 149, "bbox/AP": 21.0, "bbox/AP50": 40.25},  # eval written on a line of its own
        "",
        {"iteration": 200, "bbox/AP50": 39.0},  # final evaluation, logged at max_iter
    ])
    assert read_eval_records(path) == [(99, 38.5), (149, 40.25), (200, 39.0)]


def test_read_eval_records_with_several_datasets_needs_the_prefixed_key(tmp_path):
    path = _write_lines(tmp_path / "metrics.json", [
        _training_line(19),
        {"iteration": 99, "val_a/bbox/AP50": 30.0, "val_b/bbox/AP50": 31.0, "val_a/bbox/AP": 15.0},
    ])
    assert read_eval_records(path, metric="val_b/bbox/AP50") == [(99, 31.0)]
    with pytest.raises(ValueError, match="val_a/bbox/AP50, val_b/bbox/AP50"):
        read_eval_records(path)


def test_read_eval_records_without_any_evaluation_is_empty(tmp_path):
    path = _write_lines(tmp_path / "metrics.json", [_training_line(19), _training_line(39)])
    assert read_eval_records(path) == []


def test_read_eval_records_keeps_the_last_value_of_a_repeated_iteration(tmp_path):
    # A resumed run appends to metrics.json and repeats the iterations after its last checkpoint.
    path = _write_lines(tmp_path / "metrics.json", [
        {"iteration": 99, "bbox/AP50": 30.0},
        {"iteration": 199, "bbox/AP50": 31.0},
        {"iteration": 199, "bbox/AP50": 32.0},
    ])
    assert read_eval_records(path) == [(99, 30.0), (199, 32.0)]


@pytest.mark.parametrize("bad_line, message", [
    ('{"iteration": 99, "bbox/AP50": 3', "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"bbox/AP50": 30.0}', "integer 'iteration'"),
    ('{"iteration": 99, "bbox/AP50": "high"}', "not a number"),
])
def test_read_eval_records_malformed_line_names_file_and_line(tmp_path, bad_line, message):
    path = _write_lines(tmp_path / "metrics.json", [_training_line(19), "", bad_line])
    with pytest.raises(ValueError, match=rf"metrics\.json, line 3: .*{message}"):
        read_eval_records(path)


# --- checkpoint files -----------------------------------------------------------------------------------

def test_checkpoint_path_maps_iterations_to_detectron2_file_names(tmp_path):
    for name in ("model_0000999.pth", "model_final.pth"):
        (tmp_path / name).touch()
    assert checkpoint_path(str(tmp_path), 999) == str(tmp_path / "model_0000999.pth")
    assert checkpoint_path(str(tmp_path), 999, max_iter=3000) == str(tmp_path / "model_0000999.pth")
    assert checkpoint_path(str(tmp_path), 3000, max_iter=3000) == str(tmp_path / "model_final.pth")
    assert checkpoint_path(str(tmp_path), 2999, max_iter=3000) == str(tmp_path / "model_final.pth")
    with pytest.raises(ValueError, match="beyond max_iter"):
        checkpoint_path(str(tmp_path), 3001, max_iter=3000)


def test_checkpoint_path_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="model_0001999.pth"):
        checkpoint_path(str(tmp_path), 1999, max_iter=3000)
    with pytest.raises(FileNotFoundError, match="model_final.pth"):
        checkpoint_path(str(tmp_path), 3000, max_iter=3000)


# --- the CLI --------------------------------------------------------------------------------------------

def _run_tool(*args):
    return subprocess.run([sys.executable, TOOL, *args], capture_output=True, text=True, timeout=120)


def _training_dir(tmp_path, max_iter=3000):
    out = tmp_path / "run"
    out.mkdir()
    entries = []
    for i, ap50 in zip(range(999, max_iter, 1000), (35.0, 41.8)):
        entries += [_training_line(i - 20), {**_training_line(i), "bbox/AP50": ap50}]
        (out / f"model_{i:07d}.pth").touch()
    entries.append({"iteration": max_iter, "bbox/AP50": 42.0})  # final evaluation
    (out / "model_final.pth").touch()
    _write_lines(out / "metrics.json", entries)
    (out / "config.yaml").write_text(f"SOLVER:\n  MAX_ITER: {max_iter}\n  CHECKPOINT_PERIOD: 1000\nTEST:\n"
                                     f"  EVAL_PERIOD: 1000\n")
    return out


@pytest.mark.slow
def test_cli_end_to_end(tmp_path):
    out = _training_dir(tmp_path)
    proc = _run_tool("--output-dir", str(out))
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "selected_checkpoint.json").read_text())
    assert result == {
        "iteration": 1999,
        "value": 41.8,
        "best_iteration": 3000,
        "best_value": 42.0,
        "metric": "bbox/AP50",
        "tolerance": 0.3,
        "path": str(out / "model_0001999.pth"),
    }
    assert "selected" in proc.stdout and "model_0001999.pth" in proc.stdout
    assert [line.split()[0] for line in proc.stdout.splitlines()[1:4]] == ["999", "1999", "3000"]

    # A smaller tolerance makes the best (the final evaluation) win: model_final.pth via config.yaml's MAX_ITER.
    (out / "config.yaml").unlink()
    proc = _run_tool("--output-dir", str(out), "--tolerance", "0.1", "--max-iter", "3000")
    assert proc.returncode == 0, proc.stderr
    result = json.loads((out / "selected_checkpoint.json").read_text())
    assert (result["iteration"], result["path"]) == (3000, str(out / "model_final.pth"))


@pytest.mark.slow
def test_cli_without_eval_records_exits_2(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    _write_lines(out / "metrics.json", [_training_line(19), _training_line(39)])
    proc = _run_tool("--output-dir", str(out))
    assert proc.returncode == 2
    assert "no evaluation records" in proc.stderr
    assert not (out / "selected_checkpoint.json").exists()


def test_cli_errors_exit_1_with_the_reason(tmp_path, capsys):
    tool = load_tool("select_checkpoint")
    out = _training_dir(tmp_path)
    (out / "model_0001999.pth").unlink()
    assert tool.main(["--output-dir", str(out)]) == 1
    assert "model_0001999.pth" in capsys.readouterr().err
    assert tool.main(["--output-dir", str(out), "--metric", "segm/AP50"]) == 1
    assert "bbox/AP50" in capsys.readouterr().err
    assert tool.main(["--output-dir", str(tmp_path / "missing")]) == 2
