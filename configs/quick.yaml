# Same scenario, time step and gains as paper.yaml (so ctc/pd numbers are identical), with a
# small pretraining budget: a first look in about 30 s on 2 cores (plus about a minute of
# compiling the first time; inductor caches it on disk).
name: quick
seed: 0

baselines:
  nnbc_seeds: 3

pretrain:
  horizon: 0.5
  seeds: 1
  evaluations: 60
  budgets: {grad: 12}
  options:
    acroa: {reac_num: 10, iterations: 5}
    grad: {starts: 4}
