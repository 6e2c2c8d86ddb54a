#!/usr/bin/env python
"""Check an embodied dataset (COCO JSON + RGB-D files) and list every problem with its file and field.

    python tools/validate_dataset.py datasets/synthetic/train/annotations.json [--image-root DIR] [--quick]

Exit status 0 when there is no error (warnings allowed), 1 otherwise.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detic_memory.data.validate import validate_dataset  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("json_file", nargs="+")
    p.add_argument("--image-root", default=None, help="folder file names are relative to (default: the JSON's)")
    p.add_argument("--quick", action="store_true", help="do not read depth files (existence and sizes only)")
    p.add_argument("--no-files", action="store_true", help="check the JSON only")
    p.add_argument("--max-lines", type=int, default=200)
    args = p.parse_args(argv)
    ok = True
    for jf in args.json_file:
        report = validate_dataset(jf, args.image_root, check_files=not args.no_files,
                                  check_depth_content=not args.quick)
        print(report.format(max_lines=args.max_lines))
        ok &= report.ok
    return 0 if ok else 1


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
