# configs/robust.yaml's study on the Panda (tuned_panda.yaml's robot, gains and tuning):
#   python -m arnac_torch.train --config configs/robust_panda.yaml
#   python -m arnac_torch.train --config configs/robust_panda.yaml --set scenario.randomize.draws=0
extends: tuned_panda.yaml
name: robust_panda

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
  noise_q: [0.0, 3.0e-5, 1.0e-4, 3.0e-4, 1.0e-3]
  noise_qd_per_q: 200.0
  draws: 16
  seed: 1000
