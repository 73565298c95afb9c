"""torchrl-cdc: Connectivity-Driven Communication (Pesce & Montana) as a TorchRL plugin.

Layers, each importing only those below it:

1. ``torchrl_cdc.modules``, ``torchrl_cdc.objectives``, ``torchrl_cdc.envs``: building blocks.
2. ``torchrl_cdc.algorithms``: recipes (CDC, MADDPG, IPPO) that assemble policy, loss and schedule.
3. ``torchrl_cdc.training``: one trainer over any recipe, with evaluation, checkpoints and logging.
4. ``examples/`` and ``benchmarks/``: thin command-line entry points.
"""

__version__ = "0.1.0"
