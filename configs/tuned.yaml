# A fair fight on the paper's arm: every controller's gains tuned by the same optimiser at the
# same budget (issue 21), then deployed beside its default. paper.yaml's scenario, gains and
# pretraining (so the default rows are paper.yaml's numbers), plus the `tune` section:
#   python -m arnac_torch.train --config configs/tuned.yaml
# The paper's arm has no torque limits (plant.torque_limits: none), so a tuned gain is bounded
# by its box only; the same comparison under limits:
#   python -m arnac_torch.train --config configs/tuned.yaml --set "plant.torque_limits=[100, 50]"
extends: paper.yaml
name: tuned

baselines:
  controllers: [ctc, pd, linear, nnbc]
  nnbc_seeds: 10

tune:
  controllers: [ctc, pd, linear, nnbc, arnac, grad]
  method: cmaes           # every controller: the same optimiser ...
  evaluations: 300        # ... and the same budget per seed (the default gains are the first)
  seeds: 3                # independent runs per controller; the best J's gains are deployed
  # box: {kp: [0.1, 10]}  # per gain, factors of the config's value (default x[0.1, 10])
