# Issue 35's study on the paper's arm: every controller tuned at equal budget (tuned.yaml's
# tune section) on a distribution of plants -- ±20 % link masses, encoder-level noise, 0-3
# periods of actuation delay -- and evaluated on held-out draws of the same distribution
# (margins.seed), with the delay margin and the noise-sensitivity curve beside it:
#   python -m arnac_torch.train --config configs/robust.yaml
# The nominal-tuned arm of the comparison is the same run trained on the design model:
#   python -m arnac_torch.train --config configs/robust.yaml --set scenario.randomize.draws=0
# Cost: pretraining and tuning score every candidate on K = 4 draws (about 4x tuned.yaml's).
extends: tuned.yaml
name: robust

scenario:
  randomize:
    mass: [0.8, 1.2]        # factor per link
    noise_q: [0.0, 1.0e-4]  # rad (a 17-bit encoder counts 4.8e-5 rad)
    noise_qd: [0.0, 2.0e-2] # rad/s (a filtered difference at 1 kHz)
    delay: [0, 3]           # control periods
    draws: 4                # K training draws, seed 0
    objective: mean

margins:
  enabled: true
  rmse_bound: 0.05          # rad, over the whole 10-s scenario
  delay_max: 32
  noise_q: [0.0, 3.0e-5, 1.0e-4, 3.0e-4, 1.0e-3]
  noise_qd_per_q: 200.0     # σ_q̇ = 200 · σ_q: 0.02 rad/s at σ_q = 1e-4 rad
  draws: 16                 # held-out evaluation draws
  seed: 1000
