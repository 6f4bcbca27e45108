"""Train a residual policy on a behavioural prior, and evaluate one.

    python train.py --help                      # train (the default command); every flag
    python train.py eval --checkpoint DIR       # evaluate an exported policy, optionally film it
    python train.py irl --cost rbf --model mjx  # learn a cost from the placing demonstration (MBIRL)

The command line lives in rlfd/cli.py (also installed as `rlfd-train`), the training loop in
rlfd/training.py.
"""

import sys

from rlfd.cli import main

if __name__ == "__main__":
    sys.exit(main())
