# ARNAC on a 7-joint arm: the Franka Panda of example-robot-data (pip install example-robot-data),
# chain root -> panda_link8 (the fingers are locked and lumped into the hand). Nothing below
# names a Panda link: another arm runs by changing robot.urdf only (a builtin
# name, or a URDF path and robot.end_link).
#
# Gains, one rule for every controller (none tuned to win), computed from the loaded robot
# (gains.rule): a critically damped joint of natural frequency w = 10 rad/s on the diagonal of
# M at the middle of the joint ranges (0 for a continuous joint), m_i = M_ii(q_mid): PD
# K_p = m_i w^2, K_d = 2 m_i w; CTC (which multiplies by M itself) K_c = w^2, K_t = 2 w; the
# adaptive law K = 2 m_i w, Lambda = w / 2 (so K Lambda = m_i w^2).
#
# A stiff vendor URDF (joint damping on light links, e.g. the xArm7's) is integrated with
# plant substeps: sim.substeps (default auto) picks the fewest that are stable, see README.
name: panda
seed: 0

robot:
  urdf: panda
  end_link: null           # the builtin's own (panda_link8): --set robot.urdf=ur10 just works
  q0: null                 # q_d(0) + trajectory.q0_offset

trajectory:
  kind: auto               # two sines per joint around the middle of its range
  amplitude: 0.25          # of each half-range
  frequencies: [0.5, 1.0]  # rad/s
  q0_offset: 0.1           # rad, every joint

sim:
  T: 10.0
  dt: 0.001

scenario:
  payload_time: 3.0          # a 1-kg payload appears at panda_link8 at 3 s
  payload_mass: 1.0
  disturbance_time: 6.0
  disturbance_amplitude: 1.0 # N m on every joint (cos on joints 1, 3, 5, 7; sin on 2, 4, 6)
  disturbance_frequency: 10

gains:
  rule: {kind: critically_damped, omega: 10}  # kp, kd, k, kc, kt, lam from the loaded robot
  adaptation_rate: 20
  k_sigma: 0.05
  k_u: 0.05

network:
  hidden: 10                 # D = r (1 + 6 n) = 430

baselines:
  nnbc_seeds: 3

pretrain:
  horizon: 2.0              # s, the design model before the payload at 3 s
  methods: [acroa, grad]
  seeds: 2
  evaluations: 600
  budgets: {grad: 16}
  options:
    acroa: {reac_num: 20}
    grad: {starts: 4}
