"""calib_app: camera-LiDAR calibration and visual QA in the browser, built on MaFreeI2P pose retrieval.

Frame convention: ``p_cam = T_cam_lidar @ p_lidar``; the camera frame is OpenCV's (x right, y down, z forward).
"""

__version__ = "0.1.0"
