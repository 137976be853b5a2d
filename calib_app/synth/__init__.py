"""Synthetic camera-LiDAR rig: procedural street scenes, ray-cast LiDAR and camera, KITTI Odometry-layout datasets.

Public API:
    generate_dataset(out, sequences, frames_per_sequence, seed, lidar, camera, workers, ...) -> DatasetSummary
    make_demo_frame(seed, lidar, camera, layout, frame) -> DemoFrame(points, intensity, image, camera, T_cam_lidar)
    SequenceSim(seed, sequence, n_frames, lidar, camera, layout).render(frame) -> SynthFrame (scan, image, depth,
        camera, T_cam_lidar, T_world_lidar, time)
    build_scene(seed, n_frames, layout) -> Scene;  LIDARS, CAMERAS, LidarSpec, make_rig
Module map: materials (reflectivity, textures), meshes (object builders), scene (layouts, traffic, trajectory),
sensors (beam patterns, cameras, rig), tracer (open3d ray casting), lidar, camera_render, kitti_layout (writers),
generate (datasets, workers).
"""

from calib_app.synth.generate import (
                                      DatasetSummary,
                                      DemoFrame,
                                      SequenceSim,
                                      SynthFrame,
                                      generate_dataset,
                                      make_demo_frame,
)
from calib_app.synth.scene import LAYOUTS, Scene, build_scene
from calib_app.synth.sensors import CAMERAS, LIDARS, LidarSpec, Rig, make_rig

__all__ = ["CAMERAS", "LAYOUTS", "LIDARS", "DatasetSummary", "DemoFrame", "LidarSpec", "Rig", "Scene", "SequenceSim",
           "SynthFrame", "build_scene", "generate_dataset", "make_demo_frame", "make_rig"]
