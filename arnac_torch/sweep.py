"""``python -m arnac_torch.sweep``: a grid of training runs on Ray.

The command only; the code is :mod:`arnac_torch.pipeline.sweep`.
"""

from arnac_torch._cli import exit_program
from arnac_torch.pipeline.sweep import main

if __name__ == "__main__":
    exit_program(main())
