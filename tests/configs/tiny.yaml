# A tiny run for the end-to-end tests: the whole pipeline (baselines, ACROA, gradient
# pretraining, TensorBoard, figures, checkpoints) in a few seconds on 2 cores.
name: tiny
seed: 0

sim:
  T: 0.2

baselines:
  nnbc_seeds: 2

pretrain:
  horizon: 0.05
  seeds: 1
  evaluations: 16
  budgets: {grad: 2}
  options:
    acroa: {reac_num: 4, iterations: 2}
    grad: {starts: 2}

output:
  log_every: 10
