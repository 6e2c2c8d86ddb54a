"""Run-time vocabularies (detic_memory.vocabulary): CLIP's text encoder from a weights file through the clip
package's own loader (a small random CLIP model stands in for ViT-B-32.pt), Detic's prompt, the embedding cache,
the errors, the built-in vocabularies, and a detector and its memories that change vocabulary."""
import os

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import detic_memory.vocabulary as vocab
from detic_memory import EmbodiedPredictor
from detic_memory.config import load_config
from detic_memory.data.format import load_json
from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.maps.semantic_map import cell_classes
from detic_memory.memory.grid import decode_cell_keys
from detic_memory.modeling.object_embeddings import text_embeddings

from helpers import REPO, load_tool, write_synthetic_recording, write_tiny_clip

SYNTHETIC = os.path.join(REPO, "configs", "synthetic")
IMPLICIT = os.path.join(SYNTHETIC, "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
EXPLICIT = os.path.join(SYNTHETIC, "Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml")
K = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])


def reference_text_embeddings(weights, texts):
    """CLIP's encode_text on the model built straight from the weights file (no project code), L2-normalised."""
    import clip

    model = clip.model.build_model(torch.load(weights, map_location="cpu", weights_only=True)).float().eval()
    with torch.no_grad():
        return F.normalize(model.encode_text(clip.tokenize(texts)).float(), dim=1)


@pytest.fixture
def cache(tmp_path):
    return str(tmp_path / "cache")


def test_names_are_encoded_with_detics_prompt_as_512d_unit_vectors(tiny_clip, cache, tmp_path):
    v = vocab.encode_vocabulary(["chest_of_drawers", "mug", "laptop"], tiny_clip, cache_dir=cache)
    assert v.names == ["chest_of_drawers", "mug", "laptop"] and v.embeddings.shape == (3, 512)
    assert v.embeddings.dtype == torch.float32
    torch.testing.assert_close(v.embeddings.norm(dim=1), torch.ones(3))
    # "a " + the name, underscores as spaces: exactly CLIP's embeddings of those three sentences
    expected = reference_text_embeddings(tiny_clip, ["a chest of drawers", "a mug", "a laptop"])
    torch.testing.assert_close(v.embeddings, expected, atol=1e-5, rtol=0)
    assert torch.linalg.matrix_rank(v.embeddings) == 3  # three different names, three different vectors
    # the same weights as a TorchScript archive (the format of OpenAI's ViT-B-32.pt) give the same embeddings
    archive = write_tiny_clip(str(tmp_path / "tiny_clip_jit.pt"), jit=True)
    torch.testing.assert_close(vocab.encode_vocabulary(["mug"], archive, cache_dir=cache).embeddings,
                               v.embeddings[1:2], atol=1e-6, rtol=0)
    # another prompt is another text
    photo = vocab.encode_vocabulary(["mug"], tiny_clip, prompt="a photo of a {}", cache_dir=cache)
    torch.testing.assert_close(photo.embeddings, reference_text_embeddings(tiny_clip, ["a photo of a mug"]),
                               atol=1e-5, rtol=0)


def test_a_second_encoding_comes_from_the_cache(tiny_clip, cache, monkeypatch, tmp_path):
    weights = str(tmp_path / "clip.pt")
    with open(tiny_clip, "rb") as src, open(weights, "wb") as dst:
        dst.write(src.read())
    first = vocab.encode_vocabulary(["sofa", "bed"], weights, cache_dir=cache)
    entries = os.listdir(os.path.join(cache, "text_embeddings"))
    assert len(entries) == 1 and entries[0].endswith(".npz")

    def no_encoder(*args, **kwargs):
        raise AssertionError("CLIP was loaded although the embeddings are cached")

    monkeypatch.setattr(vocab, "_clip_model", no_encoder)
    assert torch.equal(vocab.encode_vocabulary(["sofa", "bed"], weights, cache_dir=cache).embeddings,
                       first.embeddings)
    # other names, another prompt, or another weights file (same path, new contents) are encoded again
    for call in (lambda: vocab.encode_vocabulary(["bed", "sofa"], weights, cache_dir=cache),
                 lambda: vocab.encode_vocabulary(["sofa", "bed"], weights, prompt="{}", cache_dir=cache)):
        with pytest.raises(AssertionError, match="CLIP was loaded"):
            call()
    os.utime(weights, ns=(1, 1))
    with pytest.raises(AssertionError, match="CLIP was loaded"):
        vocab.encode_vocabulary(["sofa", "bed"], weights, cache_dir=cache)


def test_without_weights_the_error_says_what_to_pass(monkeypatch, tmp_path, cache):
    monkeypatch.delenv(vocab.CLIP_WEIGHTS_ENV, raising=False)
    with pytest.raises(FileNotFoundError, match=r"--clip-weights PATH .*DETIC_MEMORY_CLIP_WEIGHTS.*precomputed \.npy"):
        vocab.encode_vocabulary(["mug"], cache_dir=cache)
    with pytest.raises(FileNotFoundError, match=r"--clip-weights /no/clip\.pt: no such file"):
        vocab.encode_vocabulary(["mug"], "/no/clip.pt", cache_dir=cache)
    monkeypatch.setenv(vocab.CLIP_WEIGHTS_ENV, "/no/env_clip.pt")
    with pytest.raises(FileNotFoundError, match=r"DETIC_MEMORY_CLIP_WEIGHTS /no/env_clip\.pt: no such file"):
        vocab.encode_vocabulary(["mug"], cache_dir=cache)
    garbage = tmp_path / "not_clip.pt"
    garbage.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not_clip.pt: cannot be loaded as CLIP weights"):
        vocab.encode_vocabulary(["mug"], str(garbage), cache_dir=cache)
    assert not os.path.exists(cache)  # nothing half-written


def test_the_environment_variable_names_the_weights(tiny_clip, monkeypatch, cache):
    monkeypatch.setenv(vocab.CLIP_WEIGHTS_ENV, tiny_clip)
    torch.testing.assert_close(vocab.encode_vocabulary(["mug"], cache_dir=cache).embeddings,
                               reference_text_embeddings(tiny_clip, ["a mug"]), atol=1e-5, rtol=0)


def test_names_from_text_and_files(tmp_path):
    assert vocab.parse_names(" chair, mug ,laptop,") == ["chair", "mug", "laptop"]
    with pytest.raises(ValueError, match=r"duplicate class names \['mug'\]"):
        vocab.parse_names("mug,chair,mug")
    with pytest.raises(ValueError, match="no class names"):
        vocab.parse_names(" , ")
    txt = tmp_path / "names.txt"
    txt.write_text("# kitchen\nmug\n\nkettle\n")
    assert vocab.read_names_file(str(txt)) == ["mug", "kettle"]
    js = tmp_path / "names.json"
    js.write_text('["mug", 3]')
    with pytest.raises(ValueError, match="names.json: expected a JSON list of class names"):
        vocab.read_names_file(str(js))
    with pytest.raises(FileNotFoundError, match="missing.txt"):
        vocab.read_names_file(str(tmp_path / "missing.txt"))
    npy = str(tmp_path / "two.npy")
    np.save(npy, np.array([[3.0, 4.0], [0.0, 2.0]], dtype=np.float32))
    v = vocab.vocabulary_from_file(["a", "b"], npy)
    torch.testing.assert_close(v.embeddings, torch.tensor([[0.6, 0.8], [0.0, 1.0]]))
    with pytest.raises(ValueError, match=r"two.npy: 2 rows of text embeddings for 3 names"):
        vocab.vocabulary_from_file(["a", "b", "c"], npy)


def test_builtin_vocabularies_are_the_shipped_clip_tables():
    coco = vocab.builtin_vocabulary("coco")
    assert len(coco) == 80 and coco.names[:3] == ["person", "bicycle", "car"] and coco.names[-1] == "toothbrush"
    table = np.load(os.path.join(REPO, "datasets", "metadata", "coco_clip_a+cname.npy")).astype(np.float64)
    np.testing.assert_allclose(coco.embeddings[2].numpy(), table[2] / np.linalg.norm(table[2]), atol=1e-6)
    # the names and the rows agree: CLIP puts car next to truck and cat next to dog
    sim = coco.embeddings @ coco.embeddings.T
    sim.fill_diagonal_(-1)
    assert coco.names[int(sim[coco.names.index("car")].argmax())] == "truck"
    assert coco.names[int(sim[coco.names.index("cat")].argmax())] == "dog"
    lvis = vocab.builtin_vocabulary("lvis")
    assert len(lvis) == 1203 and lvis.names[0] == "aerosol_can"
    assert vocab.builtin_vocabulary("mp3d").names[:2] == ["bed", "stool"]
    with pytest.raises(ValueError, match="no built-in vocabulary 'imagenet'"):
        vocab.builtin_vocabulary("imagenet")


def frame(index):
    rng = np.random.default_rng(index)
    return (rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), np.full((48, 64), 2.0, dtype=np.float32), K,
            pose_from_xyz_theta(0.0, 0.0, 1.25, 0.3 * index).numpy())


def predictor(config_file):
    cfg = load_config(config_file, ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                                    "MODEL.MEMORY.SCORE_THRESH", "0.0", "INPUT.MIN_SIZE_TEST", "48",
                                    "INPUT.MAX_SIZE_TEST", "64", "MODEL.MEMORY.PROJ_INIT", "xavier"])
    torch.manual_seed(0)
    return EmbodiedPredictor(cfg)


def test_the_predictor_detects_the_new_vocabulary_and_its_memory_reads_over_it(tiny_clip, cache):
    p = predictor(IMPLICIT)
    assert p.class_names is None and text_embeddings(p.model.roi_heads).shape == (15, 512)
    for k in range(2):
        p(*frame(k), stream_id="kitchen")
    state = p.memory_store.get("kitchen")
    written = {k: v.clone() for k, v in state.state_dict().items() if torch.is_tensor(v)}
    assert state.num_feature_rows > 0

    v = p.set_vocabulary(["mug", "laptop", "chair"], clip_weights=tiny_clip, cache_dir=cache)
    assert p.class_names == ["mug", "laptop", "chair"] and p.cfg.MODEL.ROI_HEADS.NUM_CLASSES == 3
    torch.testing.assert_close(text_embeddings(p.model.roi_heads), v.embeddings)
    # the memory is not rewritten ...
    for key, value in written.items():
        assert torch.equal(state.state_dict()[key], value), key
    # ... it is read over the new words: each object cell's class is the nearest (cosine) of the three
    cells, labels = cell_classes(state, text_embeddings(p.model.roi_heads))
    n = state.num_cells
    rows = state.feature_index[:n].numpy()
    mean = np.zeros((n, 512))
    mean[rows >= 0] = state.features[rows[rows >= 0]].double().numpy() / state.counts[:n].numpy()[rows >= 0, None]
    has = np.abs(mean).sum(1) > 0
    expected = np.where(has, (mean @ v.embeddings.double().numpy().T).argmax(1), -1)
    assert has.any() and labels.tolist() == expected.tolist()
    # and the next frames detect the three classes, and write on the same memory
    instances = p(*frame(2), stream_id="kitchen")
    assert len(instances) > 0 and set(instances.pred_classes.tolist()) <= {0, 1, 2}
    assert instances.scores.shape == (len(instances),) and p.memory_store.get("kitchen").num_cells >= n
    with pytest.raises(ValueError, match="the vocabulary's embeddings are 2-d but the classifier's are 512-d"):
        p.set_vocabulary(["a", "b"], embeddings=np.eye(2, dtype=np.float32))


def test_the_explicit_memory_relabels_its_cells_with_the_new_vocabulary(tiny_clip, cache):
    p = predictor(EXPLICIT)
    for k in range(2):
        p(*frame(k), stream_id="kitchen")
    state = p.memory_store.get("kitchen")
    v = p.set_vocabulary(["mug", "laptop", "chair", "kettle"], clip_weights=tiny_clip, cache_dir=cache)
    torch.testing.assert_close(p.model.memory.class_embeddings, v.embeddings)
    # Eq. 11-12 by hand: occupied where ||M|| / V >= tau_o, labelled by the nearest class text embedding
    n = state.num_cells
    rows = state.feature_index[:n].numpy()
    m = np.zeros((n, 512))
    m[rows >= 0] = state.features[rows[rows >= 0]].double().numpy()
    occupied = (rows >= 0) & (np.linalg.norm(m, axis=1) / state.counts[:n].numpy() >= 0.4)
    expected = np.where(occupied, (m @ v.embeddings.double().numpy().T).argmax(1), -1)
    assert occupied.any() and p.model.memory.cell_labels(state).tolist() == expected.tolist()
    assert len(decode_cell_keys(state.keys[:n])) == n


run_stream = load_tool("run_stream")


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    return write_synthetic_recording(tmp_path_factory.mktemp("tum") / "walk", "tum", 1, 3)


OPTS = ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.MEMORY.SCORE_THRESH", "0.0"]


@pytest.mark.slow
def test_run_stream_with_a_vocabulary(walk, tiny_clip, tmp_path, monkeypatch, capsys):
    cache, out = str(tmp_path / "cache"), str(tmp_path / "run")
    monkeypatch.delenv(vocab.CLIP_WEIGHTS_ENV, raising=False)
    # no weights: said before any model is built
    with pytest.raises(FileNotFoundError, match="--clip-weights PATH"):
        run_stream.main(["--config-file", IMPLICIT, "--input", walk, "--output", out, "--vocabulary", "mug,laptop,chair",
                         "--embedding-cache", cache] + OPTS)
    args = ["--config-file", IMPLICIT, "--input", walk, "--vocabulary", "mug,laptop,chair", "--clip-weights", tiny_clip,
            "--embedding-cache", cache, "--no-video"]
    torch.manual_seed(0)
    assert run_stream.main(args + ["--output", out] + OPTS) == 0
    assert "vocabulary of 3 classes (clip:" in capsys.readouterr().out
    summary = load_json(os.path.join(out, "summary.json"))
    assert summary["vocabulary"]["names"] == ["mug", "laptop", "chair"] and summary["vocabulary"]["dim"] == 512
    assert summary["vocabulary"]["prompt"] == "a {}"
    detections = load_json(os.path.join(out, "detections.json"))
    assert detections and {d["category_id"] for d in detections} <= {1, 2, 3}
    # the stream's ground truth is in its own 15 classes: not scored against detections of three others
    assert "ap50" not in summary and not os.path.exists(os.path.join(out, "recall.json"))
    assert summary["ground_truth"].startswith("not evaluated")
    # the second run encodes nothing
    monkeypatch.setattr(vocab, "_clip_model", lambda *a, **k: pytest.fail("CLIP loaded although cached"))
    torch.manual_seed(0)
    assert run_stream.main(args + ["--output", str(tmp_path / "again")] + OPTS) == 0
    assert load_json(os.path.join(tmp_path, "again", "detections.json")) == detections


def test_run_stream_with_a_builtin_vocabulary_needs_no_weights(walk, tmp_path, monkeypatch):
    monkeypatch.delenv(vocab.CLIP_WEIGHTS_ENV, raising=False)
    out = str(tmp_path / "coco")
    assert run_stream.main(["--config-file", IMPLICIT, "--input", walk, "--output", out, "--vocabulary", "coco",
                            "--no-video", "--no-overlays", "--max-frames", "1"] + OPTS) == 0
    summary = load_json(os.path.join(out, "summary.json"))
    assert len(summary["vocabulary"]["names"]) == 80 and summary["vocabulary"]["source"] == "builtin:coco"


def test_models_a_vocabulary_cannot_change_say_why():
    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    from detic_memory import add_detic_memory_config, build_model

    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE, cfg.MODEL.RESNETS.DEPTH, cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = "cpu", 18, 64
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 20
    coco = vocab.builtin_vocabulary("mp3d")
    with pytest.raises(TypeError, match="does not classify with text embeddings"):
        vocab.set_model_vocabulary(build_model(cfg), coco.embeddings)  # Faster R-CNN's linear classifier
    cfg.MODEL.ROI_HEADS.NAME = "ZeroShotROIHeads"
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH = "datasets/metadata/mp3d_clip.npy"
    model = build_model(cfg)  # a box per class (CLS_AGNOSTIC_BBOX_REG False)
    before = text_embeddings(model.roi_heads).clone()
    with pytest.raises(ValueError, match="regresses boxes per class .20 classes.*CLS_AGNOSTIC_BBOX_REG True"):
        vocab.set_model_vocabulary(model, coco.embeddings[:3])
    assert torch.equal(text_embeddings(model.roi_heads), before)  # refused: nothing changed


def test_a_vocabulary_that_names_every_class_of_the_ground_truth_is_scored_on_it(walk, tmp_path):
    from detic_memory.runtime.stream_runner import _in_truth_classes

    # by hand: run classes [sofa, lamp, bed] onto ground-truth classes [bed, sofa]: lamp's detection is dropped
    frame = {"boxes": np.arange(12.0).reshape(3, 4), "scores": np.array([0.9, 0.8, 0.7]),
             "classes": np.array([0, 1, 2]), "gt_boxes": np.zeros((0, 4)), "gt_classes": np.zeros(0)}
    mapped = _in_truth_classes(frame, np.array([1, -1, 0]))
    assert mapped["classes"].tolist() == [1, 0] and mapped["scores"].tolist() == [0.9, 0.7]
    assert mapped["boxes"].tolist() == [[0, 1, 2, 3], [8, 9, 10, 11]]
    # the 20 Matterport3D rows hold the stream's 15 classes: AP50 and object recall over those 15
    out = str(tmp_path / "mp3d")
    assert run_stream.main(["--config-file", IMPLICIT, "--input", walk, "--output", out, "--vocabulary", "mp3d",
                            "--no-video", "--no-overlays"] + OPTS) == 0
    summary = load_json(os.path.join(out, "summary.json"))
    assert len(summary["vocabulary"]["names"]) == 20 and "ap50" in summary and "ground_truth" not in summary
    assert load_json(os.path.join(out, "recall.json"))["classes"] == list(load_json(
        os.path.join(walk, "annotations.json"))["categories"][k]["name"] for k in range(15))


def test_loading_clip_leaves_torchs_random_draws_as_they_were(tiny_clip):
    """The loader builds CLIP (drawing initial values) before it copies the weights in: from a fork of the random
    state, so a run that loads CLIP draws its untrained detector as a run that finds the embeddings cached does."""
    vocab._ENCODERS.clear()
    torch.manual_seed(3)
    expected = torch.rand(4)
    torch.manual_seed(3)
    vocab._clip_model(tiny_clip, "cpu")
    assert torch.equal(torch.rand(4), expected)
