name: robust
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
  reference_substeps: 40
  tolerance: null
robot:
  urdf: two_link
  end_link: null
  gravity:
  - 0.0
  - 0.0
  - -9.81
  q0:
  - 0.6
  - 0.4
  viscous: null
  coulomb: null
  dynamics: auto
  algorithm: crba
scenario:
  friction: true
  payload_time: 3.0
  payload_mass: 0.5
  payload_link: null
  disturbance_time: 6.0
  disturbance_amplitude:
  - 2.0
  - 10.0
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
  kind: paper
  amplitude: 0.5
  frequencies:
  - 1.0
  - 2.0
  margin: 0.1
  q0_offset: null
gains:
  kc:
  - 60.0
  - 80.0
  kt:
  - 15.0
  - 35.0
  kp:
  - 1400.0
  - 800.0
  kd:
  - 35.0
  - 20.0
  lam:
  - 10.0
  - 5.0
  k:
  - 55.0
  - 40.0
  adaptation_rate: 20.0
  k_sigma: 0.5
  k_u: 0.5
  rule: null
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
  - linear
  - nnbc
  nnbc_seeds: 10
pretrain:
  horizon: 3.0
  methods:
  - acroa
  - grad
  seeds: 3
  evaluations: 10000
  budgets:
    grad: 400
  options:
    acroa:
      reac_num: 50
      iterations: 100
    grad:
      starts: 8
      lr: 0.05
tune:
  controllers:
  - ctc
  - pd
  - linear
  - nnbc
  - arnac
  - grad
  method: cmaes
  evaluations: 300
  budgets: {}
  seeds: 3
  box: {}
  gains: {}
  torque_rms_weight: 0.0
  joint: false
  options: {}
output:
  tensorboard: true
  figures: true
  log_every: 10
plant:
  engine: torch
  friction: sgn
  torque_limits: null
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
  draws: 16
  seed: 1000
