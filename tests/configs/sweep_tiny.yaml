# Four tiny cells for tests/test_sweep.py: tests/configs/tiny.yaml (T = 0.2 s, a minimal
# pretraining budget) over 2 seeds x the disturbance on (at 0.1 s) or off. Single-valued grid
# keys are constant overrides: figures and TensorBoard off, to stay fast; the ablation
# controllers ride along as ordinary controllers.
name: tiny-sweep
base: tiny.yaml
grid:
  seed: [0, 1]
  scenario.disturbance_time: [0.1, null]
  output.figures: [false]
  output.tensorboard: [false]
  baselines.controllers: [[ctc, pd, linear, robust, nnbc, arnac_frozen]]
cell:
  num_cpus: 1
  retries: 2
