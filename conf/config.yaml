# admitsim: one trial of the bin-to-shelf task (paper Sec. 5).
#   python run.py exp=3 k=300
#   python run.py -m exp=1,2,3,4
# Every key, its type, unit, default and bounds: python run.py --help (declared beside each
# field of the schema: admitsim/config.py and the dataclasses it gathers).
defaults:
  - trial_schema
  # Options: the registered backends (admitsim/backends/__init__.py), no YAML file each.
  - backend: pybullet
  # Pushes on the payload or gripper (conf/disturbance/, admitsim/disturbances.py): none.
  - disturbance: none
  # -m sweeps run in parallel on this machine's cores: hydra-joblib-launcher with Hydra's
  # state pickled once per sweep (hydra_plugins/admitsim_launcher), n_jobs=-1. Presets in
  # conf/hydra/launcher/: ray_local, ray_cluster, slurm (README: Sweeps).
  - override hydra/launcher: admitsim
  # Hydra's basic sweeper, which checks every job before the sweep starts
  # (hydra_plugins/admitsim_sweeper).
  - override hydra/help: admitsim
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
  callbacks:
    # Validates a run's config before Hydra makes its run folder (admitsim/cli.py).
    check:
      _target_: admitsim.cli.CheckConfig
  run:
    # A run is named by what it ran (admitsim.summary.run_label), and the time to the
    # microsecond keeps two runs started in the same second apart.
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S-%f}_${admitsim_label:}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S-%f}
    subdir: ${hydra.job.num}
  job:
    chdir: false
