"""The benchmark's research switches (oracle writes, the written feature, online writes in training, the
precomputed memory without a frame's own episode, the occupancy gate): their config keys
(:func:`add_benchmark_config`), a registered ``EmbodiedDetector`` subclass that implements them through the plugin's
hooks (:class:`DiagnosticEmbodiedDetector`), and the trainer and precomputation that build it."""
from .config import ORACLE_WRITES, WRITTEN_FEATURES, add_benchmark_config, check_benchmark_config, load_config
from .detector import DiagnosticEmbodiedDetector
from .engine import BenchmarkTrainer, benchmark_test_mapper, build_benchmark_model, precompute_benchmark_memory
from .memory import EpisodePartsRecorder, EpisodePartsStore, OccupancyGatedObjectMemory

__all__ = [
    "ORACLE_WRITES", "WRITTEN_FEATURES", "add_benchmark_config", "check_benchmark_config", "load_config",
    "DiagnosticEmbodiedDetector", "BenchmarkTrainer", "benchmark_test_mapper", "build_benchmark_model",
    "precompute_benchmark_memory", "EpisodePartsRecorder", "EpisodePartsStore", "OccupancyGatedObjectMemory",
]
