# A cabinet (drawers, door) or a lidded box at random joint values among distractors: the part track.
name: articulated
image: {width: 640, height: 480, fx: 600.0, fy: 600.0}
views: {count: [1, 2], azimuth_deg: [-150, -30], elevation_deg: [15, 45], distance: [0.7, 1.1], min_main_visible: 0.5}
main: {articulated_probability: 1.0, articulated: [cabinet, lidded_box], articulated_size: [0.22, 0.42]}
distractors: {count: [2, 5], size: [0.05, 0.12], gap: [0.05, 0.25]}
support_size: [1.0, 1.5]
depth_noise: structured_light
upright_probability: 0.8
