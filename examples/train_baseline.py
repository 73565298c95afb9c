"""Train a baseline (MADDPG, IPPO, or IPPO with the heat-kernel communication layer).

    python examples/train_baseline.py --algorithm maddpg --scenario formation

Same flags and outputs as ``train_cdc.py`` (``--help`` lists them).
"""

from torchrl_cdc.training.cli import main

if __name__ == "__main__":
    main(["maddpg", "ippo", "ippo_heat_kernel"], description=__doc__)
