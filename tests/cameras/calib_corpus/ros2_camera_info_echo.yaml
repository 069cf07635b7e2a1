header:
  stamp:
    sec: 1794993862
    nanosec: 412207031
  frame_id: camera_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
d:
- 0.0921
- -0.1836
- 0.0004
- -0.0011
- 0.0
k:
- 462.137
- 0.0
- 320.415
- 0.0
- 462.081
- 239.773
- 0.0
- 0.0
- 1.0
r:
- 1.0
- 0.0
- 0.0
- 0.0
- 1.0
- 0.0
- 0.0
- 0.0
- 1.0
p:
- 462.137
- 0.0
- 320.415
- 0.0
- 0.0
- 462.081
- 239.773
- 0.0
- 0.0
- 0.0
- 1.0
- 0.0
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: false
---
