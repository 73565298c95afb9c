"""Train a baseline: ``python examples/train_baseline.py --algorithm {maddpg,ippo,ippo_heat_kernel} --scenario formation``.

Same flags and outputs as ``train_cdc.py`` (``--help`` lists them).
"""

from torchrl_cdc.training.cli import main

if __name__ == "__main__":
    main(["maddpg", "ippo", "ippo_heat_kernel"], description=__doc__)
