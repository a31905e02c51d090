# Hydra multirun on a Ray cluster (hydra-ray-launcher): pip install -e ".[ray]"
#   python run.py -m hydra/launcher=ray_local k=300,1800 compensation=true,false
# By default ray.init starts a local cluster on this machine (every core, one trial per CPU).
#   hydra.launcher.ray.init.num_cpus=2           cap the local cluster at 2 CPUs
#   hydra.launcher.ray.init.address=auto         join the cluster already running here
#   hydra.launcher.ray.init.address=ray://HEAD:10001   an existing remote cluster (Ray client)
# Jobs run in Ray worker processes: admitsim must be importable there (pip install -e .).
defaults:
  - ray
  - _self_

ray:
  init:
    address: null            # null: start a local cluster
    num_cpus: null           # null: every core of this machine
    include_dashboard: false # the dashboard is not needed to run trials
    log_to_driver: true      # the trials' summary lines reach this terminal
  remote:
    num_cpus: 1              # a trial is single-threaded
