# Digital-twin settings (src/simulate/config.py: SimConfig). Every key is
# checked: an unknown name or out-of-range value is an error naming the key.
# The realism knobs (docs/simulate.md, "Knobs"): camera.exposure, material.*,
# camera.read_noise / shot_noise, camera.gamma. [low, high] pairs are drawn per
# object or scene; the camera keys marked "span" take a value or [low, high]
# (drawn per scene); the widened twin (conf/simulate/wide.yaml) uses them.
rig:
  sensor_size: [1624, 1240]      # camera sensor (w, h) px; the output is a centred crop + resize
  pixel_pitch_mm: 0.0045         # > 0
  focal_mm: 12.0                 # > 0
  camera_dist: [-0.08, 0.1, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3 (5 values)
  projector_size: [1280, 720]    # (w, h) px
  projector_focal_px: 1400.0     # throw ratio 1.1; > 0
  projector_dist: [0.02, 0.0, 0.0, 0.0, 0.0]  # OpenCV k1 k2 p1 p2 k3 (5 values)
  baseline_mm: 160.0             # projector at camera +x; > 0
  working_distance_mm: 420.0     # where the optical axes cross (20.9 deg); > 0
scene:
  families: [blade, gear, machined, freeform]  # object families (and `mesh` with meshes=)
  family_weights: [1.0, 1.0, 1.0, 1.0]        # one per family, >= 0, sum > 0
  objects: [1, 2]                # objects per scene (inclusive), integers >= 1
  plane_distance: [400.0, 460.0] # background plane, mm along the camera axis, inside the volume
  plane_tilt_deg: 12.0           # largest plane tilt, [0, 60)
  object_size: [70.0, 140.0]     # longest horizontal extent, mm, >= 1
  object_height: [12.0, 50.0]    # tallest point above the plane, mm, >= 0.5
  volume_near: 300.0             # measurement volume along the camera axis, mm, 0 < near < far
  volume_far: 520.0              # mm, > volume_near
  texels_per_pixel: 1.5          # height-map resolution, > 0
  march_steps: 28                # camera-ray samples through the height slab, >= 1
  refine_steps: 5                # >= 1
  shadow_steps: 16               # >= 1
  mesh_fraction: 1.0             # share of mesh scenes when meshes are given, [0, 1]
  mesh_size: [70.0, 140.0]       # user meshes are scaled to this extent (pose=random), mm, >= 1
material:                        # shiny twin (per object range, then spatial texture)
  albedo: [0.01, 0.1]            # Lambertian part under the metal lobe, [0, 1]
  roughness: [0.15, 0.6]         # perceptual roughness (alpha = r^2), [0.02, 1]
  specular: [0.6, 1.5]           # strength of the lobe, [0, 10]
  f0: [0.55, 0.97]               # metal Fresnel at normal incidence, [0, 1]
  variation: 0.35                # spatial texture amplitude of albedo / roughness, [0, 1]
  scratches: [0, 24]             # scratches per object, integers >= 0
  marks_probability: 0.8         # machining marks on machined parts and gears, [0, 1]
  marks_slope: [0.01, 0.06]      # [0, 1]
  coating_albedo: [0.6, 0.75]    # matte coating of the diffuse twin (peaks ~225 grey levels), [0, 1]
  background_albedo: [0.15, 0.45]  # [0, 1]
  background_specular: 0.05      # >= 0
  background_roughness: 0.7      # [0.02, 1]
  lobes: [ggx]                   # highlight families drawn per scene: ggx, blinn_phong, ward, brushed
  lobe_weights: [1.0]            # one per lobe, >= 0, sum > 0
  anisotropy: [0.5, 0.9]         # ward / brushed: alpha_x, alpha_y = alpha (1 +- a), [0, 0.95]
camera:
  exposure: 1.0                  # span: relative exposure time, > 0
  gain: 1.0                      # span: > 0; scales signal and both noises
  sensitivity: 300.0             # grey level of a white Lambertian facing the projector at the working distance, > 0
  gamma: 1.0                     # span: residual projector gamma after compensation, > 0
  projector_black: 0.004         # DLP leakage at pattern 0, [0, 1]
  ambient: [0.005, 0.03]         # ambient light relative to the projector's white (per scene), [0, 10]
  read_noise: 0.6                # span: grey levels, >= 0
  shot_noise: 0.03               # span: variance per grey level (1 / electrons per level), >= 0
  black_level: 0.0               # >= 0
  defocus_px: 0.8                # span: projector defocus, Gaussian sigma in projector px, >= 0
  pixel_footprint: 0.3           # camera pixel integration (sigma in camera px), >= 0
  camera_blur_px: 0.0            # span: camera lens blur (image space), sigma in camera px, >= 0
  bracket: [0.1, 4.0]            # shiny twin's other exposure times (x exposure), each > 0
  dark_level: 10.0               # NPR: brightest frame below this is underexposed
  glare: [0.0, 0.0]              # share of the light spread into a veiling haze, [0, 0.5] (0: off)
  glare_radius: [0.05, 0.2]      # haze sigma, share of the image's longer side, [0.005, 1]
  bloom: [0.0, 0.0]              # share of over-full charge spilled to neighbours, [0, 1] (0: off)
  bloom_px: [1.0, 3.0]           # spill sigma, camera px, [0.3, 20]
  interreflection: [0.0, 0.0]    # strength of one specular bounce onto nearby surfaces, [0, 1] (0: off)
  interreflection_px: [2.0, 8.0] # blur of the bounce, camera px, [0.5, 50]
  interreflection_shift: [0.02, 0.08]  # bounce offset, share of the image's longer side, [0, 0.5]
sequence:
  steps: [3, 4, 12]              # distinct step counts >= 3
  period: 40.0                   # projector px (the phase unit); 5 bits x 40 = 1280
  period_scale: [1.0, 1.0]       # projected period = period x this, log-uniform per scene, [0.05, 20]
  bits: 5                        # 2**bits x period x period_scale low must cover the projector width
  offset: 0.0                    # phase offset, rad
  min_modulation: 1.5            # grey levels (paper's B threshold)
  npr_sequence: ps4              # the shiny capture the npr mask describes
  bracket_sequences: [ps4, gray] # bracket captures
