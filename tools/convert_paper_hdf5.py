#!/usr/bin/env python
"""Convert the paper's HDF5 episode files (one per 20-frame episode) into an embodied dataset folder.

    python tools/convert_paper_hdf5.py --output datasets/mp3d/test  path/to/test/*/*.h5
    python tools/convert_paper_hdf5.py --output datasets/replica --scene-from stem  replica/*.h5

Register the result with detic_memory.data.register_embodied_dataset(name, "<output>/annotations.json", "<output>").
"""
import argparse
import glob
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detic_memory.data.converters.paper_hdf5 import convert_paper_hdf5  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", help="episode .h5 files or glob patterns")
    p.add_argument("--output", required=True)
    p.add_argument("--box-format", choices=["xyxy", "xywh"], default="xyxy")
    p.add_argument("--class-offset", type=int, default=0, help="added to gt_classes to index paper_15_classes")
    p.add_argument("--scene-from", choices=["parent", "stem"], default="parent",
                   help="scene id = parent folder name, or <scene> of <scene>_<episode>.h5")
    p.add_argument("--no-masks", action="store_true")
    p.add_argument("--hfov", type=float, default=90.0)
    args = p.parse_args(argv)
    files = sorted({f for pat in args.files for f in (glob.glob(pat) or [pat])})
    stats = convert_paper_hdf5(files, args.output, box_format=args.box_format, class_offset=args.class_offset,
                               scene_from=args.scene_from, masks=not args.no_masks, hfov_deg=args.hfov, progress=True)
    print(json.dumps(stats))
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
