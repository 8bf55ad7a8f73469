"""Load a controller a run saved, run it in the closed loop it was deployed in, print the RMSE.

    python examples/closed_loop.py runs/paper-<timestamp>/rbf_arnac.pt
    python examples/closed_loop.py runs/panda-<timestamp>/ctrl_ctc.pt

Any checkpoint of a run works (rbf_<name>.pt for the adaptive controllers, ctrl_<name>.pt for
the memory-less ones), on any robot: the checkpoint carries the gains, the network and the robot.
"""

import sys

import torch

import arnac_torch

path = sys.argv[1]
controller = arnac_torch.load_controller(path)  # exactly the deployed law, gains and network
info = arnac_torch.checkpoint_info(path)  # name, gains, dt, robot, method, config
spec = arnac_torch.rollout_spec(path)  # the run's robot, scenario, trajectory, T, dt, q(0)
network = info["network"]  # shapes, or None for a memory-less law
batch = (network["population"] or 1) if network else 1  # nnbc: one robot per seed
with torch.no_grad():
    rollout = arnac_torch.simulate(controller, spec, batch=batch)
print(f"{info['controller']['name']} on {info['robot']['name']}, {info['controller']['settings']}")
print("RMSE per joint (rad):", [round(v, 5) for v in rollout.rmse.mean(0).tolist()])
