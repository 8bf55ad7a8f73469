# configs/robust.yaml reduced to minutes on 2 cores (tuned_quick.yaml's budgets, 2-s scenario,
# no events within it): the machinery of the study, not its answer.
#   python -m arnac_torch.train --config configs/robust_quick.yaml
#   python -m arnac_torch.train --config configs/robust_quick.yaml --set scenario.randomize.draws=0
extends: tuned_quick.yaml
name: robust_quick

sim:
  T: 2.0

tune:
  evaluations: 40
  seeds: 1

scenario:
  randomize:
    mass: [0.8, 1.2]
    noise_q: [0.0, 1.0e-4]
    noise_qd: [0.0, 2.0e-2]
    delay: [0, 3]
    draws: 4
    objective: mean

margins:
  enabled: true
  rmse_bound: 0.05
  delay_max: 32
  noise_q: [0.0, 1.0e-4, 1.0e-3]
  noise_qd_per_q: 200.0
  draws: 8
  seed: 1000
