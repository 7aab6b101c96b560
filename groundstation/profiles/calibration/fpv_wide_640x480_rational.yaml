%YAML:1.0
---
# The same synthetic 110 deg FPV lens as fpv_wide_640x480.yaml, in OpenCV's STANDARD model
# (calibrateCamera with CALIB_RATIONAL_MODEL: k1 k2 p1 p2 k3 k4 k5 k6; ROS
# "rational_polynomial"). It matches the fisheye file to within 0.03 px over the whole image.
# Field of view from this model: 110.0 deg horizontal, 82.0 deg vertical, 138.2 deg diagonal.
# Five plumb_bob coefficients cannot describe this lens: their polynomial folds back before
# the image corners.
calibration_time: "synthetic lens of the perching ground station"
image_width: 640
image_height: 480
fisheye_model: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 336.94, 0., 321.64, 0., 337.55, 237.12, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 8
   cols: 1
   dt: d
   data: [ 0.70056, 0.076484, 0., 0., 0.00065601, 1.046095, 0.2265882, 0.00741422 ]
