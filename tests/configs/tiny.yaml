# A tiny run for the end-to-end tests: the whole pipeline (baselines, ACROA, gradient
# pretraining, TensorBoard, figures, checkpoints) in a few seconds on 2 cores.
name: tiny
seed: 0

sim:
  T: 0.2

pretrain:
  horizon: 0.05

baselines:
  nnbc_seeds: 2

acroa:
  reac_num: 4
  iterations: 2
  seeds: 1

grad:
  starts: 2
  steps: 1
  seeds: 1

output:
  log_every: 10
