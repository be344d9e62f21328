# Training data for the RecGen reconstructor (the paper's recipe at CPU scale): occluded
# compositional scenes, two views, stereo depth. 320x240: the model sees 64x64 object crops.
name: recgen_train
image: {width: 320, height: 240, fx: 300.0, fy: 300.0}
views: {count: [2, 2], azimuth_deg: [0, 360], elevation_deg: [15, 65], distance: [0.45, 0.85], min_main_visible: 0.4}
main: {size: [0.06, 0.22]}
distractors: {count: [3, 8], size: [0.05, 0.16], gap: [0.0, 0.15]}
support_size: [0.9, 1.4]
depth_noise: stereo
upright_probability: 0.7
