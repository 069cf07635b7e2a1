image_width: 1280
image_height: 720
camera_name: rgb_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [605.7302, 0.0, 639.3187, 0.0, 605.5871, 365.2064, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 8
  data: [0.51632, -2.79431, 0.00057, -0.00021, 1.58917, 0.39264, -2.61822, 1.51139]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [605.7302, 0.0, 639.3187, 0.0, 0.0, 605.5871, 365.2064, 0.0, 0.0, 0.0, 1.0, 0.0]
