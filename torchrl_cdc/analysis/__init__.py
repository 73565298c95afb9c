"""Analysis of trained runs: the learned communication graph and team-size transfer.

Built on the training layer (it loads run directories), so it sits beside
``torchrl_cdc.training`` in the package's layering.

* :mod:`.rollout`: greedy rollouts recording positions and the message weights ``H^t``.
* :mod:`.centrality`: degree and eigenvector centrality (paper Table 3, Fig. 6).
* :mod:`.plots`: arena frames, GIF, heatmap and circular graph (paper Figs. 5-6).
* :mod:`.communication`: everything of paper Section 4.4 for one run, written to a folder.
* :mod:`.transfer`: a policy trained with one team size evaluated with others (paper Appendix A).
* :mod:`.shortfall`: whether Formation/Line agents miss their targets by shape or by spacing.
* :mod:`.critic_fit`: how fast each shape of the recurrent critic fits a fixed behaviour's value.
* :mod:`.message_probe`: whether a Line agent's message tells it where its target is.
* :mod:`.collisions`: when in the episode a Navigation team collides.
* :mod:`.proximity`: whether the message weights favour near agents.
* :mod:`.connectivity`: how saturated the edge strengths are and how the weights follow them.
"""

from torchrl_cdc.analysis.centrality import (
    degree_centrality,
    degree_statistics,
    degree_table_markdown,
    eigenvector_centrality,
)
from torchrl_cdc.analysis.collisions import collision_timing
from torchrl_cdc.analysis.communication import analyse_communication
from torchrl_cdc.analysis.connectivity import connectivity_statistics, weight_statistics
from torchrl_cdc.analysis.message_probe import message_probe
from torchrl_cdc.analysis.proximity import weight_by_distance
from torchrl_cdc.analysis.rest import rest_probe
from torchrl_cdc.analysis.rollout import (
    CommunicationRollout,
    LoadedRun,
    capture_message_weights,
    load_run,
    record_rollout,
    rollout_run,
)
from torchrl_cdc.analysis.shortfall import shape_distance, shortfall
from torchrl_cdc.analysis.transfer import team_size_transfer, transfer_table_markdown

__all__ = [
    "CommunicationRollout",
    "LoadedRun",
    "analyse_communication",
    "capture_message_weights",
    "collision_timing",
    "connectivity_statistics",
    "degree_centrality",
    "degree_statistics",
    "degree_table_markdown",
    "eigenvector_centrality",
    "load_run",
    "message_probe",
    "record_rollout",
    "rest_probe",
    "rollout_run",
    "shape_distance",
    "shortfall",
    "team_size_transfer",
    "transfer_table_markdown",
    "weight_by_distance",
    "weight_statistics",
]
