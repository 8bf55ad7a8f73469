"""``python -m arnac_torch.export``: a checkpoint exported as an AOTInductor package for C++.

The command only; the code is :mod:`arnac_torch.deploy.export`.
"""

from arnac_torch._cli import exit_program
from arnac_torch.deploy.export import main

if __name__ == "__main__":
    exit_program(main())
