# Two views from one side of the table, as a person with a handheld sensor takes them: azimuths within
# a 90° arc, so that the views share most of the scene. Used to measure registration of views that come
# without extrinsics (`real2sim import`, benchmarks/bench_ingest.py); two_view.yaml has views from anywhere.
name: two_view_orbit
image: {width: 640, height: 480, fx: 600.0, fy: 600.0}
views: {count: [2, 2], azimuth_deg: [0, 90], elevation_deg: [25, 60], distance: [0.45, 0.8], min_main_visible: 0.5}
main: {size: [0.08, 0.22]}
distractors: {count: [3, 7], size: [0.05, 0.14], gap: [0.02, 0.15]}
support_size: [0.9, 1.4]
depth_noise: stereo
upright_probability: 0.7
