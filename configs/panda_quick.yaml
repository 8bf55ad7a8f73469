# A first look at a 7-joint arm: panda.yaml at a small budget (4 s, one NNBC draw, ACROA with 40
# evaluations), both events inside the 4 s. The recipe for any URDF arm: change robot.urdf and
# robot.end_link (see README, "Your robot").
#   python -m arnac_torch.train --config configs/panda_quick.yaml
extends: panda.yaml
name: panda_quick

sim:
  T: 4.0

scenario:
  payload_time: 1.5
  disturbance_time: 3.0

baselines:
  nnbc_seeds: 1

pretrain:
  horizon: 1.0              # s, the design model before the payload
  methods: [acroa]
  seeds: 1
  evaluations: 40
  options:
    acroa: {reac_num: 10}
