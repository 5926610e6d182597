"""Every tolerance and default of the surface decoder, in one frozen dataclass.

The decoder has many small numeric choices (grid spacing, blend width, time step, stop rule,
shell thickness). Keeping them in :class:`DecodeConfig`, in the manner of trimesh's ``tol``
object, means a test or a benchmark can shrink one of them without reaching into a module, and a
report can record exactly which values produced a surface. Values are relative to the skeleton's
smallest node size wherever a length is involved, so a skeleton scaled by ten decodes to the same
shape scaled by ten.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

__all__ = ["DecodeConfig", "DEFAULT_CONFIG"]


@dataclass(frozen=True)
class DecodeConfig:
    """Numeric settings of build, relaxation, shell and checks."""

    # --- build (implicit multi-tube field, marching cubes) ---
    cells_per_radius: float = field(
        # With the 'smooth' remesher the grid sets the mesh density: 1.6 cells give edges of
        # about 0.57 x the smallest size (1.8 cells 0.51): the finest grid at which a 16-node
        # skeleton decodes within its half-second budget (benchmarks/RESULTS-decoder.md); a
        # build that fuses two tubes at this grid is retried finer (refine_factor). For a
        # denser mesh (edges about 0.4 x the size, at about three times the cost), pass
        # remesher="isotropic", cells_per_radius=3.0.
        default=1.6, metadata={"help": "grid cells across the smallest tube radius (default grid)"}
    )
    refine_factor: float = field(
        default=1.25,
        metadata={"help": "a default-grid build with the wrong topology is tried again with this many times the cells (1: never)"},
    )
    refine_retries: int = field(
        default=1, metadata={"help": "most finer grids tried, each refine_factor times finer than the one before"}
    )
    min_resolution: int = field(default=48, metadata={"help": "fewest cells along the longest axis"})
    max_resolution: int = field(default=160, metadata={"help": "most cells along the longest axis"})
    blend: float = field(
        default=0.25,
        metadata={"help": "width of the smooth union, relative to each tube's radius"},
    )
    remesh: bool = field(
        default=True, metadata={"help": "even out the marching-cubes triangles (False: the raw level set)"}
    )
    remesher: str = field(
        default="smooth",
        metadata={
            "help": "'smooth': tangential smoothing on the exact level set, the grid sets the density; "
            "'isotropic': pymeshlab isotropic remeshing to edge_factor cells, then onto the level set"
        },
    )
    smooth_rounds: int = field(default=3, metadata={"help": "smoothing rounds of the 'smooth' remesher"})
    flip_passes: int = field(
        default=2, metadata={"help": "valence-equalising edge-flip passes before each smoothing round"}
    )
    remesh_iterations: int = field(default=3, metadata={"help": "pymeshlab passes of the 'isotropic' remesher"})
    edge_factor: float = field(
        default=1.25, metadata={"help": "'isotropic' remesher's target edge length, in grid cells"}
    )
    clearance: float = field(
        default=0.25,
        # The smooth union fuses two tube surfaces closer than about 2 ln 2 x blend x r (0.35 r
        # at blend 0.25); a gap of 0.25 x (r_i + r_j) on each side keeps them apart.
        metadata={"help": "smallest allowed gap between unrelated pipes, relative to their radii"},
    )
    # --- relaxation (semi-implicit cotangent mean-curvature flow) ---
    alpha: float = field(
        default=0.6,
        metadata={"help": "skeletal constraint in [0, 1): cross-sections stay at least alpha x size from the skeleton; 0 leaves the flow free"},
    )
    max_iterations: int = field(default=200, metadata={"help": "most flow steps"})
    time_step: float = field(
        default=0.02, metadata={"help": "flow time step, relative to the smallest size squared"}
    )
    converge_tol: float = field(
        default=1e-2,
        metadata={"help": "converged when scale-free mean |H| sqrt(A) falls below this"},
    )
    stall_tol: float = field(
        # The free flow's own area test (relative change 1e-4 per step) is used with the
        # constraint active too: below it a constrained surface only creeps tangentially (the
        # smoothing that evens triangles), its normal moves under settle_step, its area fixed
        # to about 1e-4 (2e-5 took twice the steps for an area 0.03 % lower).
        default=1e-4,
        metadata={"help": "relative area change per step under which the flow is judged to stall"},
    )
    settle_step: float = field(
        default=1e-2,
        metadata={"help": "with the constraint active: largest step (x smallest size) of a settled surface"},
    )
    tangential: float = field(
        default=0.5, metadata={"help": "tangential smoothing per flow step (0 turns it off)"}
    )
    pinch_ratio: float = field(
        default=0.3,
        metadata={"help": "free flow stops as a pinch when a neck falls below this times the size"},
    )
    # --- shell ---
    thickness_factor: float = field(
        default=0.1, metadata={"help": "default shell thickness, times the smallest node size"}
    )

    def __post_init__(self) -> None:
        if self.remesher not in ("smooth", "isotropic"):
            raise ValueError(f"remesher must be 'smooth' or 'isotropic', got {self.remesher!r}")
        if not (isinstance(self.alpha, (int, float)) and 0 <= self.alpha < 1):
            raise ValueError(f"alpha must be in [0, 1), got {self.alpha!r}")
        if not self.refine_factor >= 1.0:
            raise ValueError(f"refine_factor must be at least 1 (1 turns the finer retry off), got {self.refine_factor!r}")
        if not (isinstance(self.refine_retries, int) and self.refine_retries >= 0):
            raise ValueError(f"refine_retries must be an integer >= 0 (0 turns the finer retry off), got {self.refine_retries!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def replace(self, **changes: Any) -> "DecodeConfig":
        return replace(self, **changes)


DEFAULT_CONFIG = DecodeConfig()
