"""ROI heads whose box predictors are the DETIC-style zero-shot classifier.

- ``ZeroShotROIHeads``: Detectron2's :class:`StandardROIHeads` (Faster R-CNN style).
- ``ZeroShotCascadeROIHeads``: CenterNet2's ``CustomCascadeROIHeads`` (registered only when the
  ``centernet2`` package is installed); with ``MODEL.ROI_BOX_HEAD.MULT_PROPOSAL_SCORE True`` its
  scores are ``sqrt(sigmoid(T cos(z_o, z_l)) * objectness)`` (Eq. 3), as DETIC on CenterNet2.
"""
from detectron2.modeling.box_regression import Box2BoxTransform
from detectron2.modeling.roi_heads import ROI_HEADS_REGISTRY, StandardROIHeads

from .zero_shot import ZeroShotFastRCNNOutputLayers

__all__ = ["ZeroShotROIHeads"]


@ROI_HEADS_REGISTRY.register()
class ZeroShotROIHeads(StandardROIHeads):
    """:class:`StandardROIHeads` with a :class:`ZeroShotFastRCNNOutputLayers` box predictor."""

    @classmethod
    def _init_box_head(cls, cfg, input_shape):
        ret = super()._init_box_head(cfg, input_shape)
        ret["box_predictor"] = ZeroShotFastRCNNOutputLayers(cfg, ret["box_head"].output_shape)
        return ret


try:
    from centernet.modeling.roi_heads.custom_roi_heads import CustomCascadeROIHeads
except ImportError:  # centernet2 is optional
    CustomCascadeROIHeads = None

if CustomCascadeROIHeads is not None:

    @ROI_HEADS_REGISTRY.register()
    class ZeroShotCascadeROIHeads(CustomCascadeROIHeads):
        """CenterNet2's cascade ROI heads with one zero-shot predictor per stage."""

        @classmethod
        def _init_box_head(cls, cfg, input_shape):
            ret = super()._init_box_head(cfg, input_shape)
            ret["box_predictors"] = [
                ZeroShotFastRCNNOutputLayers(
                    cfg, box_head.output_shape, box2box_transform=Box2BoxTransform(weights=weights)
                )
                for box_head, weights in zip(ret["box_heads"], cfg.MODEL.ROI_BOX_CASCADE_HEAD.BBOX_REG_WEIGHTS)
            ]
            return ret

    __all__.append("ZeroShotCascadeROIHeads")
