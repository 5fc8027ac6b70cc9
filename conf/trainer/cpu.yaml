defaults:
  - default
accelerator: cpu
devices: 1
max_epochs: 200
# The main job's budget: fitting stops after 5 minutes (10 minutes all in on 2 cores);
# trainer.max_time=null for an epoch-bounded run.
max_time: "00:00:05:00"
