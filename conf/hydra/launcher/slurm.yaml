# Hydra multirun on Slurm through submitit (hydra-submitit-launcher): pip install -e ".[slurm]"
#   python run.py -m hydra/launcher=slurm hydra.launcher.partition=cpu k=300,1800 seed=0,1,2
# One trial per Slurm array task: one CPU, little memory, well under an hour. Run folders
# (and submitit's logs in <sweep dir>/.submitit) must be on a file system the nodes share.
# Without Slurm, the same queue settings run on this machine with hydra/launcher=submitit_local.
defaults:
  - submitit_slurm
  - _self_

timeout_min: 30          # minutes per trial (a 60 s simulated trial takes a few s to a minute)
cpus_per_task: 1         # a trial is single-threaded
mem_gb: 2
tasks_per_node: 1
nodes: 1
partition: null          # your cluster's partition: hydra.launcher.partition=...
array_parallelism: 64    # at most this many trials at once
setup: null              # commands run before the trial, e.g. ["module load python/3.11"]
