"""An object memory read as maps: the semantic map of the ground plane (:mod:`.semantic_map`: per-cell class scores,
objects, spatial queries; one labelling of the cells), its files for navigation stacks and viewers (:mod:`.files`:
``map_server``'s map.yaml + PGM, cells, objects, PLY), and both from a model's or a predictor's memory
(:mod:`.memory_maps`: export, query, the cells drawn while a stream runs)."""
from .files import MAP_FILES, export_semantic_map, load_cells
from .memory_maps import (
                          export_memory_map,
                          has_semantic_map,
                          load_memory_model,
                          memory_semantic_map,
                          query_memory,
                          resolve_stream_id,
)
from .semantic_map import OBJECT_MEMORY_KINDS, MapObject, SemanticMap, build_semantic_map, cell_classes

__all__ = ["MAP_FILES", "export_semantic_map", "load_cells", "export_memory_map", "has_semantic_map",
           "load_memory_model", "memory_semantic_map", "query_memory", "resolve_stream_id", "OBJECT_MEMORY_KINDS",
           "MapObject", "SemanticMap", "build_semantic_map", "cell_classes"]
