%YAML:1.0
calibration_Time: "Tue 03 Nov 2026 10:12:44 UTC"
nrOfFrames: 25
image_Width: 640
image_Height: 480
board_Width: 9
board_Height: 6
square_Size: 25.
FixAspectRatio: 1.
# flags:  +fix_aspectRatio +fix_principal_point +zero_tangent_dist
flagValue: 14
Camera_Matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 6.4812937640211541e+02, 0., 3.195e+02, 0.,
       6.4812937640211541e+02, 2.395e+02, 0., 0., 1. ]
Distortion_Coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -4.0317626524390813e-01, 2.4436158717126312e-01, 0., 0.,
       -1.1872034526180419e-01 ]
Avg_Reprojection_Error: 3.8117364103157823e-01
