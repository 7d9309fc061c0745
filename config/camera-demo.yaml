# The demo camera: 640×480, f = 800 px, mild barrel distortion (ROS camera_info format).
image_width: 640
image_height: 480
camera_name: demo
camera_matrix:
  rows: 3
  cols: 3
  data: [800.0, 0.0, 319.5, 0.0, 800.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.08, 0.02, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [800.0, 0.0, 319.5, 0.0, 0.0, 800.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
