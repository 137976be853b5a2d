"""Recordings in: ROS 1 bags, ROS 2 bags (sqlite3 and MCAP), KITTI raw drives and nuScenes folders.

One concept per module:
    bag        open a ROS 1 / ROS 2 recording with rosbags' AnyReader, find its topics, stream its messages
    messages   PointCloud2, Image, CompressedImage and CameraInfo messages -> Cloud, RGB image, PinholeCamera
    tf         /tf_static and /tf as a small transform buffer (initial guess, rig motion between two times)
    pairing    each image with the nearest scan in time; N frames picked over the recording, and the table of why
    frames     the recorded frames a reader hands on (RecordedFrame, Recording)
    bag_frames a bag -> Recording (the three passes over the bag)
    kitti_raw  a KITTI raw drive folder -> Recording
    nuscenes   a nuScenes-style folder (samples + v1.0 JSON tables) -> Recording
    rig_writer a Recording -> a rig folder (the layout of ../shared/data/real/)
    exports    URDF <joint> and ROS 2 launch snippets of a calibration, named with the recording's frame ids
    to_calibrate  a Recording -> the clouds / images / intrinsics / init files calibrate reads
"""
