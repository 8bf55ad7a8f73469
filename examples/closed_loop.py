"""Load a pretrained network, build the adaptive controller, run the paper's scenario.

    python examples/closed_loop.py runs/paper-<timestamp>/rbf_arnac.pt
"""

import sys

import torch

import arnac_torch

net = arnac_torch.load_rbf(sys.argv[1])  # an RBFNN nn.Module (b, Z, Ŵ(0))
controller = arnac_torch.AdaptiveRBF(net)  # eq. 20 + eq. 22, the paper's gains
spec = arnac_torch.RolloutSpec(T=10.0)  # the paper's arm, scenario, trajectory, q(0)
with torch.no_grad():
    rollout = arnac_torch.simulate(controller, spec)
print("RMSE per joint (rad):", [round(v, 5) for v in rollout.rmse[0].tolist()])
print("first tracking errors:", rollout.error[0, :3].tolist())
