defaults:
  - default
accelerator: cpu
devices: 1
max_epochs: 300
# The main job's budget: fitting stops after 7 minutes (under 9 minutes all in on 2 cores);
# trainer.max_time=null for an epoch-bounded run.
max_time: "00:00:07:00"
check_val_every_n_epoch: 10    # an epoch is ~26 steps here: validating each one costs 30 % of the fit
