# gboriginal.jpg: OpenCV tutorial grid board in the custom dictionary tutorial_dict.yml
dictionary: tutorial_dict.yml
size_m: 0.04
boards:
  - kind: grid
    name: tutorial_grid
    markers_x: 5
    markers_y: 7
    marker_size_m: 0.04
    separation_m: 0.01
