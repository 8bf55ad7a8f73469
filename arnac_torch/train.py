"""``python -m arnac_torch.train``: the main job: pretraining, tuning, deployment and the run
directory.

The command only; the code is :mod:`arnac_torch.pipeline.train`.
"""

from arnac_torch._cli import exit_program
from arnac_torch.pipeline.train import main

if __name__ == "__main__":
    exit_program(main())
