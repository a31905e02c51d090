# admitsim: one trial of the bin-to-shelf task (paper Sec. 5).
#   python run.py exp=3 k=300
#   python run.py -m exp=1,2,3,4
# Every key, its type, unit and default: admitsim/config.py (TrialConf).
defaults:
  - trial_schema
  - backend: pybullet
  # -m sweeps run in parallel on this machine's cores (hydra-joblib-launcher, n_jobs=-1).
  # Presets in conf/hydra/launcher/: ray_local, ray_cluster, slurm (README: Sweeps and launchers).
  - override hydra/launcher: joblib
  # Hydra's basic sweeper, minus its serial second composition of every job before the first
  # one starts: the entry point has composed and validated them (hydra_plugins/admitsim_sweeper).
  - override hydra/sweeper: admitsim
  - _self_

# The paper's experiments (Table 1). `exp` picks one; k and compensation follow it (the
# schema interpolates them) unless given on the command line. exp is a plain value, not a
# config group: Hydra parses `exp=3` as an integer, which a group name cannot be.
exp: 3
experiments:
  "1": {k: 1800.0, compensation: false}
  "2": {k: 2500.0, compensation: false}
  "3": {k: 300.0, compensation: true}
  "4": {k: 300.0, compensation: false}

hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}_exp${exp}_k${k}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
