# admitsim's --help (a Hydra help template). The key table is generated from the schema's
# declarations (admitsim.cli.key_table), so it cannot drift from what is validated.
app_name: admitsim
header: |-
  admitsim ${admitsim_version:}: mass-adaptive admittance control of a UR5e
  (Gholampour, Slightam, Beaver: Mass-Adaptive Admittance Control for Robotic Manipulators).
footer: |-
  Sweeps: -m k=300,1000 payload.mass=0.5,1.5 (hydra/launcher=admitsim|joblib|ray_local|slurm).
  Hydra's own options: --hydra-help. Tables from run folders: python -m runners.tables DIR.
template: |-
  ${hydra.help.header}

  Usage: python run.py [KEY=VALUE ...]      one trial (exp=1..4 are the paper's experiments)
         python run.py -m KEY=A,B ...        a sweep, one trial per combination

  == Config groups (GROUP=OPTION) ==
  $APP_CONFIG_GROUPS

  == Keys (KEY=VALUE; nested keys with dots, e.g. payload.mass=3.0) ==
  ${admitsim_keys:}

  ${hydra.help.footer}
