"""Train a baseline: ``python examples/train_baseline.py --algorithm {maddpg,ippo} --scenario formation``.

Same flags and outputs as ``train_cdc.py`` (``--help`` lists them).
"""

from torchrl_cdc.training.cli import main

if __name__ == "__main__":
    main(["maddpg", "ippo"], description=__doc__)
