# One or two structured-light views of a main object among 3-6 distractors (the paper's tabletop set).
name: tabletop
image: {width: 640, height: 480, fx: 600.0, fy: 600.0}
views: {count: [1, 2], azimuth_deg: [0, 360], elevation_deg: [25, 65], distance: [0.45, 0.8], min_main_visible: 0.6}
main: {size: [0.08, 0.22]}
distractors: {count: [3, 6], size: [0.05, 0.14], gap: [0.03, 0.22]}
support_size: [0.9, 1.4]
depth_noise: structured_light
upright_probability: 0.7
