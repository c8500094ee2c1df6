%YAML:1.0
---
image_width: 752
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.5865400000000000e+02, 0., 3.6721500000000000e+02, 0.,
       4.5729600000000000e+02, 2.4837500000000000e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -2.8340811000000000e-01, 7.3959070000000000e-02,
       1.9359000000000001e-04, 1.76187114e-05, 0. ]
