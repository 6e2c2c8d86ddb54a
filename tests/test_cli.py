"""A user's mistakes at the tools end in one line ``<tool>: error: ...`` and exit code 2 (detic_memory.cli), a bug
keeps its traceback, ``--debug`` shows the mistake's; a misspelt config key names the nearest keys."""
import os
import subprocess
import sys

import pytest

from detic_memory.cli import run_tool
from detic_memory.config import ConfigError, load_config, nearest_keys

import helpers
from helpers import REPO, SYNTHETIC_IMPLICIT_OBJECT

run_stream = helpers.load_tool("run_stream")
export_map = helpers.load_tool("export_map")
query_memory = helpers.load_tool("query_memory")


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return helpers.write_synthetic_recording(tmp_path_factory.mktemp("bag") / "walk", "rosbag2", 1, 2)


def one_line_error(capsys, tool, argv, prog):
    """Run ``tool.main`` through run_tool; its exit code must be 2 and stderr one line: returns the message."""
    capsys.readouterr()
    assert run_tool(tool.main, argv, prog=prog) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    mine = [line for line in err if line.startswith(f"{prog}: error: ")]
    assert len(mine) == 1 and "Traceback" not in "\n".join(err), err
    return mine[0]


def test_run_streams_mistakes_are_one_line_each(bag, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DETIC_MEMORY_CLIP_WEIGHTS", raising=False)
    monkeypatch.delenv("DETIC_MEMORY_DEBUG", raising=False)
    out = str(tmp_path / "out")
    base = ["--config-file", SYNTHETIC_IMPLICIT_OBJECT, "--output", out]
    untrained = ["MODEL.WEIGHTS", "", "MODEL.DEVICE", "cpu"]
    line = one_line_error(capsys, run_stream, base + ["--input", str(tmp_path / "nowhere")] + untrained,
                          "run_stream.py")
    assert "nowhere: no such file or folder" in line
    line = one_line_error(capsys, run_stream, base + ["--input", bag, "MODEL.WEIGHTS", "missing.pth"],
                          "run_stream.py")
    assert "MODEL.WEIGHTS missing.pth: no such file" in line
    assert "output/demo/implicit_object/model_final.pth" in line  # what `make demo` writes
    assert not os.path.exists(out)  # refused before any output
    line = one_line_error(capsys, run_stream, base + ["--input", bag, "--depth-topic", "/nope"] + untrained,
                          "run_stream.py")
    assert "--depth-topic /nope: no such topic" in line and "/camera/aligned_depth_to_color/image_raw" in line
    line = one_line_error(capsys, run_stream, base + ["--input", bag, "--vocabulary", "mug,kettle"] + untrained,
                          "run_stream.py")
    assert "needs CLIP's text encoder weights" in line and "--clip-weights" in line
    line = one_line_error(capsys, run_stream, base + ["--input", bag, "MODEL.MEMORY.SCORE_THRES", "0.5"] + untrained,
                          "run_stream.py")
    assert "no config key MODEL.MEMORY.SCORE_THRES; did you mean MODEL.MEMORY.SCORE_THRESH" in line
    line = one_line_error(capsys, run_stream, base + ["--input", bag, "MODEL.MEMORY.SCORE_THRESH", "high"] + untrained,
                          "run_stream.py")
    assert "MODEL.MEMORY.SCORE_THRESH high: expected a float" in line
    line = one_line_error(capsys, run_stream, ["--config-file", "nope.yaml", "--input", bag, "--output", out],
                          "run_stream.py")
    assert "config file nope.yaml: no such file" in line
    line = one_line_error(capsys, run_stream, ["--resume", str(tmp_path / "never_run")], "run_stream.py")
    assert "never_run/run_args.json" in line


def test_the_map_tools_mistakes_are_one_line_each(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DETIC_MEMORY_CLIP_WEIGHTS", raising=False)
    missing = str(tmp_path / "missing.pth")
    for tool, prog, extra in ((export_map, "export_map.py", ["--output", str(tmp_path / "maps")]),
                              (query_memory, "query_memory.py", ["--class", "mug"])):
        line = one_line_error(capsys, tool, ["--config-file", SYNTHETIC_IMPLICIT_OBJECT, "--memory", missing] + extra,
                              prog)
        assert "missing.pth: no such file" in line


def test_debug_shows_the_traceback_and_a_bug_keeps_it(tmp_path, monkeypatch, capsys):
    argv = ["--config-file", SYNTHETIC_IMPLICIT_OBJECT, "--input", str(tmp_path / "nowhere"), "--output",
            str(tmp_path / "out"), "MODEL.WEIGHTS", ""]
    with pytest.raises(FileNotFoundError, match="nowhere"):
        run_tool(run_stream.main, argv + ["--debug"], prog="run_stream.py")
    monkeypatch.setenv("DETIC_MEMORY_DEBUG", "1")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        run_tool(run_stream.main, argv, prog="run_stream.py")
    monkeypatch.delenv("DETIC_MEMORY_DEBUG")

    def buggy(argv):
        raise RuntimeError("an index out of range inside the model")

    with pytest.raises(RuntimeError):  # not a user's mistake: the traceback is what a bug report needs
        run_tool(buggy, [], prog="tool")
    assert run_tool(lambda argv: None, []) == 0 and run_tool(lambda argv: 3, []) == 3


def test_a_misspelt_key_names_the_nearest_keys_from_the_command_line_and_from_a_file(tmp_path):
    near = nearest_keys(load_config(SYNTHETIC_IMPLICIT_OBJECT, freeze=False), "MODEL.MEMORY.SCORE_THRES")
    assert near[0] == "MODEL.MEMORY.SCORE_THRESH"
    assert nearest_keys(load_config(SYNTHETIC_IMPLICIT_OBJECT), "MODEL.MEMORY.MAXCELLS")[0] == "MODEL.MEMORY.MAX_CELLS"
    with pytest.raises(ConfigError, match=r"the command line's overrides: no config key MODEL.MEMORY.CELLSIZE; did you "
                                          r"mean MODEL.MEMORY.CELL_SIZE"):
        load_config(SYNTHETIC_IMPLICIT_OBJECT, ["MODEL.MEMORY.CELLSIZE", "0.1"])
    config = tmp_path / "typo.yaml"
    config.write_text(f"_BASE_: {SYNTHETIC_IMPLICIT_OBJECT}\nMODEL:\n  MEMORY:\n    ON_FUL: evict\n")
    with pytest.raises(ConfigError, match=r"typo.yaml: no config key MODEL.MEMORY.ON_FUL; did you mean "
                                          r"MODEL.MEMORY.ON_FULL"):
        load_config(str(config))
    with pytest.raises(ConfigError, match="an odd number of words"):
        load_config(SYNTHETIC_IMPLICIT_OBJECT, ["MODEL.MEMORY.CELL_SIZE"])


def test_every_tools_help_keeps_its_example_lines(capsys):
    """A docstring's shell examples, continued with a backslash, stay on their own lines in ``--help``."""
    for name in ("run_stream", "export_map", "query_memory", "make_synthetic", "play_bag", "precompute_memory",
                 "convert_rgbd_folder", "convert_paper_hdf5", "dump_text_embeddings", "validate_dataset",
                 "select_checkpoint", "memory_outputs"):
        tool = helpers.load_tool(name)
        capsys.readouterr()
        with pytest.raises(SystemExit):
            tool.main(["--help"])
        text = capsys.readouterr().out
        source = open(os.path.join(REPO, "tools", f"{name}.py")).read().split('"""')[1]  # as written
        examples = [line.strip() for line in source.splitlines() if line.strip().startswith("python ")]
        assert examples, name
        for example in examples:
            assert example in [line.strip() for line in text.splitlines()], (name, example)


@pytest.mark.slow
def test_a_run_from_the_command_line_prints_no_warning_a_user_cannot_act_on(bag, tmp_path):
    """Detectron2's torch.jit.script FutureWarnings at import and torch's meshgrid notice on the first frame (from
    Detectron2's, CenterNet2's and Detic's calls) are not the user's concern: a fresh process shows none."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO)
    env.pop("PYTHONWARNINGS", None)
    out = str(tmp_path / "out")
    for cmd in ([os.path.join(REPO, "tools", "run_stream.py"), "--config-file", SYNTHETIC_IMPLICIT_OBJECT, "--input",
                 bag, "--output", out, "--no-video", "MODEL.WEIGHTS", ""],
                [os.path.join(REPO, "tools", "export_map.py"), "--config-file", SYNTHETIC_IMPLICIT_OBJECT, "--memory",
                 os.path.join(out, "memory.pth"), "--output", str(tmp_path / "maps")]):
        done = subprocess.run([sys.executable] + cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        noise = [line for line in done.stderr.splitlines() if "Warning" in line or "warnings.warn" in line]
        assert not noise, noise
