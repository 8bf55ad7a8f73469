"""``python -m arnac_torch.evaluate``: a saved controller evaluated on a config's scenario.

The command only; the code is :mod:`arnac_torch.pipeline.evaluate`.
"""

from arnac_torch._cli import exit_program
from arnac_torch.pipeline.evaluate import main

if __name__ == "__main__":
    exit_program(main())
