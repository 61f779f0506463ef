"""Target allocation of the swarm: costs around the obstacles, the Hungarian oracle, and the distributed
auction every daemon runs (see docs/ARCHITECTURE.md, "Target allocation")."""

from edge.core.allocation.auction import (
    NO_WINNER,
    AuctionParams,
    AuctionStats,
    AuctionVehicle,
    Claim,
    ClaimSet,
    Refutation,
)
from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.oracle import (
    UNASSIGNED,
    Assignment,
    equilibrium_prices,
    hungarian,
    sequential_greedy,
    total_cost,
)
from edge.core.allocation.paths import (
    AllocationError,
    BoxObstacle,
    CylinderObstacle,
    ObstacleShape,
    PathPlanner,
)

__all__ = [
    "NO_WINNER",
    "UNASSIGNED",
    "AllocationError",
    "Assignment",
    "AuctionParams",
    "AuctionStats",
    "AuctionVehicle",
    "BoxObstacle",
    "Claim",
    "ClaimSet",
    "CostModel",
    "CostParams",
    "CylinderObstacle",
    "ObstacleShape",
    "PathPlanner",
    "Refutation",
    "equilibrium_prices",
    "hungarian",
    "sequential_greedy",
    "total_cost",
]
