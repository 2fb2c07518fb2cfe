"""Ground-truth simulator: Pinocchio forward dynamics of a rigid or flexible-joint arm under
PD + gravity control, contacts on link meshes, the survey's realistic effects, MCAP logs.

The public API is collide.simulate (it re-exports from these modules)."""
