"""Train CDC on a swarm task: ``python examples/train_cdc.py --scenario formation --n-agents 4``.

Every hyperparameter is a flag (``--help`` lists them with their defaults: the paper's values
except the departures the README's "Training" section lists). Outputs go to
``--out DIR``: config.json, curves.csv, checkpoints/, eval.json and learning_curve.png.
``--resume DIR`` continues a killed run.
"""

from torchrl_cdc.training.cli import main

if __name__ == "__main__":
    main(["cdc"], description=__doc__)
