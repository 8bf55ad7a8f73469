# quick.yaml with every controller's gains tuned at one small budget: the base of the tuned
# robustness sweep (configs/robustness_tuned.yaml); a first look at tuning in a few minutes.
#   python -m arnac_torch.train --config configs/tuned_quick.yaml
extends: quick.yaml
name: tuned_quick

baselines:
  controllers: [ctc, pd, linear, nnbc]

pretrain:
  methods: [acroa]

tune:
  controllers: [ctc, pd, linear, nnbc, arnac]
  method: cmaes
  evaluations: 60
  seeds: 2
