"""What the live node's tests share (tests/ros2/): the synthetic detector's config and options, the remapping onto the
recording's topics, the node's parameters for it."""
import os

from embodied_bench.synthetic.export_rosbag import CAMERA_MOUNT, OPTICAL_ROTATION

from helpers import REPO

CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
OPTS = ["MODEL.DEVICE", "cpu", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.05", "MODEL.MEMORY.SCORE_THRESH", "0.05",
        "MODEL.MEMORY.PROJ_INIT", "xavier"]
# the recording's topics the node subscribes to (its /odom and /tf have no subscriber: the player need not wait)
PLAYED = ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info", "/pose"]
REMAP = ["--ros-args", "-r", "color/image:=/camera/color/image_raw",
         "-r", "depth/image:=/camera/aligned_depth_to_color/image_raw",
         "-r", "color/camera_info:=/camera/color/camera_info", "-r", "pose:=/pose"]


def mount():
    """The bag's static chain base_link -> optical frame as camera_mount (x y z qx qy qz qw)."""
    from scipy.spatial.transform import Rotation

    R = CAMERA_MOUNT[:3, :3] @ OPTICAL_ROTATION
    return [float(v) for v in CAMERA_MOUNT[:3, 3]] + [float(v) for v in Rotation.from_matrix(R).as_quat()]


def base_params(weights, **extra):
    """The node's parameters for the recording: drop_policy never, poses from /pose, the bag's camera mount."""
    params = {"config_file": CONFIG, "weights": weights, "opts": OPTS, "stream_id": "walk", "drop_policy": "never",
              "pose_type": "pose",
              "camera_mount": mount(), "pair_tolerance": 0.05, "max_pose_age": 0.1, "map_period": 0.3,
              "input_qos": "DEFAULT", "queue_size": 100}
    params.update(extra)
    return params
