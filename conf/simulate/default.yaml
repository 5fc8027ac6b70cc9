# Digital-twin settings (src/simulate/config.py: SimConfig). Every key is
# checked: an unknown name or out-of-range value is an error naming the key.
# The realism knobs (docs/simulate.md, "Knobs"): camera.exposure, material.*,
# camera.read_noise / shot_noise, camera.gamma.
rig:
  sensor_size: [1624, 1240]      # camera sensor (w, h) px; the output is a centred crop + resize
  pixel_pitch_mm: 0.0045
  focal_mm: 12.0
  camera_dist: [-0.08, 0.1, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3
  projector_size: [1280, 720]
  projector_focal_px: 1400.0     # throw ratio 1.1
  projector_dist: [0.02, 0.0, 0.0, 0.0, 0.0]
  baseline_mm: 160.0             # projector at camera +x
  working_distance_mm: 420.0     # where the optical axes cross (20.9 deg)
scene:
  families: [blade, gear, machined, freeform]
  family_weights: [1.0, 1.0, 1.0, 1.0]
  objects: [1, 2]                # objects per scene (inclusive)
  plane_distance: [400.0, 460.0] # background plane, mm along the camera axis
  plane_tilt_deg: 12.0
  object_size: [70.0, 140.0]     # longest horizontal extent, mm
  object_height: [12.0, 50.0]
  volume_near: 300.0             # measurement volume along the camera axis, mm
  volume_far: 520.0
  texels_per_pixel: 1.5          # height-map resolution
  march_steps: 28                # camera-ray samples through the height slab
  refine_steps: 5
  shadow_steps: 16
  mesh_fraction: 1.0             # share of mesh scenes when meshes are given
  mesh_size: [70.0, 140.0]       # user meshes are scaled to this extent (pose=random)
material:                        # shiny twin (per object range, then spatial texture)
  albedo: [0.01, 0.1]            # Lambertian part under the metal lobe
  roughness: [0.15, 0.6]         # GGX perceptual roughness (alpha = r^2)
  specular: [0.6, 1.5]           # strength of the lobe
  f0: [0.55, 0.97]               # metal Fresnel at normal incidence
  variation: 0.35                # spatial texture amplitude of albedo / roughness
  scratches: [0, 24]
  marks_probability: 0.8         # machining marks on machined parts and gears
  marks_slope: [0.01, 0.06]
  coating_albedo: [0.6, 0.75]    # matte coating of the diffuse twin (peaks ~225 grey levels)
  background_albedo: [0.15, 0.45]
  background_specular: 0.05
  background_roughness: 0.7
camera:
  exposure: 1.0                  # relative exposure time (must be > 0)
  gain: 1.0
  sensitivity: 300.0             # grey level of a white Lambertian facing the projector at the working distance
  gamma: 1.0                     # residual projector gamma after compensation
  projector_black: 0.004         # DLP leakage at pattern 0
  ambient: [0.005, 0.03]         # ambient light relative to the projector's white
  read_noise: 0.6                # grey levels
  shot_noise: 0.03               # variance per grey level (1 / electrons per level)
  black_level: 0.0
  defocus_px: 0.8                # projector defocus, Gaussian sigma in projector px
  pixel_footprint: 0.3           # camera pixel integration (sigma in camera px)
  camera_blur_px: 0.0            # optional camera lens blur (image space)
  bracket: [0.1, 4.0]            # shiny twin's other exposure times (x exposure)
  dark_level: 10.0               # NPR: brightest frame below this is underexposed
sequence:
  steps: [3, 4, 12]
  period: 40.0                   # projector px; 5 bits x 40 = 1280
  bits: 5
  offset: 0.0
  min_modulation: 1.5            # grey levels (paper's B threshold)
  npr_sequence: ps4              # the shiny capture the npr mask describes
  bracket_sequences: [ps4, gray]
