# The live node's parameters: python -m detic_memory.ros2 --ros-args --params-file configs/ros2/detic_memory.yaml
# A RealSense (ros2 launch realsense2_camera rs_launch.py align_depth.enable:=true) and a SLAM's odometry, remapped:
#   -r color/image:=/camera/camera/color/image_raw -r depth/image:=/camera/camera/aligned_depth_to_color/image_raw
#   -r color/camera_info:=/camera/camera/color/camera_info -r pose:=/odom
detic_memory:
  ros__parameters:
    config_file: configs/Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml
    weights: model_final.pth            # your trained model
    opts: ["MODEL.DEVICE", "cuda"]      # config KEY VALUE pairs
    stream_id: home                     # the place: its memory
    memory_path: output/ros2/home.pth   # loaded at start (the next visit), saved on shutdown and ~/save_memory
    autosave_every: 500
    vocabulary: ""                      # e.g. "mug,chair,laptop" (needs clip_weights); empty: the config's classes
    clip_weights: ""
    pose_type: odometry                 # odometry | pose | pose_with_covariance
    world_frame: odom
    # the optical frame in the odometry's body frame (base_link): x y z qx qy qz qw
    camera_mount: [0.1, 0.0, 1.2, -0.5, 0.5, -0.5, 0.5]
    pair_tolerance: 0.02
    max_pose_age: 0.1
    input_timeout: 1.0
    depth_scale: 1000.0                 # 16UC1 in millimetres
    input_qos: SENSOR_DATA
    color_transport: raw
    drop_policy: latest
    queue_size: 10
    map_period: 1.0
    publish_overlay: false
