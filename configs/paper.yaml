# The paper's full experiment (SPEC.md §1–§6). Every key and its default lives in
# arnac_torch/pipeline/config.py; this file spells out the values that define the experiment.
name: paper
seed: 0
device: cpu
dtype: float64

robot:               # the paper's two-link arm (Table 1), closed form; the same as its URDF
  urdf: two_link
  q0: [0.6, 0.4]     # rad, Table 1

sim:
  T: 10.0            # s (the paper's figures; events at 3 s and 6 s)
  dt: 0.001          # s, control period; ZOH torque, RK4 plant
  integrator: rk4

scenario:
  friction: true         # eq. 28, from t = 0
  payload_time: 3.0      # eq. 29: m2 -> 1.5 kg is a 0.5-kg payload at the tip
  payload_mass: 0.5
  disturbance_time: 6.0  # eq. 30: u = [2 cos 10t, 10 sin 10t]
  disturbance_amplitude: [2, 10]
  disturbance_frequency: 10

trajectory:
  kind: paper        # q_d1 = 0.3 cos t + 0.7 sin 2t, q_d2 = 0.3 sin t + 0.7 cos 2t

gains:
  kc: [60, 80]       # CTC, eq. 33
  kt: [15, 35]
  kp: [1400, 800]    # PD, eq. 35
  kd: [35, 20]
  lam: [10, 5]       # NNBC / ARNAC / grad, eq. 36
  k: [55, 40]
  adaptation_rate: 20
  k_sigma: 0.5
  k_u: 0.5

network:
  hidden: 10                  # r
  width_range: [-10, 10]      # b
  centre_range: [-1, 1]       # Z
  weight_range: [-5, 5]       # W

baselines:
  controllers: [ctc, pd, nnbc]
  nnbc_seeds: 10

pretrain:
  horizon: 3.0       # s, on the design model (friction, no payload change, no disturbance)
  methods: [acroa, grad]
  seeds: 3           # runs per method, seeds 1000, 1001, 1002
  evaluations: 10000 # objective rows per run (ACROA's 100 iterations bind first: ~8 000)
  budgets:
    grad: 400        # 8 starts x 50 Adam steps (a forward + backward pass counts 8)
  options:
    acroa: {reac_num: 50, iterations: 100}   # the paper: ReacNum = 50, 100 iterations
    grad: {starts: 8, lr: 0.05}
