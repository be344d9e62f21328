# Dense clutter close around the main object and low cameras: occlusion up to 70% and beyond.
name: clutter_heavy
image: {width: 640, height: 480, fx: 600.0, fy: 600.0}
views: {count: [1, 2], azimuth_deg: [0, 360], elevation_deg: [12, 40], distance: [0.45, 0.75], min_main_visible: 0.3}
main: {size: [0.08, 0.2]}
distractors: {count: [6, 10], size: [0.06, 0.16], gap: [0.0, 0.06]}
support_size: [0.9, 1.2]
depth_noise: structured_light
upright_probability: 0.7
