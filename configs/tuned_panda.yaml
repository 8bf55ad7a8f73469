# A fair fight on the Franka Panda under its URDF torque limits (<limit effort>: 87 N m on
# joints 1-4, 12 N m on 5-7): every controller's gains tuned by the same optimiser at the same
# budget, with the limits applied in tuning and deployment. panda.yaml's robot, scenario and
# gains rule, with a smaller pretraining budget so that the whole run fits in minutes:
#   python -m arnac_torch.train --config configs/tuned_panda.yaml
# Without the limits (a tuned gain then grows to its box edge):
#   python -m arnac_torch.train --config configs/tuned_panda.yaml --set plant.torque_limits=none
extends: panda.yaml
name: tuned_panda

sim:
  T: 10.0

plant:
  torque_limits: urdf

baselines:
  controllers: [ctc, pd, nnbc]
  nnbc_seeds: 2

pretrain:
  horizon: 1.0
  methods: [acroa]
  seeds: 2
  evaluations: 300
  options:
    acroa: {reac_num: 20}

tune:
  controllers: [ctc, pd, nnbc, arnac]
  method: cmaes
  evaluations: 120
  seeds: 3
