"""Cold compile vs a warm inductor cache vs torch.compiler.load_cache_artifacts, in fresh processes.

Run each mode in its own process, with its own TORCHINDUCTOR_CACHE_DIR:
    TORCHINDUCTOR_CACHE_DIR=c1 python benchmarks/cache_artifacts.py save art.bin   # cold, saves
    TORCHINDUCTOR_CACHE_DIR=c1 python benchmarks/cache_artifacts.py warm -         # on-disk cache
    TORCHINDUCTOR_CACHE_DIR=c2 python benchmarks/cache_artifacts.py load art.bin   # artifacts
    TORCHINDUCTOR_CACHE_DIR=c3 python benchmarks/cache_artifacts.py cold -
(docs/decisions/2026-12-24-cache-artifacts.md).
"""

import sys
import time

t0 = time.perf_counter()
import torch  # noqa: E402

import arnac_torch as a  # noqa: E402
from arnac_torch.sim.simulation import RolloutSpec, simulate  # noqa: E402

mode, art = sys.argv[1], sys.argv[2]
if mode == "load":
    with open(art, "rb") as f:
        torch.compiler.load_cache_artifacts(f.read())
robot = a.TwoLinkArm()
torch.manual_seed(0)
ctrl = a.AdaptiveRBF(a.RBFNN(10, 10, 2, population=50))
spec = RolloutSpec(
    robot=robot, scenario=a.Scenario(), trajectory=a.paper_trajectory(), T=1.0, dt=1e-3
)
t1 = time.perf_counter()
with torch.no_grad():
    r = simulate(ctrl, spec, batch=50, compile=True, record=False)
t2 = time.perf_counter()
if mode == "save":
    blob = torch.compiler.save_cache_artifacts()
    with open(art, "wb") as f:
        f.write(blob[0] if blob else b"")
diverged = int(r.diverged.sum())
print(f"{mode}: import {t1 - t0:.1f} s, first rollout {t2 - t1:.1f} s, {diverged} diverged")
