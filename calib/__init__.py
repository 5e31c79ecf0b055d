"""nutsedge calib: camera calibration and the pixel-to-ground model."""
