# Is ARNAC robust? The paper's arm over 30 random cells: 15 random trajectories (two sines per
# joint, random amplitude and frequencies), payloads and disturbance amplitudes, each with two
# seeds, on quick.yaml's small pretraining budget (the claim under test is about the controller
# across scenarios, not about the optimiser's budget).
#   python -m arnac_torch.sweep --config configs/robustness.yaml
name: robustness
base: quick.yaml
grid:
  seed: [0, 1]
  trajectory.kind: [auto]
  robot.q0: [null]                # q(0) = q_d(0) + (0.3, -0.3), as the paper's offset
random:
  count: 15
  seed: 7
  ranges:
    trajectory.amplitude: [0.3, 1.0]                   # rad peak (continuous joints: x 1 rad)
    trajectory.frequencies: [[0.5, 1.5], [1.0, 3.0]]   # rad/s of the two sines
    scenario.payload_mass: [0.0, 1.5]                  # kg appearing at the tip at 3 s
    scenario.disturbance_amplitude: [[0.0, 4.0], [0.0, 20.0]]  # N m (paper: 2, 10)
cell:
  num_cpus: 1
