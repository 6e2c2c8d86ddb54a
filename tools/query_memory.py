#!/usr/bin/env python
r"""Ask a saved memory where something is: the objects and cells whose embeddings are most similar (cosine) to a
text's CLIP embedding or to a class of the vocabulary, with their world positions (metres) and similarities.

    # a free text (needs CLIP weights: --clip-weights, or the vocabulary module's default)
    python tools/query_memory.py --config-file output/demo/implicit_object/config.yaml \
        --memory output/stream/kitchen.pth --text "a red mug" --clip-weights ViT-B-32.pt

    # a class of the vocabulary (offline), as JSON
    python tools/query_memory.py --config-file ... --memory kitchen.pth --class chair --top 3 --json

The objects are the map's (tools/export_map.py): the cells of one class of the vocabulary merged into instances.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _position(values) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in values) + ")"


def report(stream_id, query: str, result) -> str:
    lines = [f"[query_memory] stream {stream_id!s}: {query}"]
    lines.append(f"  objects ({len(result['objects'])}):")
    for o in result["objects"]:
        lines.append(f"    {o['similarity']:+.3f}  {o['name']} #{o['id']} at {_position(o['position'])} m "
                     f"({o['cells']} cells, {o['views']} views)")
    lines.append(f"  cells ({len(result['cells'])}):")
    for c in result["cells"]:
        what = c["name"] if c["name"] is not None else "no object"
        lines.append(f"    {c['similarity']:+.3f}  cell {tuple(c['cell'])} at {_position(c['position'])} m ({what}, "
                     f"{c['views']} views)")
    return "\n".join(lines)


def main(argv=None):
    from detic_memory.maps.memory_maps import answer_query, load_memory_model, resolve_stream_id
    from detic_memory.vocabulary import add_vocabulary_arguments, vocabulary_from_args

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config-file", required=True, help="the config the memory was made with (its MODEL.MEMORY)")
    p.add_argument("--memory", required=True, help="memory file (tools/run_stream.py --save-memory, memory.pth)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--text", default=None, help="what to look for, encoded by CLIP as given (no prompt)")
    what.add_argument("--class", dest="class_name", default=None, help="a class of the vocabulary (offline)")
    p.add_argument("--top", type=int, default=5, help="how many objects and cells to list")
    p.add_argument("--stream-id", default=None, help="the stream (place) to ask (default: every stream in the file)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_vocabulary_arguments(p)
    p.add_argument("opts", nargs=argparse.REMAINDER, help="config overrides: KEY VALUE ...")
    args = p.parse_args(argv)
    if args.top < 1:
        p.error("--top must be >= 1")
    cfg, model = load_memory_model(args.config_file, args.memory, args.opts)
    store = model.memory_store
    if args.stream_id is not None:
        streams = [resolve_stream_id(store, args.stream_id, source=f"--memory {args.memory}")]
    else:
        streams = store.stream_ids
        if not streams:
            raise ValueError(f"--memory {args.memory} holds no stream")
    vocabulary = vocabulary_from_args(cfg, args)
    answer = answer_query(model, streams, vocabulary, text=args.text, class_name=args.class_name, top=args.top,
                          clip_weights=args.clip_weights, cache_dir=getattr(args, "embedding_cache", None))
    if args.json:
        print(json.dumps(answer))
    else:
        for sid in streams:
            print(report(sid, answer["query"], answer["streams"][str(sid)]))
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
