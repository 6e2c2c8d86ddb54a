#!/usr/bin/env python
r"""Export a saved memory as maps for navigation and spatial queries: a ROS map_server occupancy grid (map.pgm +
map.yaml), a picture (semantic_map.png), the cells with their class scores (cells.npz), the objects (objects.json)
and a point cloud of the object cells (objects.ply). See detic_memory/maps/files.py.

    python tools/export_map.py --config-file output/demo/implicit_object/config.yaml \
        --memory output/stream/kitchen.pth --output output/maps/kitchen

    # one stream of the file, read with another vocabulary (CLIP weights needed for the text)
    python tools/export_map.py --config-file ... --memory kitchen.pth --output output/maps --stream-id kitchen \
        --vocabulary "mug,kettle,toaster" --clip-weights ViT-B-32.pt

Without --stream-id every stream in the file is exported: the only one directly into --output, several into one
subfolder each. The model is built from the config only for its memory module and classifier (no weights needed).
"""
import argparse
import json
import os
import re
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))



def folder_name(stream_id) -> str:
    """A file-system-safe folder name for a stream id."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(stream_id)).strip("._") or "stream"


def main(argv=None):
    from detic_memory.maps.memory_maps import export_memory_map, load_memory_model, resolve_stream_id
    from detic_memory.vocabulary import add_vocabulary_arguments, vocabulary_from_args

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config-file", required=True, help="the config the memory was made with (its MODEL.MEMORY)")
    p.add_argument("--memory", required=True, help="memory file (tools/run_stream.py --save-memory, memory.pth)")
    p.add_argument("--output", required=True, help="folder for the map files")
    p.add_argument("--stream-id", default=None, help="the stream (place) to export (default: every stream in the file)")
    add_vocabulary_arguments(p)
    p.add_argument("opts", nargs=argparse.REMAINDER, help="config overrides: KEY VALUE ...")
    args = p.parse_args(argv)
    cfg, model = load_memory_model(args.config_file, args.memory, args.opts)
    store = model.memory_store
    if args.stream_id is not None:
        streams = [resolve_stream_id(store, args.stream_id, source=f"--memory {args.memory}")]
    else:
        streams = store.stream_ids
        if not streams:
            raise ValueError(f"--memory {args.memory} holds no stream")
    vocabulary = vocabulary_from_args(cfg, args)
    written, folders = {}, set()
    for sid in streams:  # one folder per stream when there are several
        name = folder_name(sid)
        while name in folders:  # two ids with the same safe name
            name += "_"
        folders.add(name)
        folder = args.output if len(streams) == 1 else os.path.join(args.output, name)
        paths = export_memory_map(model, sid, folder, vocabulary)
        written[str(sid)] = paths
        print(f"[export_map] stream {sid!s}: " + ", ".join(paths.values()))
    print(json.dumps(written))
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
