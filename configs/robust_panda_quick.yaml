# Issue 35's study on the Panda, cut to what a 2-core machine runs in well under an hour:
# panda_quick.yaml's 4-s scenario under the URDF's torque limits, every controller tuned at an
# equal budget of 24 evaluations (one seed) on K = 4 draws of the same distribution as
# robust_panda.yaml (±20 % link masses, encoder-level noise, 0-3 periods of delay), evaluated
# on 8 held-out draws:
#   python -m arnac_torch.train --config configs/robust_panda_quick.yaml
# and its nominal-tuned arm:
#   python -m arnac_torch.train --config configs/robust_panda_quick.yaml --set scenario.randomize.draws=0
# Far too small a budget for the answer to stand: configs/robust_panda.yaml is the study.
extends: panda_quick.yaml
name: robust_panda_quick

plant:
  torque_limits: urdf

baselines:
  controllers: [ctc, pd, nnbc]
  nnbc_seeds: 1

tune:
  controllers: [ctc, pd, nnbc, arnac]
  method: cmaes
  evaluations: 24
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
  delay_max: 16
  noise_q: [0.0, 1.0e-4, 1.0e-3]
  noise_qd_per_q: 200.0
  draws: 8
  seed: 1000
