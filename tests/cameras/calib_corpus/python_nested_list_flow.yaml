camera_matrix:
- [503.2, 0.0, 318.7]
- [0.0, 503.9, 242.1]
- [0.0, 0.0, 1.0]
distortion_coefficients: [-0.0412, 0.0731, 0.0, 0.0, -0.0215]
image_height: 480
image_width: 640
