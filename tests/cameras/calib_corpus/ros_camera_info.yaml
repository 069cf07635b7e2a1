image_width: 640
image_height: 480
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [421.95036, 0, 322.51288, 0, 422.81537, 238.41975, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.281612, 0.067243, 0.000742, -0.000421, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [322.17728, 0, 321.98765, 0, 0, 371.02432, 238.55412, 0, 0, 0, 1, 0]
