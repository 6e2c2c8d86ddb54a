"""z_o of the final detections (``MODEL.MEMORY.OBJECT_EMBEDDING``): by default the feature the last box stage's
classifier scored for the detection's proposal (Eq. 3, no second ROI pass); ``final_box`` pools the final box again."""
import os

import pytest
import torch
import torch.nn.functional as F
from detectron2 import model_zoo
from detectron2.config import get_cfg
from detectron2.structures import Boxes, Instances

import detic_memory  # noqa: F401  (registers the plugin)
from detic_memory import add_detic_memory_config, build_model
from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.modeling.object_embeddings import ScoredBoxFeatures, compute_object_embeddings

from helpers import REPO

H, W = 96, 128
K = torch.tensor([[64.0, 0.0, 63.5], [0.0, 64.0, 47.5], [0.0, 0.0, 1.0]])


def frame(seed=0):
    return {
        "image": torch.randint(0, 256, (3, H, W), generator=torch.Generator().manual_seed(seed)).float(),
        "height": H, "width": W, "depth": torch.full((H, W), 2.0), "intrinsics": K.clone(),
        "pose": pose_from_xyz_theta(0.0, 0.0, 1.25, 0.0), "stream_id": "a", "episode_id": 0, "frame_index": 0,
    }


def zero_shot_faster_rcnn(mode):
    """Faster R-CNN R18-FPN with the zero-shot box predictor (sigmoid scores, class-specific box regression)."""
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE, cfg.MODEL.WEIGHTS = "cpu", ""
    cfg.MODEL.RESNETS.DEPTH, cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 18, 64
    cfg.MODEL.ROI_HEADS.NAME = "ZeroShotROIHeads"
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH = os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_ROWS = [0, 2, 3]
    cfg.MODEL.ROI_BOX_HEAD.USE_SIGMOID_CE = True
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0
    cfg.MODEL.RPN.POST_NMS_TOPK_TEST = 40
    cfg.TEST.DETECTIONS_PER_IMAGE = 20
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.SCORE_THRESH = 0.0
    cfg.MODEL.MEMORY.OBJECT_EMBEDDING = mode
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    assert not cfg.MODEL.ROI_BOX_HEAD.CLS_AGNOSTIC_BBOX_REG  # each class's own regressed box
    return model


def test_scored_z_o_gives_each_detection_its_own_score_by_eq3():
    """Standard ROI heads, sigmoid zero-shot classifier: a detection's score is sigmoid(T cos(z_o, z_l[c])) of the
    feature its proposal was scored on. The default z_o satisfies it for every detection; the re-pooled final box's
    z_o does not (it is the feature of another box)."""
    scored, final_box = zero_shot_faster_rcnn("scored"), zero_shot_faster_rcnn("final_box")
    final_box.load_state_dict(scored.state_dict())
    with torch.no_grad():
        a = scored([frame()])[0]["instances"]
        b = final_box([frame()])[0]["instances"]
    assert len(a) == 20 and len(a.pred_classes.unique()) > 1
    assert torch.equal(a.pred_boxes.tensor, b.pred_boxes.tensor) and torch.equal(a.scores, b.scores)
    classifier = scored.roi_heads.box_predictor.cls_score
    z_l = classifier.class_embeddings

    def eq3(z, classes):
        return torch.sigmoid(classifier.temperature * (F.normalize(z, dim=1) * z_l[classes]).sum(dim=1))

    torch.testing.assert_close(eq3(a.pred_embeddings, a.pred_classes), a.scores, rtol=1e-4, atol=1e-6)
    assert (eq3(b.pred_embeddings, b.pred_classes) - b.scores).abs().max() > 1e-3


def test_scored_z_o_is_the_last_cascade_stage_feature_of_the_detections_proposal():
    """CenterNet2's cascade (the paper's detector): each z_o is the last stage's projected box feature of the proposal
    whose regressed box is the detection's box; re-pooling the final box gives another feature."""
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(os.path.join(REPO, "configs", "Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml"))
    cfg.MODEL.DEVICE, cfg.MODEL.WEIGHTS = "cpu", ""
    cfg.MODEL.RESNETS.NORM = cfg.MODEL.FPN.NORM = "GN"
    cfg.MODEL.CENTERNET.POST_NMS_TOPK_TEST = 32
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0
    cfg.TEST.DETECTIONS_PER_IMAGE = 10
    cfg.MODEL.MEMORY.PRECOMPUTED_PATH = ""
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    heads = model.roi_heads
    captured = {}
    heads.box_predictor[-1].register_forward_hook(lambda m, args, out: captured.update(x=args[0], deltas=out[1]))
    heads.box_pooler.register_forward_pre_hook(lambda m, args: captured.update(boxes=args[1][0].tensor.clone()))
    with torch.no_grad():
        instances = model([frame()])[0]["instances"]  # image is already 96 x 128: no resize
        stage_z = heads.box_predictor[-1].embed(captured["x"])  # (R, 512), every proposal of the last stage
        regressed = heads.box_predictor[-1].box2box_transform.apply_deltas(captured["deltas"], captured["boxes"])
        regressed = Boxes(regressed)
        regressed.clip((H, W))
    assert len(instances) == 10
    for z, box in zip(instances.pred_embeddings, instances.pred_boxes.tensor):
        rows = (regressed.tensor == box).all(dim=1).nonzero().flatten()
        assert rows.numel() >= 1
        torch.testing.assert_close(z, stage_z[rows[0]])
    # the final boxes pooled again (empty memory, W_m zero: the enhanced features are the base features)
    with torch.no_grad():
        features = model.backbone.base(model.preprocess_image([frame()]).tensor)
        repooled = compute_object_embeddings(heads, features, [instances])[0]
    assert (repooled - instances.pred_embeddings).abs().max() > 1e-4


def test_detections_without_their_proposal_are_pooled_again():
    """A detection whose box no proposal regresses to (ROI heads that move boxes after the last stage) gets the
    re-pooled z_o; the others keep their scored one."""
    model = zero_shot_faster_rcnn("scored")
    heads = model.roi_heads
    recorder = ScoredBoxFeatures(heads)
    with torch.no_grad():
        images = model.preprocess_image([frame()])
        features = model.backbone.base(images.tensor)
        proposals, _ = model.proposal_generator(images, features)
        instances, _ = heads(images, features, proposals)
        record = recorder.take()
        assert recorder.take() is None  # handed over once
        moved = Instances(instances[0].image_size)
        moved.pred_boxes = Boxes(instances[0].pred_boxes.tensor.clone())
        moved.pred_boxes.tensor[3] += 1.5  # no proposal regresses to this box
        moved.pred_classes = instances[0].pred_classes
        scored = compute_object_embeddings(heads, features, [instances[0]], record)[0]
        mixed = compute_object_embeddings(heads, features, [moved], record)[0]
        repooled = compute_object_embeddings(heads, features, [moved])[0]
    keep = torch.arange(len(moved)) != 3
    torch.testing.assert_close(mixed[keep], scored[keep])
    torch.testing.assert_close(mixed[3], repooled[3], atol=1e-3, rtol=1e-3)  # pooled in a batch of 1, not 20
    assert (mixed[3] - scored[3]).abs().max() > 1e-2


def test_object_embedding_value_is_checked():
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.OBJECT_EMBEDDING = "proposal"
    with pytest.raises(ValueError, match="OBJECT_EMBEDDING='proposal'"):
        build_model(cfg)


def test_an_image_without_proposals_has_no_detection_to_match():
    """A batch where one image has no proposal (so no detection) and the other has some: the empty image gives an
    empty z_o, the other its scored one."""
    from detic_memory.modeling.object_embeddings import _proposal_of_each_detection

    model = zero_shot_faster_rcnn("scored")
    heads = model.roi_heads
    recorder = ScoredBoxFeatures(heads)
    with torch.no_grad():
        images = model.preprocess_image([frame(), frame(1)])
        features = model.backbone.base(images.tensor)
        proposals, _ = model.proposal_generator(images, features)
        proposals[0] = proposals[0][:0]  # the first image: no proposal at all
        instances, _ = heads(images, features, proposals)
        record = recorder.take()
        assert len(instances[0]) == 0 and len(instances[1]) > 0
        rows = _proposal_of_each_detection(heads.box_predictor, record, instances)
        z = compute_object_embeddings(heads, features, instances, record)
    assert rows.shape == (len(instances[1]),) and bool((rows >= 0).all())
    assert z[0].shape == (0, 512) and z[1].shape == (len(instances[1]), 512)


def test_pooling_without_host_reads_is_the_poolers_bit_for_bit():
    from detectron2.modeling.poolers import ROIPooler

    from detic_memory.memory.devices import runs_as_on
    from detic_memory.modeling.object_embeddings import pool_again, pool_without_host_reads
    from embodied_bench.op_counts import OpCounter

    g = torch.Generator().manual_seed(0)
    pooler = ROIPooler(output_size=7, scales=(1 / 8, 1 / 16, 1 / 32, 1 / 64), sampling_ratio=0,
                       pooler_type="ROIAlignV2")
    x = [torch.randn(2, 16, 96 // s, 128 // s, generator=g) for s in (8, 16, 32, 64)]

    def boxes(n):
        x0, y0 = torch.rand(n, generator=g) * 100, torch.rand(n, generator=g) * 70
        return Boxes(torch.stack([x0, y0, x0 + 1 + torch.rand(n, generator=g) * 120,
                                  y0 + 1 + torch.rand(n, generator=g) * 90], 1))

    lists = [boxes(13), boxes(0)], [boxes(5), boxes(9)]  # boxes of every level, an image without boxes
    for box_lists in lists:
        expected = pooler(x, box_lists)
        assert torch.equal(pool_without_host_reads(pooler, x, box_lists), expected)
        with OpCounter() as c:
            with c.stage("s"):
                pool_without_host_reads(pooler, x, box_lists)
        assert c.summary("s")["syncs"] == 0, c.summary("s")["syncs_by_name"]
    # on CPU pool_again calls the pooler (its host reads cost nothing there); as on a GPU, the one without them
    with OpCounter() as c:
        with c.stage("cpu"):
            pool_again(pooler, x, lists[1])
        with runs_as_on("cuda"), c.stage("cuda"):
            pool_again(pooler, x, lists[1])
    assert c.summary("cpu")["syncs"] > 0 and c.summary("cuda")["syncs"] == 0
