# Does the ranking after tuning hold across scenarios? robustness.yaml's random cells (random
# two-sine trajectories, payloads, disturbance amplitudes) on tuned_quick.yaml: in every cell
# each controller's gains are tuned at one budget on that cell's design model, then deployed.
# summary.md judges arnac_tuned against the other tuned rows (and arnac against the defaults).
#   python -m arnac_torch.sweep --config configs/robustness_tuned.yaml
name: robustness_tuned
base: tuned_quick.yaml
grid:
  seed: [0]
  trajectory.kind: [auto]
  robot.q0: [null]
random:
  count: 10
  seed: 7
  ranges:
    trajectory.amplitude: [0.3, 1.0]
    trajectory.frequencies: [[0.5, 1.5], [1.0, 3.0]]
    scenario.payload_mass: [0.0, 1.5]
    scenario.disturbance_amplitude: [[0.0, 4.0], [0.0, 20.0]]
cell:
  num_cpus: 1
