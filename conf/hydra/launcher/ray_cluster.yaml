# Hydra multirun on an existing Ray cluster (hydra-ray-launcher): pip install -e ".[ray]"
#   ray start --head                 # (or a cluster someone else runs)
#   python run.py -m hydra/launcher=ray_cluster k=100,300,1000,1800,2500 compensation=true,false
#   python run.py -m hydra/launcher=ray_cluster hydra.launcher.ray.init.address=ray://HEAD:10001 ...
# address=auto joins the cluster that `ray start` made on this node. admitsim (and this repo's
# conf/) must be installed on every node; the run folders are written on the node that runs
# the job, so give a shared hydra.sweep.dir on a multi-node cluster.
defaults:
  - ray_local
  - _self_

ray:
  init:
    address: auto
    num_cpus: null           # set by the cluster, not by the driver
