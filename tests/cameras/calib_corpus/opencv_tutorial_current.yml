%YAML:1.0
---
calibration_time: "Wed 04 Nov 2026 08:31:02 UTC"
nr_of_frames: 18
image_width: 1280
image_height: 720
board_width: 9
board_height: 6
square_size: 20.
fix_aspect_ratio: 1.
flags: 2
fisheye_model: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.1223610351562500e+02, 0., 6.4121887207031250e+02, 0.,
       9.1223610351562500e+02, 3.6270843505859375e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 1.0833561420440674e-01, -2.5312718749046326e-01,
       -1.1421227827668190e-03, 6.8743439624086022e-04,
       1.3219147920608521e-01 ]
avg_reprojection_error: 2.7410236150026321e-01
