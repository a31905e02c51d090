# A real UR5e (or the virtual UR) over RTDE with ur_rtde. Schema: RtdeConf.
# backend.host is required: python run.py backend=rtde backend.host=192.168.1.10
defaults:
  - rtde_schema
name: rtde
