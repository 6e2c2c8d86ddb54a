"""The benchmark's research switches (embodied_bench.diagnostics), checked by hand: MODEL.MEMORY.ORACLE_WRITE (the
upper bounds that write ground truth instead of detections), WRITTEN_FEATURE (a detection written as its class text
embedding), MIN_OCCUPANCY (the gated memory from the config; the gate itself in test_memory_implicit_object.py),
WRITE_IN_TRAINING; and, with every switch off, the plugin's own model output for output and write for write."""
import os

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from detectron2.data import DatasetCatalog
from detectron2.structures import Boxes, Instances

from detic_memory import build_model as build_plugin_model
from detic_memory.data import build_dataset_mapper, register_embodied_dataset
from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.modeling.object_embeddings import last_box_stage
from embodied_bench.diagnostics import benchmark_test_mapper
from embodied_bench.diagnostics import build_benchmark_model as build_model
from embodied_bench.synthetic.generate import generate_split

from helpers import REPO, H, K, W, cfg_with_oracle, read_back, wall_frame


def test_ground_truth_boxes_with_the_models_own_embeddings():
    torch.manual_seed(0)
    model = build_model(cfg_with_oracle("model_embedding")).eval()
    item = wall_frame()
    with torch.no_grad():
        detections = model([item])[0]["instances"]
        # the hand pipeline for z_o of the ground-truth box: empty memory, so the enhanced features are the base's
        features = model.backbone.base(model.preprocess_image([item]).tensor)
        heads = model.roi_heads
        pooled = heads.box_pooler([features[f] for f in heads.box_in_features], [item["instances"].gt_boxes])
        z = torch.flatten(heads.box_head(pooled), 1)  # Faster R-CNN: the box head's feature (no text space)
    assert len(detections) > 0  # the detector detected things, and none of them was written
    z_m = read_back(model, item)
    # cells of the box: columns 0..63 lie in cells -10..-1 to the side at 2 m (0.2 m cells: 6.4 columns each);
    # column 64 lies at +0.016 m, in cell 0. Only the box's cells hold memory, each the box's one z_o.
    written = (z_m.abs().sum(0) > 0).all(0)
    assert torch.equal(written, torch.arange(W) <= 63)
    torch.testing.assert_close(z_m[:, 48, 10], z[0], rtol=1e-4, atol=1e-5)


def test_ground_truth_with_the_text_embedding_of_its_class():
    torch.manual_seed(0)
    model = build_model(cfg_with_oracle("text_embedding", zero_shot=True)).eval()
    item = wall_frame()
    with torch.no_grad():
        model([item])
    z_m = read_back(model, item)
    mp3d = torch.from_numpy(np.load(os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")).astype(np.float32))
    torch.testing.assert_close(z_m[:, 48, 0], F.normalize(mp3d[3], dim=0))  # class 3 = row 3: "fireplace"
    assert torch.all(z_m[:, :, 64:] == 0)


def test_oracle_errors():
    model = build_model(cfg_with_oracle("model_embedding")).eval()
    with pytest.raises(KeyError, match=r"batched_inputs\[0\] has no 'instances': MODEL.MEMORY.ORACLE_WRITE"):
        with torch.no_grad():
            model([wall_frame(with_truth=False)])
    with pytest.raises(ValueError, match="ORACLE_WRITE='text_embedding' needs a box predictor with class text"):
        build_model(cfg_with_oracle("text_embedding"))
    with pytest.raises(ValueError, match="ORACLE_WRITE='boxes': expected one of"):
        build_model(cfg_with_oracle("boxes"))
    cfg = cfg_with_oracle("model_embedding")
    cfg.MODEL.MEMORY.TYPE = "implicit_pixel"
    with pytest.raises(ValueError, match="implicit pixel memory writes pixel features"):
        build_model(cfg)


def test_contradictory_memory_configs_are_refused():
    cfg = cfg_with_oracle("")
    cfg.MODEL.MEMORY.PERSIST = "episode"
    build_model(cfg)  # episode memory, nothing precomputed: fine
    cfg.MODEL.MEMORY.PRECOMPUTED_PATH = "output/x/precomputed_memory.pth"
    with pytest.raises(ValueError, match=r"PERSIST='episode' with MODEL.MEMORY.PRECOMPUTED_PATH='output/x/precomputed"):
        build_model(cfg)
    cfg.MODEL.MEMORY.PERSIST, cfg.MODEL.MEMORY.PRECOMPUTED_PATH = "scene", ""
    cfg.MODEL.MEMORY.PRECOMPUTED_EXCLUDE = "frame"
    with pytest.raises(ValueError, match="PRECOMPUTED_EXCLUDE='frame': expected '' or 'episode'"):
        build_model(cfg)
    cfg.MODEL.MEMORY.PRECOMPUTED_EXCLUDE, cfg.MODEL.MEMORY.WRITE_IN_TRAINING = "episode", True
    with pytest.raises(ValueError, match="WRITE_IN_TRAINING's writes would be lost"):
        build_model(cfg)
    cfg.MODEL.MEMORY.WRITE_IN_TRAINING, cfg.MODEL.MEMORY.TYPE = False, "implicit_pixel"
    with pytest.raises(ValueError, match="not MODEL.MEMORY.TYPE='implicit_pixel'"):
        build_model(cfg)
    cfg.MODEL.MEMORY.PRECOMPUTED_EXCLUDE = ""
    cfg.MODEL.MEMORY.TYPE = "explicit_object"  # a plain Faster R-CNN has no class text embeddings to decode with
    with pytest.raises(ValueError, match="TYPE='explicit_object' needs class text embeddings"):
        build_model(cfg)


def test_the_benchmarks_test_mapper_keeps_annotations_only_for_the_oracle(tmp_path):
    folder = tmp_path / "split"
    generate_split(str(folder), "test", 1, 1, 2, (64, 48), seed=3, progress=False)
    register_embodied_dataset("oracle_mapper_split", str(folder / "annotations.json"))
    record = next(d for d in DatasetCatalog.get("oracle_mapper_split") if d["annotations"])
    cfg = cfg_with_oracle("model_embedding")
    cfg.INPUT.MIN_SIZE_TEST, cfg.INPUT.MAX_SIZE_TEST = 48, 64
    kept = benchmark_test_mapper(cfg)(record)
    assert len(kept["instances"]) == len([a for a in record["annotations"] if not a.get("iscrowd", 0)])
    assert "instances" not in build_dataset_mapper(cfg, is_train=False)(record)  # the plugin's mapper: never
    cfg.MODEL.MEMORY.ORACLE_WRITE = ""
    assert benchmark_test_mapper(cfg) is None  # the plugin's mapper then


def test_online_oracle_writes_during_training():
    from detectron2.utils.events import EventStorage

    cfg = cfg_with_oracle("model_embedding")
    cfg.MODEL.MEMORY.WRITE_IN_TRAINING = True
    torch.manual_seed(0)
    model = build_model(cfg).train()
    with EventStorage(0):
        model([wall_frame()])
    z_m = read_back(model, wall_frame())
    assert torch.equal((z_m.abs().sum(0) > 0).all(0), torch.arange(W) <= 63)  # the ground-truth box, as at test


def test_matched_oracle_writes_only_the_objects_the_detector_found():
    from detic_memory.modeling.memory_backbone import MemoryContext

    model = build_model(cfg_with_oracle("matched_text_embedding", zero_shot=True)).eval()
    model.memory_score_thresh = 0.3
    item = wall_frame()
    truth = Instances((H, W))
    truth.gt_boxes = Boxes(torch.tensor([[0.0, 0.0, 64.0, 96.0], [64.0, 0.0, 128.0, 96.0], [0.0, 0.0, 32.0, 48.0]]))
    truth.gt_classes = torch.tensor([3, 5, 7])
    item["instances"] = truth
    dets = Instances((H, W))
    # object 0: found (IoU 0.9 with box 0, its class, 0.8 > tau_s); object 1: a detection on it, wrong class;
    # object 2: a detection of its class on it, scoring 0.2 (below tau_s)
    dets.pred_boxes = Boxes(torch.tensor([[0.0, 0.0, 64.0, 86.4], [64.0, 0.0, 128.0, 96.0], [0.0, 0.0, 32.0, 48.0]]))
    dets.pred_classes = torch.tensor([3, 6, 7])
    dets.scores = torch.tensor([0.8, 0.9, 0.2])
    context = MemoryContext(states=[], depth=torch.zeros(1, H, W), intrinsics=K[None], pose=torch.eye(4)[None])
    context.detections = [dets]
    (written,) = model._oracle_detections(context, [item])
    assert written.pred_classes.tolist() == [3]
    torch.testing.assert_close(written.pred_boxes.tensor, truth.gt_boxes.tensor[:1])
    mp3d = torch.from_numpy(np.load(os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")).astype(np.float32))
    torch.testing.assert_close(written.pred_embeddings[0], F.normalize(mp3d[3], dim=0))
    dets.scores = torch.tensor([0.3, 0.9, 0.9])  # object 0's detection now at tau_s exactly (not above); object 2's above
    (written,) = model._oracle_detections(context, [item])
    assert written.pred_classes.tolist() == [7]


def test_true_positive_oracle_writes_the_detections_that_hit_an_object_of_their_class():
    from detic_memory.modeling.memory_backbone import MemoryContext

    model = build_model(cfg_with_oracle("true_positive_text_embedding", zero_shot=True)).eval()
    item = wall_frame()  # one ground-truth box over columns 0..63, class 3
    dets = Instances((H, W))
    # a hit (IoU 0.9, class 3), the right place with the wrong class, and class 3 far off (IoU 0)
    dets.pred_boxes = Boxes(torch.tensor([[0.0, 0.0, 64.0, 86.4], [0.0, 0.0, 64.0, 96.0], [80.0, 0.0, 128.0, 96.0]]))
    dets.pred_classes = torch.tensor([3, 4, 3])
    dets.scores = torch.tensor([0.8, 0.9, 0.7])
    context = MemoryContext(states=[], depth=torch.zeros(1, H, W), intrinsics=K[None], pose=torch.eye(4)[None])
    context.detections = [dets]
    (written,) = model._oracle_detections(context, [item])
    torch.testing.assert_close(written.pred_boxes.tensor, dets.pred_boxes.tensor[:1])  # the detection's own box
    assert written.scores.tolist() == [pytest.approx(0.8)] and written.pred_classes.tolist() == [3]
    mp3d = torch.from_numpy(np.load(os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")).astype(np.float32))
    torch.testing.assert_close(written.pred_embeddings[0], F.normalize(mp3d[3], dim=0))


def class_embedding_cfg():
    cfg = cfg_with_oracle("", zero_shot=True)  # the detector's own detections, no ground truth
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = "class_embedding"
    cfg.TEST.DETECTIONS_PER_IMAGE = 1  # one detection: every cell it covers holds exactly its vector
    return cfg


def test_a_detection_is_written_as_its_class_text_embedding():
    torch.manual_seed(0)
    model = build_model(class_embedding_cfg()).eval()
    item = wall_frame(with_truth=False)
    with torch.no_grad():
        det = model([item])[0]["instances"]
    assert len(det) == 1
    mp3d = torch.from_numpy(np.load(os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")).astype(np.float32))
    expected = F.normalize(mp3d[int(det.pred_classes[0])], dim=0)
    z_m = read_back(model, item)
    written = (z_m.abs().sum(0) > 0).all(0)  # the columns whose cells the box's wall pixels landed in
    assert written.any()
    column = int(torch.nonzero(written)[0])
    torch.testing.assert_close(z_m[:, 48, column], expected)
    # and not z_o: the detection's own embedding points elsewhere
    assert F.cosine_similarity(det.pred_embeddings[0], expected, dim=0) < 0.99


def test_class_embedding_write_refuses_what_it_cannot_do():
    cfg = cfg_with_oracle("")  # a linear classifier: no class text embeddings
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = "class_embedding"
    with pytest.raises(ValueError, match="WRITTEN_FEATURE='class_embedding' needs a box predictor with class text"):
        build_model(cfg)
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = "logits"
    with pytest.raises(ValueError, match="WRITTEN_FEATURE='logits': expected one of"):
        build_model(cfg)
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.ORACLE_WRITE = "model_embedding"
    with pytest.raises(ValueError, match="contradicts MODEL.MEMORY.ORACLE_WRITE='model_embedding'"):
        build_model(cfg)
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.TYPE = "explicit_object"
    with pytest.raises(ValueError, match="not\\s+MODEL.MEMORY.TYPE='explicit_object'"):
        build_model(cfg)


def test_the_config_builds_the_occupancy_gated_memory():
    cfg = cfg_with_oracle("")
    cfg.MODEL.MEMORY.MIN_OCCUPANCY = 0.4
    model = build_model(cfg)
    assert model.memory.min_occupancy == 0.4
    assert model.memory.init_state().aux_fields == {"object_views": torch.float32}
    assert build_model(cfg_with_oracle("")).memory.init_state().aux_fields == {}  # off: the paper's state


@pytest.mark.parametrize("key, memory_type, value, message", [
    ("MIN_OCCUPANCY", "implicit_object", 1.5, r"MIN_OCCUPANCY=1.5 must be in \[0, 1\]"),
    ("MIN_OCCUPANCY", "explicit_object", 0.4, r"MIN_OCCUPANCY=0.4 gates the implicit object memory's read; "
                                              r"MODEL.MEMORY.TYPE='explicit_object' has OCCUPANCY_THRESH"),
    ("MIN_OCCUPANCY", "implicit_pixel", 0.4, r"'implicit_pixel' has no object cells"),
])
def test_the_occupancy_gate_refuses_what_the_memory_cannot_do(key, memory_type, value, message):
    cfg = cfg_with_oracle("", zero_shot=True)
    cfg.MODEL.MEMORY.TYPE = memory_type
    cfg.MODEL.MEMORY[key] = value
    with pytest.raises(ValueError, match=message):
        build_model(cfg)


@pytest.mark.slow
def test_with_every_switch_off_it_is_the_plugins_model():
    """The same weights and frames: the same detections and the same memory, bit for bit, as the plugin's own
    EmbodiedDetector (its hooks at their defaults)."""
    for zero_shot in (False, True):
        cfg = cfg_with_oracle("", zero_shot=zero_shot)
        torch.manual_seed(0)
        plugin = build_plugin_model(cfg).eval()
        bench = build_model(cfg).eval()
        assert type(plugin).__name__ == "EmbodiedGeneralizedRCNN"
        assert type(bench).__name__ == "DiagnosticEmbodiedGeneralizedRCNN"
        bench.load_state_dict(plugin.state_dict())
        frames = [wall_frame(with_truth=False), dict(wall_frame(with_truth=False),
                                                     pose=pose_from_xyz_theta(0.3, 0.1, 1.25, 0.2))]
        with torch.no_grad():
            for item in frames:
                a, b = plugin([item])[0]["instances"], bench([item])[0]["instances"]
                assert len(a) > 0
                for name in ("pred_boxes", "scores", "pred_classes", "pred_embeddings"):
                    x, y = a.get(name), b.get(name)
                    x, y = getattr(x, "tensor", x), getattr(y, "tensor", y)
                    assert torch.equal(x, y), name
        got, want = bench.memory_store.get("room").state_dict(), plugin.memory_store.get("room").state_dict()
        assert set(got) == set(want)
        assert all(torch.equal(got[k], want[k]) if torch.is_tensor(want[k]) else got[k] == want[k] for k in want)
        assert plugin.memory_store.get("room").num_feature_rows > 0


def box_feature_cfg(written, embedding="final_box"):
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = written
    cfg.MODEL.MEMORY.OBJECT_EMBEDDING = embedding
    return cfg


@pytest.mark.parametrize("written", ["box_feature", "box_feature_and_embedding"])
def test_a_detection_is_written_as_its_box_feature(written):
    torch.manual_seed(0)
    model = build_model(box_feature_cfg(written)).eval()
    heads = model.roi_heads
    box_head, box_predictor = last_box_stage(heads)
    width = box_head.output_shape.channels  # the box head's width (a fully connected head)
    embedding_dim = box_predictor.embedding_dim
    assert model.memory.feature_dim == width + (embedding_dim if written == "box_feature_and_embedding" else 0)
    item = wall_frame(with_truth=False)
    with torch.no_grad():
        det = model([item])[0]["instances"]
        # by hand: the final box pooled from the base's features (the memory is empty before the frame) through
        # the last stage's box head, then projected into the text space by its box predictor
        features = model.backbone.base(model.preprocess_image([item]).tensor)
        pooled = heads.box_pooler([features[f] for f in heads.box_in_features], [det.pred_boxes])
        x = torch.flatten(box_head(pooled), 1)[0]
        z = box_predictor.embed(x[None])[0]
    assert len(det) == 1
    torch.testing.assert_close(det.pred_box_features[0], x, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(det.pred_embeddings[0], z, rtol=1e-4, atol=1e-5)  # z_o is still W x
    expected = x if written == "box_feature" else torch.cat([F.normalize(x, dim=0), F.normalize(z, dim=0)])
    z_m = read_back(model, item)
    written_cells = (z_m.abs().sum(0) > 0).all(0)
    assert written_cells.any()
    column = int(torch.nonzero(written_cells)[0])
    torch.testing.assert_close(z_m[:, 48, column], expected, rtol=1e-4, atol=1e-5)


def test_the_scored_box_feature_is_what_z_o_was_projected_from():
    torch.manual_seed(0)
    model = build_model(box_feature_cfg("box_feature", embedding="scored")).eval()
    with torch.no_grad():
        det = model([wall_frame(with_truth=False)])[0]["instances"]
        z = last_box_stage(model.roi_heads)[1].embed(det.pred_box_features)
    assert len(det) == 1 and det.pred_box_features.shape[1] == model.memory.feature_dim
    assert torch.equal(z, det.pred_embeddings)  # the same rows through the same projection


def test_the_plugin_records_no_box_features_unless_asked():
    torch.manual_seed(0)
    model = build_model(class_embedding_cfg()).eval()
    with torch.no_grad():
        det = model([wall_frame(with_truth=False)])[0]["instances"]
    assert not det.has("pred_box_features")


def test_box_feature_writes_refuse_what_they_cannot_do():
    cfg = box_feature_cfg("box_feature")
    cfg.MODEL.MEMORY.ORACLE_WRITE = "text_embedding"
    with pytest.raises(ValueError, match="WRITTEN_FEATURE='box_feature' writes the detections' box features"):
        build_model(cfg)
    cfg = box_feature_cfg("box_feature_and_embedding")
    cfg.MODEL.MEMORY.FEATURE_DIM = 512
    with pytest.raises(ValueError, match="set MODEL.MEMORY.FEATURE_DIM to 0, not 512"):
        build_model(cfg)
    cfg = box_feature_cfg("box_feature")
    cfg.MODEL.MEMORY.TYPE = "explicit_object"
    with pytest.raises(ValueError, match="not\\s+MODEL.MEMORY.TYPE='explicit_object'"):
        build_model(cfg)


def test_episode_parts_of_a_memory_that_evicted_are_refused_naming_the_keys():
    """An episode's part subtracted from a scene whose memory dropped cells is not what the other episodes wrote:
    the recorder refuses the walk at the first episode it closes after an eviction."""
    from detic_memory.memory import ImplicitObjectMemory
    from embodied_bench.diagnostics import EpisodePartsStore
    from embodied_bench.diagnostics.memory import EpisodePartsRecorder

    memory = ImplicitObjectMemory(feature_dim=4, max_cells=5, on_full="evict", evict_fraction=0.0)
    store = EpisodePartsStore(memory)
    recorder = EpisodePartsRecorder(store)
    recorder.before([{"stream_id": "s", "episode_id": 0}])
    store.state("s", 0).observe(torch.tensor([1, 2, 3, 4]))  # 4 cells: within the cap
    recorder.before([{"stream_id": "s", "episode_id": 1}])  # episode 0 closed, nothing evicted: its part recorded
    assert sorted(store.episode_parts["s"]) == [0]
    state = store.state("s", 1)
    state.observe(torch.tensor([5, 6, 7]))  # 7 cells for 5: the 2 seen least recently go
    assert state.num_cells == 5 and state.cells_evicted == 2
    with pytest.raises(ValueError, match=r"PRECOMPUTED_EXCLUDE 'episode': the precomputed memory of stream 's' evicted "
                                         r"2 cells \(MODEL.MEMORY.MAX_CELLS=5"):
        recorder.finish()
    assert memory.init_state().load_state_dict(state.state_dict()).cells_evicted == 2  # saved with the state
