#!/usr/bin/env python
r"""Play a ROS 1 / ROS 2 / MCAP recording into ROS 2: its image, CameraInfo and pose topics, with their stamps, at the
recording's pace (``--rate``), once or ``--loop``-ed, so that the live node (``python -m detic_memory.ros2``) can be
tried on a recording without the ROS 2 command line (rosbags reads, rclpy publishes).

    python tools/play_bag.py walk.bag --rate 1.0
    python tools/play_bag.py walk/ --topics /camera/color/image_raw /camera/aligned_depth_to_color/image_raw \
        /camera/color/camera_info /pose --loop
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="a .bag, .mcap or .db3 file, or a ROS 2 bag folder")
    p.add_argument("--rate", type=float, default=1.0, help="the recording's pace times this (0: as fast as it goes)")
    p.add_argument("--loop", action="store_true", help="play it again and again (until SIGINT), each pass stamped "
                   "after the one before")
    p.add_argument("--topics", nargs="*", default=None, help="the topics to play (default: every image, CameraInfo "
                   "and pose topic)")
    args = p.parse_args(argv)
    if not os.path.exists(args.bag):
        print(f"play_bag: {args.bag}: no such file or folder", file=sys.stderr)
        return 2
    import rclpy

    from detic_memory.ros2.player import play_bag

    rclpy.init()
    node = rclpy.create_node("play_bag")
    try:
        published = play_bag(node, args.bag, rate=args.rate, loop=args.loop, topics=args.topics)
        print(f"play_bag: published {published}")
    except KeyboardInterrupt:
        pass
    except ValueError as error:
        print(f"play_bag: {error}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
