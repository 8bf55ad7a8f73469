# A first sweep: configs/quick.yaml over 2 seeds x the disturbance at 6 s on or off, 4 cells
# (one CPU each) in about a minute and a half on 2 cores. TensorBoard of every cell:
#   tensorboard --logdir runs/<this sweep's directory>/cells
name: sweep-quick
base: quick.yaml
grid:
  seed: [0, 1]
  scenario.disturbance_time: [6.0, null]
cell:
  num_cpus: 1
  retries: 2
