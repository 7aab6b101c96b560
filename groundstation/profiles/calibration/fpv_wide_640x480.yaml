%YAML:1.0
---
# Synthetic wide-angle FPV camera, 640x480, as OpenCV's calibration sample writes it
# (cv2.fisheye / Kannala-Brandt model, like ROS "equidistant").
# Field of view from this model: 110.0 deg horizontal, 82.0 deg vertical, 138.2 deg diagonal.
# Strong barrel distortion: a straight edge along the image border bows by tens of pixels.
# Replace with your own camera's file (docs/camera.md) and point camera.calibration at it.
calibration_time: "synthetic lens of the perching ground station"
image_width: 640
image_height: 480
fisheye_model: 1
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 336.94, 0., 321.64, 0., 337.55, 237.12, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ -0.0128, 0.0021, -0.0009, 0.00012 ]
