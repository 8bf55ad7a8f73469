# Sim-to-sim: the paper's experiment (configs/paper.yaml) deployed on two independent plants,
# this package's batched model and MuJoCo's import of the same two_link.urdf, with the same
# modelling choices (RK4 at 1 ms, sgn Coulomb + viscous friction as a torque, u at the RK4
# stages, the payload as a welded point mass from 3 s). results.md shows both RMSE tables side
# by side with their relative difference (expected: ~1e-10 or below).
#
# The same run on MuJoCo's own friction and integrator (the saved controllers, no retraining):
#   python -m arnac_torch.evaluate --config configs/sim2sim.yaml \
#       --checkpoint runs/sim2sim-<stamp>/{ctrl_ctc,ctrl_pd,rbf_nnbc,rbf_arnac,rbf_grad}.pt \
#       --set plant.friction=native          # MuJoCo damping + frictionloss (constraint)
#   ... --set plant.friction=native sim.integrator=euler
extends: paper.yaml

plant:
  engine: torch
  compare: [torch, mujoco]
  friction: sgn
  torque_limits: none      # the paper's arm declares no efforts
  joint_limits: false
