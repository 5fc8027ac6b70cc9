defaults:
  - default
accelerator: cpu
devices: 1
max_epochs: 300
# The main job's budget: fitting stops after 8 min 15 s (about 9.5 minutes all in on 2 cores: data ~8 s,
# the final validation ~3 s, the 24-pass pipeline test ~40 s); trainer.max_time=null for an epoch-bounded run.
max_time: "00:00:08:15"
check_val_every_n_epoch: 10    # validate every 10 epochs (an epoch of the main job is ~26 steps)
