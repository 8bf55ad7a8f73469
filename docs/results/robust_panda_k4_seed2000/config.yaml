name: robust_panda
seed: 0
plugins: []
device: cpu
dtype: float64
sim:
  T: 10.0
  dt: 0.001
  integrator: rk4
  substeps: auto
  divergence_limit: 1000.0
  compile: auto
  reference_substeps: null
  tolerance: null
robot:
  urdf: panda
  end_link: null
  gravity:
  - 0.0
  - 0.0
  - -9.81
  q0: null
  viscous: null
  coulomb: null
  dynamics: auto
  algorithm: crba
scenario:
  friction: true
  payload_time: 3.0
  payload_mass: 1.0
  payload_link: null
  disturbance_time: 6.0
  disturbance_amplitude: 1.0
  disturbance_frequency: 10.0
  noise:
    q: 0.0
    qd: 0.0
    seed: 0
  quantisation:
    q: 0.0
  delay: 0
  randomize:
    mass:
    - 0.8
    - 1.2
    com: null
    inertia: null
    viscous: null
    coulomb: null
    noise_q:
    - 0.0
    - 0.0001
    noise_qd:
    - 0.0
    - 0.02
    delay:
    - 0.0
    - 3.0
    payload_mass: null
    payload_time: null
    disturbance_amplitude: null
    seed: 0
    draws: 4
    objective: mean
    cvar_alpha: 0.25
trajectory:
  kind: auto
  amplitude: 0.25
  frequencies:
  - 0.5
  - 1.0
  margin: 0.1
  q0_offset: 0.1
gains:
  kc: 100.0
  kt: 20.0
  kp:
  - 145.49508575636565
  - 279.1468140274015
  - 141.76134090742505
  - 100.03014080436716
  - 3.5783622904494248
  - 5.304123655602286
  - 0.6684151967361223
  kd:
  - 29.09901715127313
  - 55.829362805480294
  - 28.35226818148501
  - 20.006028160873434
  - 0.715672458089885
  - 1.0608247311204573
  - 0.13368303934722445
  lam: 5.0
  k:
  - 29.09901715127313
  - 55.829362805480294
  - 28.35226818148501
  - 20.006028160873434
  - 0.715672458089885
  - 1.0608247311204573
  - 0.13368303934722445
  adaptation_rate: 20.0
  k_sigma: 0.05
  k_u: 0.05
  rule:
    kind: critically_damped
    omega: 10.0
network:
  hidden: 10
  width_floor: 0.001
  width_range:
  - -10.0
  - 10.0
  centre_range:
  - -1.0
  - 1.0
  weight_range:
  - -5.0
  - 5.0
baselines:
  controllers:
  - ctc
  - pd
  - nnbc
  nnbc_seeds: 2
pretrain:
  horizon: 1.0
  methods:
  - acroa
  seeds: 2
  evaluations: 300
  budgets:
    grad: 16
  options:
    acroa:
      reac_num: 20
    grad:
      starts: 4
tune:
  controllers:
  - ctc
  - pd
  - nnbc
  - arnac
  method: cmaes
  evaluations: 120
  budgets: {}
  seeds: 3
  box: {}
  gains: {}
  torque_rms_weight: 0.0
  joint: false
  options: {}
output:
  tensorboard: true
  figures: false
  log_every: 10
plant:
  engine: torch
  friction: sgn
  torque_limits: urdf
  joint_limits: false
  compare: []
  model_error:
    mass: 1.0
    com: 1.0
    inertia: 1.0
    viscous: 1.0
    coulomb: 1.0
margins:
  enabled: true
  horizon: null
  rmse_bound: 0.05
  delay_max: 32
  noise_q:
  - 0.0
  - 3.0e-05
  - 0.0001
  - 0.0003
  - 0.001
  noise_qd_per_q: 200.0
  draws: 32
  seed: 2000
