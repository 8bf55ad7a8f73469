name: robustness
base: /work/cell1/configs/quick.yaml
grid:
  seed:
  - 0
  - 1
  trajectory.kind:
  - auto
  robot.q0:
  - null
random:
  count: 15
  seed: 7
  ranges:
    trajectory.amplitude:
    - 0.3
    - 1.0
    trajectory.frequencies:
    - - 0.5
      - 1.5
    - - 1.0
      - 3.0
    scenario.payload_mass:
    - 0.0
    - 1.5
    scenario.disturbance_amplitude:
    - - 0.0
      - 4.0
    - - 0.0
      - 20.0
cell:
  num_cpus: 1
  retries: 2
arnac_torch: 0.3.0
