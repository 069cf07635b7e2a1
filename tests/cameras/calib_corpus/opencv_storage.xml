<?xml version="1.0"?>
<opencv_storage>
<image_width>640</image_width>
<image_height>480</image_height>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    5.3140281677246094e+02 0. 3.2186102294921875e+02 0.
    5.3062683105468750e+02 2.4402316284179688e+02 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    -2.9341232776641846e-01 1.0723407566547394e-01 1.0810926533304155e-03
    -3.1275232322514057e-04 0.</data></distortion_coefficients>
</opencv_storage>
