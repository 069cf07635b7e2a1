%YAML:1.0
---
image_width: 1280
image_height: 800
fisheye_model: 1
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.2718e+02, 0., 6.3842e+02, 0., 4.2705e+02, 4.0117e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ -1.21e-02, 3.4e-03, -2.1e-03, 2.0e-04 ]
