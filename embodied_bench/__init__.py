"""embodied_bench: the benchmark that measures detic_memory.

It imports the plugin (:mod:`detic_memory`), never the reverse:

- :mod:`embodied_bench.synthetic`: the synthetic world (scenes, episodes, rendering, rearrangements between visits);
- :mod:`embodied_bench.experiments`: experiment specs (``configs/experiments/*.yaml``), the runner and its cache,
  the report (``docs/results.md`` from ``docs/results/*.json``), the visits experiment;
- :mod:`embodied_bench.headroom`: the detection-headroom diagnostic;
- :mod:`embodied_bench.provenance`: the commit a result was produced at.
"""
import detic_memory  # noqa: F401  (first: registers the plugin and makes a python-only detectron2 importable)
