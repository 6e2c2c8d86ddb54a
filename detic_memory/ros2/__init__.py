"""The live ROS 2 node of the plugin (:class:`~detic_memory.ros2.node.DeticMemoryNode`; ``python -m
detic_memory.ros2 --ros-args ...``). The only part of the plugin that imports ``rclpy``: importing this package
needs ROS 2's Python client (``make install`` installs its wheels; a robot's own ROS 2 install works too)."""
