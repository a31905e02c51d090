# No disturbance (the default): the paper's experiments.
pushes: []
