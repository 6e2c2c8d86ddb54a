"""``python -m detic_memory.ros2 --ros-args -p config_file:=... [-p weights:=...] [--params-file FILE] [-r ...]``:
the live node (:mod:`detic_memory.ros2.node`), active at once, until SIGINT or SIGTERM; then it saves its memory
(``memory_path``). A mistake in the parameters is one line on stderr and exit status 2."""
import sys


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .node import DeticMemoryNode

    rclpy.init(args=sys.argv if argv is None else argv)
    try:
        node = DeticMemoryNode()
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"detic_memory: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    # One thread is enough (the callbacks only store messages; the model runs in the node's worker), and rclpy's
    # MultiThreadedExecutor delays callbacks by up to seconds (ros2/rclpy#1452: it re-queues tasks not started yet)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.shutdown()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
