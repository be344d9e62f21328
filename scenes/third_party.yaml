# Third-party object models (robosuite and ManiSkill wheels, see benchmarks/third_party_meshes.py)
# on a table, one or two structured-light views: completion measured on shapes nobody here designed.
# Run `python benchmarks/third_party_meshes.py` first (it writes the meshes this spec reads).
name: third_party
image: {width: 640, height: 480, fx: 600.0, fy: 600.0}
views: {count: [1, 2], azimuth_deg: [0, 360], elevation_deg: [25, 65], distance: [0.45, 0.8], min_main_visible: 0.6}
main: {size: [0.07, 0.16]}
distractors: {count: [2, 4], size: [0.06, 0.14], gap: [0.03, 0.22]}
support_size: [0.9, 1.4]
depth_noise: structured_light
upright_probability: 0.7
user_meshes: ../bench_out/third_party_meshes
user_mesh_probability: 1.0
