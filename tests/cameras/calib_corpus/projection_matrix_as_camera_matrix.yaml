image_width: 640
image_height: 480
camera_matrix:
  rows: 3
  cols: 4
  data: [421.9, 0, 322.5, 0, 0, 422.8, 238.4, 0, 0, 0, 1, 0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0, 0, 0, 0, 0]
