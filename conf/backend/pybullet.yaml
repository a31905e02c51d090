# The PyBullet UR5e scene (admitsim/backends/pybullet_backend.py). Schema: PyBulletConf.
defaults:
  - pybullet_schema
name: pybullet
