"""Embodied RGB-D episode data: format, validation, Detectron2 registration, mapper, samplers, loaders and
converters (the synthetic scene generator is its own package, :mod:`embodied_bench.synthetic`).

Importing this package registers ``EmbodiedDatasetMapper`` (``MAPPER_REGISTRY``, selected by
``cfg.INPUT.DATASET_MAPPER_NAME``) and the builtin synthetic splits ``embodied_synthetic_{train,val,test,ood}``
(``$DETIC_MEMORY_DATASETS/synthetic/<split>/annotations.json``, default root ``datasets/``) and
``embodied_mp3d_{train,val,test}`` (``.../mp3d/<split>/annotations.json``, the paper's converted data).  The converters
are imported on use only (``.converters``).
"""
from .classes import PAPER_15_CLASSES, embedding_metadata, load_class_info
from .format import encode_mask, read_depth, read_rgb, write_depth
from .validate import ValidationReport, validate_dataset

try:
    import detectron2  # noqa: F401
except ImportError:  # pragma: no cover - the geometry-free parts work without Detectron2
    pass
else:
    from .build import build_embodied_test_loader, build_embodied_train_loader, stream_dataset
    from .mapper import MAPPER_REGISTRY, EmbodiedDatasetMapper, build_dataset_mapper
    from .register import (
        load_embodied_json,
        register_all_embodied_mp3d,
        register_all_embodied_synthetic,
        register_embodied_dataset,
    )
    from .samplers import (
        EpisodeBatchSampler,
        EpisodeTrainingSampler,
        SceneStreamSampler,
        group_episodes,
        shard_scenes,
        stream_plan,
    )

    register_all_embodied_synthetic()
    register_all_embodied_mp3d()
