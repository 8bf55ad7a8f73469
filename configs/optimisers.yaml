# Is ACROA worth it? Every optimiser of arnac_torch.optim on the paper's pretraining objective
# (the design model, 3-s horizon, the same box), at ONE equal budget of objective evaluations per
# run, 5 seeds each (seeds 1000..1004, the same for every method), each with its library's /
# the paper's default options: nothing is tuned for one method. The gradient method's budget is
# counted honestly: one forward + backward pass through the rollout over its 8 starts counts 8
# evaluations (so it makes 1000 / 8 = 125 Adam steps); results.md also compares the methods at
# equal wall time. Every method's networks are then deployed on the full scenario.
name: optimisers
seed: 0

robot:
  urdf: two_link
  q0: [0.6, 0.4]

baselines:
  controllers: [ctc, pd, nnbc]
  nnbc_seeds: 10

pretrain:
  horizon: 3.0
  methods: [acroa, cmaes, de, random, grad]
  seeds: 5
  evaluations: 1000
  budgets: {}
  options:
    acroa: {reac_num: 50}        # the paper's ReacNum; iterations set by the budget
    grad: {starts: 8, lr: 0.05}

output:
  figures: true
