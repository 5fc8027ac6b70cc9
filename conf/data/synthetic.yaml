# The built-in digital twin, rendered once into memory and split by scene.
_target_: src.data.datamodule.FringeDataModule
scenes:
  _target_: src.data.synthetic.SyntheticScenes
  n: 300                       # scenes, all splits together (210 / 60 / 30)
  size: [128, 128]             # rendered image size [H, W]
  seed: 0
  cache: memory                # memory | disk (shards in cache_dir, reused by later runs) | none (render per access)
  cache_dir: ${paths.data_dir}/cache
  simulator: ${oc.select:simulate,{}}  # SimConfig settings: the simulate group when selected (simulate=wide)
split: {train: 0.7, val: 0.2, test: 0.1}
split_seed: 0
sequence: ps3                  # the restored phase-shift sequence (model input shiny/ps3 -> target diffuse/ps3)
crop_size: 64                  # training/validation crops; testing uses full images
flip: true
batch_size: 8
eval_batch_size: 8
num_workers: 0                 # 0 on 2 cores; more on a workstation (workers are seeded per rank)
pin_memory: false
seed: ${seed}
keys:                          # what a training batch carries (Gray code: the net's phase input in training)
  - shiny/${data.sequence}
  - diffuse/${data.sequence}
  - npr
  - truth/mask
  - shiny/gray
  - shiny/gray_inverse
  - shiny/complementary
val_keys:                      # + what the validation metrics decode (Gray code, matte 12-step reference, truth)
  - shiny/${data.sequence}
  - diffuse/${data.sequence}
  - npr
  - shiny/gray
  - shiny/gray_inverse
  - shiny/complementary
  - diffuse/ps12
  - diffuse/gray
  - diffuse/gray_inverse
  - diffuse/complementary
  - truth/phase
  - truth/mask
  - truth/depth
test_keys: null                # all: the pipeline evaluation runs every baseline on the test scenes
