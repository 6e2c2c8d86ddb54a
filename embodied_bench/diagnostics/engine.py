"""The benchmark's model, trainer and memory precomputation: the plugin's, with the research switches honoured."""
from detic_memory.data import EmbodiedDatasetMapper, build_embodied_test_loader
from detic_memory.engine import EmbodiedTrainer, precompute_memory
from detic_memory.modeling import build_model, memory_enabled

from .detector import DiagnosticEmbodiedDetector
from .memory import EpisodePartsRecorder

__all__ = ["BenchmarkTrainer", "build_benchmark_model", "benchmark_test_mapper", "precompute_benchmark_memory"]


def build_benchmark_model(cfg):
    """The model of ``cfg`` (a config with :func:`~embodied_bench.diagnostics.add_benchmark_config`'s keys): memory on,
    a :class:`DiagnosticEmbodiedDetector`; memory off, Detectron2's model of the config."""
    return build_model(cfg, embodied=DiagnosticEmbodiedDetector)


def benchmark_test_mapper(cfg):
    """The test mapper: the plugin's, keeping the annotations when ``MODEL.MEMORY.ORACLE_WRITE`` writes them."""
    keep = memory_enabled(cfg) and bool(cfg.MODEL.MEMORY.ORACLE_WRITE)
    return EmbodiedDatasetMapper(cfg, False, keep_test_annotations=keep) if keep else None


def precompute_benchmark_memory(cfg, model, dataset_names, output_path, progress: bool = True):
    """:func:`detic_memory.engine.precompute_memory` with the research switches: the oracle's test data keeps its
    annotations; ``PRECOMPUTED_EXCLUDE 'episode'`` records what each episode wrote. In a distributed job it is split
    among the workers as ``precompute_memory`` is: each worker's shard holds its streams' episode parts too, and the
    merged file is the one a single process writes."""
    observer = EpisodePartsRecorder if cfg.MODEL.MEMORY.PRECOMPUTED_EXCLUDE == "episode" else None
    return precompute_memory(cfg, model, dataset_names, output_path, progress=progress,
                             mapper=benchmark_test_mapper(cfg), walk_observer=observer)


class BenchmarkTrainer(EmbodiedTrainer):
    """:class:`EmbodiedTrainer` building :class:`DiagnosticEmbodiedDetector` models (as
    :func:`build_benchmark_model`) and the benchmark's test mapper."""

    embodied_class = DiagnosticEmbodiedDetector

    @classmethod
    def build_test_loader(cls, cfg, dataset_name):
        return build_embodied_test_loader(cfg, dataset_name, mapper=benchmark_test_mapper(cfg))
